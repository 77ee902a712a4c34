"""One validator per concern: each returns the cleaned value or raises an
:class:`~twsbr_mj.core.errors.InputError` (or the subclass given as ``error``)
whose one-line message names the field and the value.

``name`` is how the field is shown to the user, e.g. ``"parameter 'M'"``,
``"--Ts"`` or ``"scenario 'x': duration"``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from twsbr_mj.core.errors import InputError, UsageError

_REAL = (int, float)


def _as_float(value: Any) -> float | None:
  """``value`` as a float if it is a real number (an int too large for a float
  becomes inf, so that it fails as "not finite"); None if it is not a number.
  bool is an int subclass, but a True mass is a typo, not a number; NumPy
  scalars count."""
  if isinstance(value, bool):
    return None
  if not isinstance(value, _REAL) and not (
    type(value).__module__ == "numpy"
    and getattr(value, "ndim", 1) == 0
    and getattr(value, "dtype", None) is not None
    and value.dtype.kind in "iuf"
  ):
    return None
  try:
    return float(value)
  except OverflowError:
    return math.inf if value > 0 else -math.inf  # copysign would convert it again


def show(value: Any, limit: int = 60) -> str:
  """``repr(value)``, cut to ``limit`` characters: an error message stays one
  short line whatever it quotes."""
  text = repr(value)
  return text if len(text) <= limit else text[: limit - 3] + "..."


def finite(name: str, value: Any, *, error: type[InputError] = InputError) -> float:
  """``value`` as a float if it is a finite real number."""
  v = _as_float(value)
  if v is None or not math.isfinite(v):
    raise error(f"{name} must be a finite number, got {show(value)}")
  return v


def positive(name: str, value: Any, *, unit: str = "", error: type[InputError] = InputError) -> float:
  """``value`` as a float if it is a positive finite number."""
  v = _as_float(value)
  if v is None or not math.isfinite(v) or v <= 0:
    what = f"a positive number of {unit}" if unit else "a positive number"
    raise error(f"{name} must be {what}, got {show(value)}")
  return v


def non_negative(name: str, value: Any, *, unit: str = "", error: type[InputError] = InputError) -> float:
  """``value`` as a float if it is a finite number >= 0."""
  v = _as_float(value)
  if v is None or not math.isfinite(v) or v < 0:
    what = f"a non-negative number of {unit}" if unit else "a non-negative number"
    raise error(f"{name} must be {what}, got {show(value)}")
  return v


def seconds(name: str, value: Any, *, error: type[InputError] = InputError) -> float:
  """A positive finite duration or step [s]."""
  return positive(name, value, unit="seconds", error=error)


def optional_positive(
  name: str, value: Any, *, unit: str = "", error: type[InputError] = InputError
) -> float | None:
  """None, or a positive finite number."""
  return None if value is None else positive(name, value, unit=unit, error=error)


def in_range(
  name: str,
  value: Any,
  lo: float,
  hi: float,
  *,
  lo_open: bool = False,
  hi_open: bool = False,
  unit: str = "",
  error: type[InputError] = InputError,
) -> float:
  """A finite number in [lo, hi] (an end excluded where ``*_open``)."""
  v = finite(name, value, error=error)
  if (v < lo or (lo_open and v == lo)) or (v > hi or (hi_open and v == hi)):
    left, right = "(" if lo_open else "[", ")" if hi_open else "]"
    u = f" {unit}" if unit else ""
    raise error(f"{name} must be in {left}{lo:g}, {hi:g}{right}{u}, got {show(value)}")
  return v


def positive_int(name: str, value: Any, *, minimum: int = 1, error: type[InputError] = InputError) -> int:
  """An integer >= ``minimum`` (a float with an integer value is accepted)."""
  v = _as_float(value)
  if v is None or not math.isfinite(v) or v != int(v) or v < minimum:
    raise error(f"{name} must be an integer >= {minimum}, got {show(value)}")
  return int(value)


def choice(name: str, value: Any, options: Iterable[str], *, error: type[InputError] = InputError) -> str:
  """One of ``options``, matched case-insensitively; returns the canonical spelling."""
  opts: Sequence[str] = tuple(options)
  if isinstance(value, str):
    for o in opts:
      if o.lower() == value.strip().lower():
        return o
  raise error(f"{name} must be one of {', '.join(opts)}; got {show(value)}")


def comma_list(
  name: str, value: Any, options: Iterable[str] | None = None, *, error: type[InputError] = InputError
) -> tuple[str, ...]:
  """A comma-separated list (``"mujoco,analytic"``) as a tuple of its items, none
  empty, each one of ``options`` (any case; canonical spelling) when given."""
  items = [s.strip() for s in value.split(",")] if isinstance(value, str) else []
  if not items or not all(items):
    of = f" of {', '.join(options)}" if options is not None else ""
    raise error(f"{name} must be a comma-separated list{of}; got {show(value)}")
  if options is not None:
    opts = tuple(options)
    items = [choice(name, s, opts, error=error) for s in items]
  return tuple(items)


# --- output folders: checked before any work (the CLI while parsing, the library at the start) ---


def folder_option(option: str, value: str) -> str:
  """An output folder given on the command line, checked while parsing (with
  :class:`twsbr_mj.cli.options.Checked`, so before the command imports anything heavy): a path that
  is a file, or lies below one, is a :class:`UsageError`. Nothing is created;
  :func:`output_dir` does that when the command starts."""
  path = Path(value)
  if path.exists() and not path.is_dir():
    raise UsageError(f"{option} {value!r} exists and is not a folder")
  for parent in path.parents:
    if parent.exists():
      if not parent.is_dir():
        raise UsageError(f"{option} {value!r}: {str(parent)!r} is not a folder")
      break
  return value


def output_dir(option: str, path: str | Path) -> Path:
  """``path`` as an output folder, checked before any work: created if missing;
  a :class:`UsageError` naming ``option`` and the path if it is not a folder or
  cannot be created or written to."""
  import tempfile

  path = Path(path)
  if path.exists() and not path.is_dir():
    raise UsageError(f"{option} {str(path)!r} exists and is not a folder")
  try:
    path.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=path):
      pass
  except OSError as e:
    raise UsageError(f"{option} {str(path)!r}: cannot write there: {e.strerror or e}") from None
  return path
