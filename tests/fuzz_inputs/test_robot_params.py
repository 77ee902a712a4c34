"""``RobotParams(**kw)`` with values of any type (invariant: strategies.py)."""

from __future__ import annotations

import datetime
import decimal
import fractions
import math
import warnings

import numpy as np
import pytest
from hypothesis import given, note
from hypothesis import strategies as st
from strategies import FIELDS, HUGE_INTS, NUMBERS, TEXT, _names_one, _param_invalid, _settings, field

from twsbr_mj.core.errors import InputError
from twsbr_mj.robot.params import RobotParams

ODD_VALUES = st.one_of(
  st.none(),
  TEXT,
  st.binary(max_size=4),
  st.booleans(),
  NUMBERS,
  HUGE_INTS,
  st.complex_numbers(max_magnitude=10),
  st.lists(st.floats(0.1, 1), max_size=2),
  st.dictionaries(TEXT, st.integers(), max_size=1),
  st.sampled_from(
    [
      decimal.Decimal("0.5"),
      decimal.Decimal("NaN"),
      decimal.Decimal("sNaN"),
      decimal.Decimal("1e400"),
      fractions.Fraction(1, 3),
      datetime.date(2020, 1, 1),
      np.float16(0.5),
      np.float16(1e-8),
      np.float32(0.5),
      np.float32("nan"),
      np.float64(0.5),
      np.longdouble("1e4000"),
      np.longdouble(0.5),
      np.int8(-1),
      np.int64(3),
      np.uint64(2**64 - 1),
      np.uint8(0),
      np.bool_(True),
      np.complex64(1),
      np.str_("1"),
      np.array(0.5),
      np.array([0.5]),
      np.array(np.nan),
      np.datetime64("2020-01-01"),
      np.timedelta64(1, "s"),
      float("-0.0"),
    ]
  ),
)


@_settings(300)
@given(st.dictionaries(st.sampled_from(FIELDS), ODD_VALUES, min_size=1, max_size=4))
def test_robot_params_of_any_type(kw):
  """RobotParams(**kw): an InputError naming one of the fields in one line, or a
  parameter set of finite Python floats; no other exception, no warning."""
  note(f"RobotParams(**{kw!r})")
  with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    try:
      p = RobotParams(**kw)
    except InputError as e:
      message = str(e)
      assert "\n" not in message, message
      assert _names_one(message, [field(k) for k in kw]), message
    else:
      for name in FIELDS:
        value = getattr(p, name)
        assert type(value) is float and math.isfinite(value), (name, value)
      for name, value in kw.items():
        if type(value).__module__ != "numpy":  # NumPy real scalars count as numbers
          assert not _param_invalid(name, value), f"{name} = {value!r} was accepted"
        assert getattr(p, name) == float(value), (name, value)
  assert not caught, [str(w.message) for w in caught]


# --- regressions ----------------------------------------------------------------------


def test_regression_huge_integer_in_robot_params():
  """``RobotParams(M=10**400)`` raises OverflowError instead of ParameterError."""
  with pytest.raises(InputError, match="'M'"):
    RobotParams(M=10**400)
