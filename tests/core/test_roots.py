"""twsbr_mj.core.roots.brentq against SciPy's brentq: the same float, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize

from twsbr_mj.core.roots import brentq

FUNCTIONS = {
  "cubic": lambda x: x**3 - 2 * x - 5,
  "cos": math.cos,
  "exp": lambda x: math.exp(x) - 3,
  "flat fifth power": lambda x: (x - 0.3) ** 5,
  "steep atan": lambda x: 1e8 * math.atan(x - 0.1),
  "step-like tanh": lambda x: math.tanh(50 * (x - 0.7)) + 1e-3 * x,
}
TOLERANCES = [
  (2e-12, 4 * np.finfo(float).eps),
  (1e-13, 1e-14),
  (1e-6, 1e-10),
  (1e-300, 4 * np.finfo(float).eps),
]


def _scipy(f, a, b, xtol, rtol):
  try:
    return optimize.brentq(f, a, b, xtol=xtol, rtol=rtol)
  except RuntimeError:
    return "no convergence"


def _ours(f, a, b, xtol, rtol):
  try:
    return brentq(f, a, b, xtol=xtol, rtol=rtol)
  except RuntimeError:
    return "no convergence"


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_same_root_as_scipy_bit_for_bit(name):
  f = FUNCTIONS[name]
  rng = np.random.default_rng(7)
  compared = 0
  for _ in range(200):
    a, b = sorted(rng.uniform(-4, 4, 2))
    if f(a) * f(b) >= 0:
      continue
    for xtol, rtol in TOLERANCES:
      assert _ours(f, a, b, xtol, rtol) == _scipy(f, a, b, xtol, rtol), (name, a, b, xtol, rtol)
      compared += 1
  assert compared > 100


def test_endpoint_roots_bad_brackets_and_nan_as_scipy():
  assert brentq(lambda x: x - 1.0, 1.0, 3.0) == optimize.brentq(lambda x: x - 1.0, 1.0, 3.0) == 1.0
  with pytest.raises(ValueError, match="different signs"):
    brentq(lambda x: x * x + 1, -1.0, 1.0)
  with pytest.raises(ValueError, match="NaN"):
    brentq(lambda x: math.nan if 0 < x < 0.5 else x - 0.25, -1.0, 1.0)
  with pytest.raises(ValueError, match="xtol"):
    brentq(math.sin, -1.0, 1.0, xtol=0.0)
  with pytest.raises(ValueError, match="rtol"):
    brentq(math.sin, -1.0, 1.0, rtol=1e-17)
