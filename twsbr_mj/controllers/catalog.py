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
import json
from collections.abc import Mapping
from typing import Any

from twsbr_mj.core import validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.core.toml import check_keys

# lqt: the LQ preview tracker; policy: controllers.policy; tube: controllers.tube;
# robust: controllers.robust_gain
KINDS = ("lqr", "mpc", "lqt", "policy", "tube", "robust")
# the prestabilised MPC's default horizon: it sees the braking distance (README "MPC")
PRESTABILISED_DEFAULT_N = 30
# every kind's option: wrap the controller in the delay predictor (controllers.delay),
# which compensates the run's delay (bound by the runner)
COMPENSATE_DELAY = "compensate_delay"
# build(..., cache=True): the controllers designed in this process, (kind, params, options) ->
# controller. A campaign worker designs each of its spec's controllers once (the spec's own
# check builds them), not once per episode: the runner resets a controller before every run,
# and reset() forgets all its state (base.Controller). Bounded: cleared when full.
_DESIGNED: dict = {}
DESIGN_CACHE_SIZE = 32
# kinds never cached: a policy is loaded from a file that may change between builds
_NOT_CACHED = ("policy",)


def _constructor(kind: str):
  if kind == "lqr":
    from twsbr_mj.controllers.lqr import LQRController

    return LQRController
  if kind == "lqt":
    from twsbr_mj.controllers.lq_tracker import LQTracker

    return LQTracker
  if kind == "policy":
    from twsbr_mj.controllers.policy import PolicyController

    return PolicyController
  if kind == "tube":
    from twsbr_mj.controllers.tube import TubeController

    return TubeController
  if kind == "robust":
    from twsbr_mj.controllers.robust_gain import RobustFeedback

    return RobustFeedback
  from twsbr_mj.controllers.mpc import MPCController

  return MPCController


def option_names(kind: str) -> tuple[str, ...]:
  """The options a controller of ``kind`` accepts (keyword arguments)."""
  kind = validators.choice("controller kind", kind, KINDS)
  if kind == "mpc":
    import dataclasses

    from twsbr_mj.controllers.mpc_settings import MPCSettings

    return (*(f.name for f in dataclasses.fields(MPCSettings)), COMPENSATE_DELAY)
  if kind == "tube":
    import dataclasses

    from twsbr_mj.controllers.tube import TubeSettings

    return (*(f.name for f in dataclasses.fields(TubeSettings)), COMPENSATE_DELAY)
  sig = inspect.signature(_constructor(kind).__init__)
  names = tuple(n for n, p in sig.parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY)
  return (*names, COMPENSATE_DELAY)


def build(
  kind: str,
  params,
  options: Mapping[str, Any] | None = None,
  *,
  where: str | None = None,
  cache: bool = False,
  slot: int = 0,
):
  """A controller of ``kind`` ("lqr", "lqt", "mpc") for ``params``.

  ``options``: keyword arguments of its constructor; for the prestabilised
  MPC p defaults to :data:`PRESTABILISED_DEFAULT_N` and m to p. Errors name
  ``where`` (if given) and the option.

  ``cache``: the controller designed for the same (kind, params, options)
  earlier in this process, if any (the same object: for runs that each
  start with ``reset()``, as :func:`twsbr_mj.sim.runner.run` does); a delay
  predictor around it is new on every call (it holds the run's delay).
  ``slot``: with ``cache``, which of the cached controllers of the design:
  runs that are under way at once (in lock step) each need their own
  object, slot k > 0 a further one designed on its first use.
  """
  kind = validators.choice(f"{where}.kind" if where else "controller kind", kind, KINDS)
  prefix = f"{where}: " if where else ""
  options = dict(options or {})
  check_keys(f"{prefix}{kind} controller", options, option_names(kind), InputError)
  if kind == "mpc" and options.get("formulation") == "prestabilised":
    options.setdefault("p", PRESTABILISED_DEFAULT_N)
    options.setdefault("m", options["p"])
  compensate = options.pop(COMPENSATE_DELAY, False)
  if not isinstance(compensate, bool):
    raise InputError(f"{prefix}{COMPENSATE_DELAY} must be true or false, got {compensate!r}")
  if kind == "tube" and options.get("u_limit", 0.0) is None:
    del options["u_limit"]  # the command line's "no --u-limit": the tube keeps its 5 V clip
  try:
    ctrl = _designed(kind, params, options, slot) if cache else _constructor(kind)(params, **options)
    if compensate:
      from twsbr_mj.controllers.delay import DelayCompensated

      ctrl = DelayCompensated(ctrl, params)
    return ctrl
  except InputError as e:
    raise type(e)(f"{prefix}{e}") from None
  except (TypeError, ValueError) as e:  # a value of the wrong type deep in a constructor
    raise InputError(f"{prefix}{e}") from None


def _designed(kind: str, params, options: dict, slot: int = 0):
  """The cached controller of (kind, params, options) in ``slot``, designed on a miss."""
  try:
    key = (kind, params, json.dumps(options, sort_keys=True, allow_nan=True), slot)
    hash(key)
  except (TypeError, ValueError):  # options that are not plain data: no key, no cache
    key = None
  if key is None or kind in _NOT_CACHED:
    return _constructor(kind)(params, **options)
  ctrl = _DESIGNED.get(key)
  if ctrl is None:
    ctrl = _constructor(kind)(params, **options)
    if len(_DESIGNED) >= DESIGN_CACHE_SIZE:
      _DESIGNED.clear()
    _DESIGNED[key] = ctrl
  return ctrl
