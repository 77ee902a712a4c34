"""RobotParams: Yamamoto's defaults, derived quantities, TOML loading, validation.

References are Yamamoto's table ("NXTway-GS Model-Based Design", 2008, as
transcribed in shared/docs/SEED_NOTES.md) typed in here by hand, and his
formulas for the derived quantities evaluated on those numbers.
"""

import math

import pytest

from twsbr_mj.core.errors import InputError
from twsbr_mj.robot.params import ParameterError, RobotParams

# Yamamoto's table, typed in independently of params.py
YAMAMOTO = {
  "g": 9.81,
  "m": 0.03,
  "R": 0.04,
  "M": 0.6,
  "W": 0.14,
  "D": 0.04,
  "H": 0.144,
  "J_m": 1e-5,
  "R_m": 6.69,
  "K_b": 0.468,
  "K_t": 0.317,
  "n": 1.0,
  "f_m": 0.0022,
  "f_w": 0.0,
}


def test_defaults_are_yamamotos_table():
  p = RobotParams()
  for name, value in YAMAMOTO.items():
    assert getattr(p, name) == value, name
  # the one field that is not in the table: the NXT's supply voltage
  assert p.v_supply == 8.0
  assert set(p.as_dict()) == set(YAMAMOTO) | {"v_supply"}


def test_derived_quantities_at_defaults():
  p = RobotParams()
  # hand-evaluated on the table's numbers
  assert p.L == pytest.approx(0.072, rel=1e-15)  # H/2
  assert p.J_w == pytest.approx(0.03 * 0.04**2 / 2, rel=1e-15)  # m R^2 / 2
  assert p.J_w == pytest.approx(2.4e-5, rel=1e-12)
  assert p.J_wd == pytest.approx(1.2e-5, rel=1e-12)  # m R^2 / 4 (disk)
  assert p.J_psi == pytest.approx(0.6 * 0.072**2 / 3, rel=1e-15)  # M L^2 / 3
  assert p.J_psi == pytest.approx(1.0368e-3, rel=1e-12)
  assert p.J_phi == pytest.approx(0.6 * (0.14**2 + 0.04**2) / 12, rel=1e-15)  # M (W^2 + D^2)/12
  assert p.J_phi == pytest.approx(1.06e-3, rel=1e-12)
  assert p.J_roll == pytest.approx(0.6 * (0.14**2 + 0.144**2) / 12, rel=1e-15)  # block W x H
  assert p.alpha == pytest.approx(0.317 / 6.69, rel=1e-15)  # n K_t / R_m
  assert p.beta == pytest.approx(0.317 * 0.468 / 6.69 + 0.0022, rel=1e-15)  # n^2 K_t K_b / R_m + f_m


def test_derived_quantities_follow_their_fields():
  p = RobotParams(m=0.05, R=0.05, M=0.9, W=0.2, D=0.06, H=0.2, n=2.0, K_t=0.3, K_b=0.4, R_m=5.0, f_m=0.01)
  assert p.L == pytest.approx(0.1, rel=1e-15)
  assert p.J_w == pytest.approx(0.05 * 0.05**2 / 2, rel=1e-15)
  assert p.J_wd == pytest.approx(0.05 * 0.05**2 / 4, rel=1e-15)
  assert p.J_psi == pytest.approx(0.9 * 0.1**2 / 3, rel=1e-15)
  assert p.J_phi == pytest.approx(0.9 * (0.2**2 + 0.06**2) / 12, rel=1e-15)
  assert p.J_roll == pytest.approx(0.9 * (0.2**2 + 0.2**2) / 12, rel=1e-15)
  assert p.alpha == pytest.approx(2.0 * 0.3 / 5.0, rel=1e-15)
  assert p.beta == pytest.approx(4.0 * 0.3 * 0.4 / 5.0 + 0.01, rel=1e-15)
  # a disk's diametral inertia is half the axial one; MuJoCo's triangle
  # inequality A + B >= C holds with equality for (J_wd, J_wd, J_w)
  assert 2 * p.J_wd == pytest.approx(p.J_w, rel=1e-15)


def test_frozen_and_replace():
  p = RobotParams()
  with pytest.raises(AttributeError):
    p.M = 1.0  # type: ignore[misc]
  q = p.replace(M=0.7, n=3)
  assert (q.M, q.n, p.M, p.n) == (0.7, 3.0, 0.6, 1.0)
  assert isinstance(q.n, float)  # ints are accepted and stored as floats
  assert q.m == p.m


def test_toml_top_level(tmp_path):
  f = tmp_path / "robot.toml"
  f.write_text("M = 0.7\nR = 0.05\nn = 2\n")
  p = RobotParams.from_toml(f)
  assert (p.M, p.R, p.n) == (0.7, 0.05, 2.0)
  assert p.m == YAMAMOTO["m"]  # untouched fields keep the defaults


def test_toml_robot_table_and_base(tmp_path):
  f = tmp_path / "robot.toml"
  f.write_text("[robot]\nW = 0.2\nf_m = 0.0\n")
  p = RobotParams.from_toml(f)
  assert (p.W, p.f_m) == (0.2, 0.0)
  base = RobotParams(M=1.5)
  q = RobotParams.from_toml(f, base=base)
  assert (q.M, q.W) == (1.5, 0.2)


def test_from_mapping_overrides_field_by_field():
  p = RobotParams.from_mapping({"K_t": 0.3})
  assert p.K_t == 0.3 and p.K_b == YAMAMOTO["K_b"]
  assert p.alpha == pytest.approx(0.3 / 6.69, rel=1e-15)


def _message(excinfo) -> str:
  return str(excinfo.value)


@pytest.mark.parametrize(
  "name", ["m", "R", "M", "W", "D", "H", "J_m", "R_m", "K_b", "K_t", "n", "g", "v_supply"]
)
@pytest.mark.parametrize("value", [0.0, -0.5])
def test_non_positive_values_refused(name, value):
  with pytest.raises(ParameterError) as e:
    RobotParams(**{name: value})
  assert repr(name) in _message(e) and repr(value) in _message(e)


@pytest.mark.parametrize("name", ["f_m", "f_w"])
def test_frictions_may_be_zero_but_not_negative(name):
  assert getattr(RobotParams(**{name: 0.0}), name) == 0.0
  with pytest.raises(ParameterError) as e:
    RobotParams(**{name: -1e-3})
  assert repr(name) in _message(e) and "-0.001" in _message(e)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_refused(value):
  with pytest.raises(ParameterError) as e:
    RobotParams(M=value)
  assert "'M'" in _message(e) and repr(value) in _message(e)


@pytest.mark.parametrize("value", ["0.6", None, [0.6], True, False])
def test_wrong_type_refused(value):
  # bool is an int subclass: True as a mass is a typo and must not become 1.0
  with pytest.raises(ParameterError) as e:
    RobotParams(R=value)
  assert "'R'" in _message(e) and repr(value) in _message(e)


def test_unknown_field_refused():
  with pytest.raises(ParameterError) as e:
    RobotParams().replace(mass=1.0)
  assert "'mass'" in _message(e)
  with pytest.raises(ParameterError) as e:
    RobotParams.from_mapping({"J_psi": 1e-3})  # derived, not settable
  assert "'J_psi'" in _message(e)


def test_toml_errors(tmp_path):
  bad = tmp_path / "bad.toml"
  bad.write_text("M = = 3\n")
  with pytest.raises(ParameterError) as e:
    RobotParams.from_toml(bad)
  assert "not valid TOML" in _message(e) and str(bad) in _message(e)

  missing = tmp_path / "missing.toml"
  with pytest.raises(ParameterError) as e:
    RobotParams.from_toml(missing)
  assert "does not exist" in _message(e) and str(missing) in _message(e)

  unknown = tmp_path / "unknown.toml"
  unknown.write_text("[robot]\nmass = 1.0\n")
  with pytest.raises(ParameterError) as e:
    RobotParams.from_toml(unknown)
  assert "'mass'" in _message(e)

  wrong = tmp_path / "wrong.toml"
  wrong.write_text('M = "heavy"\n')
  with pytest.raises(ParameterError) as e:
    RobotParams.from_toml(wrong)
  assert "'M'" in _message(e) and "'heavy'" in _message(e)

  negative = tmp_path / "negative.toml"
  negative.write_text("[robot]\nR_m = -6.69\n")
  with pytest.raises(ParameterError) as e:
    RobotParams.from_toml(negative)
  assert "'R_m'" in _message(e) and "-6.69" in _message(e)

  not_table = tmp_path / "not_table.toml"
  not_table.write_text("robot = 3\n")
  with pytest.raises(ParameterError) as e:
    RobotParams.from_toml(not_table)
  assert "[robot]" in _message(e)


def test_parameter_error_is_an_input_error():
  # the CLI maps InputError (a ValueError) to one line and exit code 2
  assert issubclass(ParameterError, InputError) and issubclass(ParameterError, ValueError)


def test_field_table_documents_every_field():
  rows = RobotParams.field_table()
  assert [r[0] for r in rows] == list(RobotParams().as_dict())
  for name, default, unit, doc in rows:
    assert getattr(RobotParams(), name) == default
    assert unit and doc, name
