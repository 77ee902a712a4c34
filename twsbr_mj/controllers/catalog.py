"""Controllers by name: one place that turns (kind, options) into a controller.

Used by the CLI (``twsbr run --controller``) and by campaign specs
(``[[controller]] kind = "mpc"`` with options). The options are the
constructors' keyword arguments (:class:`~.lqr.LQRController`,
:class:`~.lq_tracker.LQTracker`, :class:`~.mpc_settings.MPCSettings`); an
unknown one is an :class:`~twsbr_mj.core.errors.InputError` naming it, as is a
value the constructor refuses.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

from twsbr_mj.core import validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.core.toml import check_keys

KINDS = ("lqr", "mpc", "lqt")  # lqt: the LQ preview tracker
# the prestabilised MPC's default horizon: it sees the braking distance (README "MPC")
PRESTABILISED_DEFAULT_N = 30


def _constructor(kind: str):
  if kind == "lqr":
    from twsbr_mj.controllers.lqr import LQRController

    return LQRController
  if kind == "lqt":
    from twsbr_mj.controllers.lq_tracker import LQTracker

    return LQTracker
  from twsbr_mj.controllers.mpc import MPCController

  return MPCController


def option_names(kind: str) -> tuple[str, ...]:
  """The options a controller of ``kind`` accepts (keyword arguments)."""
  kind = validators.choice("controller kind", kind, KINDS)
  if kind == "mpc":
    import dataclasses

    from twsbr_mj.controllers.mpc_settings import MPCSettings

    return tuple(f.name for f in dataclasses.fields(MPCSettings))
  sig = inspect.signature(_constructor(kind).__init__)
  return tuple(n for n, p in sig.parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY)


def build(kind: str, params, options: Mapping[str, Any] | None = None, *, where: str | None = None):
  """A controller of ``kind`` ("lqr", "lqt", "mpc") for ``params``.

  ``options``: keyword arguments of its constructor; for the prestabilised
  MPC p defaults to :data:`PRESTABILISED_DEFAULT_N` and m to p. Errors name
  ``where`` (if given) and the option.
  """
  kind = validators.choice(f"{where}.kind" if where else "controller kind", kind, KINDS)
  prefix = f"{where}: " if where else ""
  options = dict(options or {})
  check_keys(f"{prefix}{kind} controller", options, option_names(kind), InputError)
  if kind == "mpc" and options.get("formulation") == "prestabilised":
    options.setdefault("p", PRESTABILISED_DEFAULT_N)
    options.setdefault("m", options["p"])
  try:
    return _constructor(kind)(params, **options)
  except InputError as e:
    raise type(e)(f"{prefix}{e}") from None
  except (TypeError, ValueError) as e:  # a value of the wrong type deep in a constructor
    raise InputError(f"{prefix}{e}") from None
