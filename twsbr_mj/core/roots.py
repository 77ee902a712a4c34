"""Brent's root finder, step for step SciPy's ``brentq``, without importing SciPy.

``scipy.optimize`` costs about 0.3 s to import (it pulls scipy.sparse,
scipy.spatial and the linear programming code), and the MuJoCo robot needs
one bracketed root per compile (the wheels' resting depth). This is the
algorithm of SciPy's C ``brentq`` (scipy/optimize/Zeros/brentq.c) in the same
floating-point operations and order, so it returns the same float for the same
function (tests/core/test_roots.py checks it bit for bit against SciPy).
"""

from __future__ import annotations

import math
from collections.abc import Callable

_RTOL_MIN = 4 * 2.220446049250313e-16  # SciPy's floor on rtol: 4 machine epsilons


def brentq(
  f: Callable[[float], float],
  a: float,
  b: float,
  *,
  xtol: float = 2e-12,
  rtol: float = _RTOL_MIN,
  maxiter: int = 100,
) -> float:
  """A root of ``f`` in the bracket [a, b] (f(a), f(b) of opposite signs).

  Stops once the bracket is within ``xtol + rtol |x|`` (absolute [x units],
  relative). ValueError for a bracket without a sign change, a NaN value
  or bad tolerances; RuntimeError if ``maxiter`` iterations do not converge (as
  SciPy with ``disp=True``).
  """
  if not xtol > 0:
    raise ValueError(f"xtol too small ({xtol:g} <= 0)")
  if rtol < _RTOL_MIN:
    raise ValueError(f"rtol too small ({rtol:g} < {_RTOL_MIN:g})")
  xpre, xcur = float(a), float(b)
  xblk = fblk = spre = scur = 0.0
  fpre, fcur = _value(f, xpre), _value(f, xcur)
  if fpre == 0:
    return xpre
  if fcur == 0:
    return xcur
  if _signbit(fpre) == _signbit(fcur):
    raise ValueError("f(a) and f(b) must have different signs")
  for _ in range(maxiter):
    if fpre != 0 and fcur != 0 and _signbit(fpre) != _signbit(fcur):
      xblk, fblk = xpre, fpre
      spre = scur = xcur - xpre
    if abs(fblk) < abs(fcur):
      xpre, xcur, xblk = xcur, xblk, xcur
      fpre, fcur, fblk = fcur, fblk, fcur
    delta = (xtol + rtol * abs(xcur)) / 2
    sbis = (xblk - xcur) / 2
    if fcur == 0 or abs(sbis) < delta:
      return xcur
    if abs(spre) > delta and abs(fcur) < abs(fpre):
      if xpre == xblk:  # interpolate
        stry = -fcur * (xcur - xpre) / (fcur - fpre)
      else:  # extrapolate (inverse quadratic)
        dpre = (fpre - fcur) / (xpre - xcur)
        dblk = (fblk - fcur) / (xblk - xcur)
        stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
      if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):  # a good short step
        spre, scur = scur, stry
      else:
        spre = scur = sbis
    else:
      spre = scur = sbis
    xpre, fpre = xcur, fcur
    xcur += scur if abs(scur) > delta else (delta if sbis > 0 else -delta)
    fcur = _value(f, xcur)
  raise RuntimeError(f"brentq: no convergence in {maxiter} iterations (last x = {xcur!r})")


def _value(f: Callable[[float], float], x: float) -> float:
  v = float(f(x))
  if math.isnan(v):  # as SciPy: a NaN would steer the steps anywhere
    raise ValueError(f"the function value at x = {x!r} is NaN; brentq cannot continue")
  return v


def _signbit(v: float) -> bool:
  return math.copysign(1.0, v) < 0
