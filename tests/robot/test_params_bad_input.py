"""Bad robot parameters and physics settings: one line naming the field and the
value, exit code 2, never a traceback nor a RuntimeWarning (regressions).

Each case reproduces a defect found with ``twsbr run``: a build failure
(resting height, MuJoCo compile), an OverflowError, a TOML key ignored beside
``[robot]``, a controller design failure whose message named no field.
"""

import math
import warnings

import pytest

from twsbr_mj import cli
from twsbr_mj.controllers import base
from twsbr_mj.controllers.lqr import LQRController, design_lqr
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import mjmodel
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions
from twsbr_mj.robot.params import ParameterError, RobotParams
from twsbr_mj.sim.scenarios import ScenarioError


def _run(capsys, *args):
  """``twsbr run --scenario tilt ARGS`` in-process -> (exit code, stdout, stderr lines)."""
  code = cli.main(["run", "--scenario", "tilt", *args])
  out, err = capsys.readouterr()
  return code, out, [line for line in err.splitlines() if line.strip()]


def _assert_one_line(capsys, args, *needles):
  code, out, err = _run(capsys, *args)
  assert code == 2, (args, out, err)
  assert len(err) == 1, err
  for needle in needles:
    assert needle in err[0], (needle, err[0])
  assert "Traceback" not in err[0]
  return err[0]


def test_errors_are_input_errors():
  assert issubclass(ParameterError, InputError) and issubclass(ScenarioError, InputError)
  assert issubclass(base.DesignError, InputError) and issubclass(InputError, ValueError)


# --- defect 2: the wheels' resting height ------------------------------------


@pytest.mark.parametrize(
  "args, needles",
  [
    (["--set", "M=1e300"], ["'M'", "1e+300"]),
    (["--set", "J_m=1e300"], ["'J_m'", "1e+300", "resting height"]),
    (["--set", "g=1e300"], ["'g'", "1e+300", "resting height"]),
    (["--timestep", "0.05"], ["timestep = 0.05 s", "resting height", "sink"]),
    (["--timestep", "0.1"], ["timestep = 0.1 s", "resting height", "sink"]),
    (["--timestep", "1"], ["timestep = 1 s", "resting height", "cannot carry"]),
  ],
)
def test_build_failures_are_one_line_naming_the_field(capsys, args, needles):
  _assert_one_line(capsys, args, *needles)


@pytest.mark.parametrize(
  "kwargs, options, needle",
  [
    ({"J_m": 1e300}, {}, "'J_m' = 1e+300 kg*m^2"),
    ({"g": 1e8}, {}, "'g' = 1e+08 m/s^2"),
    ({}, {"timestep": 0.05}, "timestep = 0.05 s"),
  ],
)
def test_resting_height_failure_is_a_parameter_error(kwargs, options, needle):
  with pytest.raises(ParameterError) as e:
    RobotModel(RobotParams(**kwargs), SimOptions(**options))
  assert needle in str(e.value) and "resting height" in str(e.value)
  assert "\n" not in str(e.value)


def test_resting_height_found_far_from_the_old_window():
  # the old search looked only 5 mm under the axle; a 25 ms step sinks the
  # wheels ~2 mm, a 1 m wheel is fine too
  for options, params in (
    (SimOptions(timestep=0.025), RobotParams()),
    (SimOptions(), RobotParams(R=1.0, m=2.0)),
  ):
    robot = RobotModel(params, options)
    sink = params.R - robot.rest_height
    assert 0 < sink <= mjmodel.MAX_SINK * params.R


# --- defect 3: the MuJoCo compile --------------------------------------------


@pytest.mark.parametrize(
  "args, needles",
  [
    (["--set", "M=1e-300"], ["'M' = 1e-300 kg", "mjMINVAL"]),
    (["--set", "H=1e-6"], ["'H' = 1e-06 m", "triangle inequality"]),
    (["--set", "R=1e-9"], ["'R' = 1e-09 m", "mjMINVAL"]),
  ],
)
def test_compile_failures_name_the_field_and_reason(capsys, args, needles):
  _assert_one_line(capsys, args, *needles)


def test_triangle_inequality_bound_is_the_one_mujoco_applies():
  D = 0.2
  RobotModel(RobotParams(D=D, H=D / math.sqrt(2) * (1 + 1e-9)))
  with pytest.raises(ParameterError, match="triangle inequality"):
    RobotModel(RobotParams(D=D, H=D / math.sqrt(2) * (1 - 1e-9)))


def test_compiler_warning_is_a_parameter_error_not_a_warning():
  # MuJoCo's bindings turn "Inertia matrix is too close to singular" into a
  # Python warning; it must be the error's reason, not leak
  with warnings.catch_warnings():
    warnings.simplefilter("error")
    with pytest.raises(ParameterError) as e:
      RobotModel(RobotParams(R=1e12))
  assert "'R' = 1e+12 m" in str(e.value) and "MuJoCo warns" in str(e.value)


# --- defect 4: OverflowError in derived quantities ---------------------------


@pytest.mark.parametrize(
  "name, quantity", [("D", "J_phi"), ("n", "beta"), ("R", "J_w"), ("W", "J_phi"), ("H", "J_psi")]
)
def test_overflowing_derived_quantities_refused(name, quantity):
  with pytest.raises(ParameterError) as e:
    RobotParams(**{name: 1e300})
  msg = str(e.value)
  assert f"parameter {name!r} = 1e+300" in msg and f" {quantity} = " in msg and "overflows" in msg


@pytest.mark.parametrize(
  "args, needles",
  [
    (["--set", "D=1e300"], ["'D' = 1e+300 m", "J_phi", "overflows"]),
    (["--set", "n=1e300"], ["'n' = 1e+300", "beta", "overflows"]),
  ],
)
def test_overflow_is_one_line_on_the_cli(capsys, args, needles):
  _assert_one_line(capsys, args, *needles)


# --- defect 7: TOML keys outside [robot] --------------------------------------


@pytest.mark.parametrize(
  "text, needle",
  [
    ("foo = 1\n[robot]\nM = 0.7\n", "'foo'"),
    ("M = -5\n[robot]\nR = 0.05\n", "'M'"),
    ("[robot]\nM = 0.7\n[motor]\nK_t = 0.3\n", "'motor'"),
    ("[motor]\nK_t = 0.3\n", "[motor]"),
    ("[robot]\nM = 0.7\n[robot.extra]\nx = 1\n", "[robot.extra]"),
  ],
)
def test_toml_keys_outside_the_robot_table_refused(tmp_path, capsys, text, needle):
  f = tmp_path / "robot.toml"
  f.write_text(text)
  with pytest.raises(ParameterError) as e:
    RobotParams.from_toml(f)
  assert needle in str(e.value) and str(f) in str(e.value)
  _assert_one_line(capsys, ["--params", str(f)], needle)


def test_toml_robot_table_alone_still_loads(tmp_path):
  f = tmp_path / "robot.toml"
  f.write_text("[robot]\nM = 0.7\nR = 0.05\n")
  assert (RobotParams.from_toml(f).M, RobotParams.from_toml(f).R) == (0.7, 0.05)


# --- defect 9: design failures that named no field ---------------------------


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize(
  "args, needles",
  [
    (["--set", "K_t=1e300"], ["'K_t' = 1e+300"]),
    (["--set", "K_b=1e300"], ["'K_b' = 1e+300"]),
    (["--set", "f_m=1e300"], ["'f_m' = 1e+300"]),
    (["--set", "R_m=1e-300"], ["'R_m' = 1e-300"]),
    (["--Ts", "10"], ["Ts = 10 s", "LQR design failed", "grows"]),
    (["--Ts", "1e6"], ["Ts = 1e+06 s", "zero-order-hold", "grows"]),
  ],
)
def test_design_failures_name_the_field(capsys, args, needles):
  msg = _assert_one_line(capsys, args, *needles)
  assert "array must not contain infs" not in msg or "'" in msg


@pytest.mark.filterwarnings("error")
def test_zoh_overflow_is_an_input_error_without_runtime_warnings():
  with pytest.raises(InputError) as e:
    design_lqr(RobotParams(), Ts=1e6)
  assert "Ts = 1e+06 s" in str(e.value) and "the default parameters" in str(e.value)
  with pytest.raises(InputError) as e:
    LQRController(RobotParams(K_t=1e300))
  assert "'K_t' = 1e+300 N*m/A" in str(e.value)


def test_riccati_failure_names_ts_and_the_changed_fields():
  with pytest.raises(base.DesignError) as e:
    design_lqr(RobotParams(M=2.0), Ts=10)
  msg = str(e.value)
  assert "'M' = 2 kg" in msg and "Ts = 10 s" in msg and "Riccati" in msg


@pytest.mark.parametrize("value", [0.0, -0.1, math.nan, "0.1", True])
def test_lqr_options_are_design_errors(value):
  with pytest.raises(base.DesignError, match="Ts"):
    LQRController(Ts=value)
  with pytest.raises(base.DesignError, match="u_limit"):
    LQRController(u_limit=value)


# --- what must keep working ---------------------------------------------------


@pytest.mark.parametrize(
  "args", [[], ["--set", "M=5"], ["--set", "H=1"], ["--set", "M=1e4"], ["--timestep", "0.025"]]
)
def test_reasonable_and_silly_robots_run(capsys, args):
  code, out, err = _run(capsys, *args)
  assert code == 0 and not err, (args, err)
  assert "LQR on scenario 'tilt'" in out
