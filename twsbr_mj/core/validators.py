"""One validator per concern: each returns the cleaned value or raises an
:class:`~twsbr_mj.core.errors.InputError` (or the subclass given as ``error``)
whose one-line message names the field and the value.

``name`` is how the field is shown to the user, e.g. ``"parameter 'M'"``,
``"--Ts"`` or ``"scenario 'x': duration"``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from twsbr_mj.core.errors import InputError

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


# how far n * step may be from a value that it is "equal" to: the rounding of
# the two decimal inputs and of the product (about 1.5 ulp), with a margin;
# anything further is a different value (0.1000000001 s is no 200 x 0.5 ms)
MULTIPLE_RTOL = 8 * 2.0**-52


def whole_multiple(value: float, step: float) -> int | None:
  """n if ``value`` is n >= 1 whole ``step``s within floating-point rounding
  (:data:`MULTIPLE_RTOL`), else None. Both are positive finite floats."""
  ratio = value / step
  if not ratio < 2**53:  # beyond any whole count a float holds (or inf)
    return None
  n = round(ratio)
  if n < 1 or abs(n * step - value) > MULTIPLE_RTOL * value:
    return None
  return int(n)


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
