"""The DC motor: the torque law, its three MuJoCo backends, the callbacks' guard.

Reference: Yamamoto's motor written out here,
tau = n K_t / R_m (v - n K_b omega) - f_m omega, omega the wheel's rate
relative to the body. MuJoCo's side is read back from the simulation: the
actuator's generalised force plus the hinge's damping force after
mj_forward with a given ctrl and qvel.
"""

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import motor
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions, apply_params, load_spec
from twsbr_mj.robot.motor import DCMotor, MotorBackend
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

BACKENDS = [b.value for b in MotorBackend]
PARAMS = {
  "nxtway": RobotParams(),
  "geared": RobotParams(n=2.0, f_m=0.01, K_t=0.25, K_b=0.5, R_m=4.0, v_supply=9.0),
}


def yamamoto_torque(p: RobotParams, v, omega):
  v, omega = np.asarray(v, dtype=float), np.asarray(omega, dtype=float)
  return p.n * p.K_t / p.R_m * (v - p.n * p.K_b * omega) - p.f_m * omega


@pytest.fixture(autouse=True)
def no_stray_callbacks():
  """Every test starts and ends with no global MuJoCo actuator callbacks."""
  assert mujoco.get_mjcb_act_gain() is None and mujoco.get_mjcb_act_bias() is None, (
    "an earlier test left global MuJoCo actuator callbacks installed"
  )
  yield
  leftover = (mujoco.get_mjcb_act_gain(), mujoco.get_mjcb_act_bias())
  mujoco.set_mjcb_act_gain(None)
  mujoco.set_mjcb_act_bias(None)
  assert leftover == (None, None)


def _random_inputs(p, seed, n=25):
  rng = np.random.default_rng(seed)
  v = rng.uniform(-p.v_supply, p.v_supply, (n, 2))
  omega = rng.uniform(-40.0, 40.0, (n, 2))
  return v, omega


def _mujoco_torques(robot: RobotModel, v, omega, *, model=None) -> tuple[np.ndarray, np.ndarray]:
  """(actuator force * gear + damping, qfrc_actuator + damping), each (n, 2).

  ``model`` replaces ``robot.model`` (same layout, different actuators).
  """
  m = robot.model if model is None else model
  d = mujoco.MjData(m)
  dofs = list(robot.idx.wheel_dof)
  a, b = [], []
  for vi, wi in zip(v, omega):
    mujoco.mj_resetData(m, d)
    d.qpos[2] = robot.rest_height
    d.ctrl[:] = vi
    d.qvel[dofs] = wi
    mujoco.mj_forward(m, d)
    damper = d.qfrc_damper[dofs]
    a.append(d.actuator_force * m.actuator_gear[:, 0] + damper)
    b.append(d.qfrc_actuator[dofs] + damper)
  return np.array(a), np.array(b)


def test_dcmotor_torque_is_yamamotos_law():
  for p in PARAMS.values():
    v, w = _random_inputs(p, 0)
    mot = DCMotor.from_params(p)
    np.testing.assert_allclose(mot.torque(v, w), yamamoto_torque(p, v, w), rtol=1e-14, atol=1e-16)
    # scalars broadcast too
    assert float(mot.torque(1.0, 0.0)) == pytest.approx(p.n * p.K_t / p.R_m, rel=1e-15)
    assert mot.armature == pytest.approx(p.n**2 * p.J_m, rel=1e-15)
    # the motor's constants are the analytic model's
    assert mot.gain == pytest.approx(p.alpha, rel=1e-15)
    assert mot.back_emf_damping + mot.f_m == pytest.approx(p.beta, rel=1e-15)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("pname", list(PARAMS))
def test_backend_torque_equals_formula(backend, pname):
  p = PARAMS[pname]
  robot = RobotModel(p, SimOptions(motor_backend=backend))
  v, w = _random_inputs(p, 1)
  if backend == "callback":
    with motor.callback_backend():
      via_force, via_qfrc = _mujoco_torques(robot, v, w)
  else:
    via_force, via_qfrc = _mujoco_torques(robot, v, w)
  ref = yamamoto_torque(p, v, w)
  scale = np.max(np.abs(ref))
  assert np.max(np.abs(via_force - ref)) <= 1e-12 * scale
  assert np.max(np.abs(via_qfrc - ref)) <= 1e-12 * scale


@pytest.mark.parametrize("backend", BACKENDS)
def test_voltage_saturates_at_the_supply(backend):
  p = RobotParams(v_supply=6.0)
  robot = RobotModel(p, SimOptions(motor_backend=backend))
  v = np.array([[20.0, -20.0], [6.0, -6.0]])
  w = np.array([[3.0, -2.0], [3.0, -2.0]])
  if backend == "callback":
    with motor.callback_backend():
      tau, _ = _mujoco_torques(robot, v, w)
  else:
    tau, _ = _mujoco_torques(robot, v, w)
  np.testing.assert_allclose(tau[0], tau[1], rtol=1e-14)
  np.testing.assert_allclose(tau[1], yamamoto_torque(p, v[1], w[1]), rtol=1e-12)


def test_only_the_callback_backend_needs_callbacks():
  for backend in BACKENDS:
    m = RobotModel(options=SimOptions(motor_backend=backend)).model
    assert motor.uses_callbacks(m) == (backend == "callback")


def test_dcmotor_mapping_exact_and_naive_mapping_off():
  p = RobotParams()
  exact = RobotModel(p, SimOptions(motor_backend="dcmotor"))
  # the naive use of <dcmotor>: motorconst = "K_t K_b", resistance = R_m
  spec = load_spec()
  apply_params(spec, p, SimOptions(motor_backend="dcmotor"))
  for name in ("motor_l", "motor_r"):
    act = spec.actuator(name)
    act.set_to_dcmotor(motorconst=[p.K_t, p.K_b], resistance=p.R_m)
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.ctrlrange = [-p.v_supply, p.v_supply]
  naive = spec.compile()
  v1 = np.array([[1.0, 1.0]])
  w0 = np.zeros((1, 2))
  per_volt = p.K_t / p.R_m  # n = 1
  tau_exact, _ = _mujoco_torques(exact, v1, w0)
  tau_naive, _ = _mujoco_torques(exact, v1, w0, model=naive)
  assert tau_exact[0, 0] == pytest.approx(per_volt, rel=1e-12)
  # one constant sqrt(K_t K_b) for torque: sqrt(K_b/K_t) = 1.215, 21.5% too strong
  ratio = tau_naive[0, 0] / per_volt
  assert ratio == pytest.approx(np.sqrt(p.K_b / p.K_t), rel=1e-9)
  assert round(100 * (ratio - 1), 1) == 21.5
  # its back-EMF damping K_t K_b / R_m happens to be right
  emf_naive, _ = _mujoco_torques(exact, np.zeros((1, 2)), np.ones((1, 2)), model=naive)
  assert emf_naive[0, 0] == pytest.approx(-(p.K_t * p.K_b / p.R_m + p.f_m), rel=1e-12)


# --- trajectories ---------------------------------------------------------------


def _trajectory(backend: str, integrator: str) -> np.ndarray:
  robot = RobotModel(
    RobotParams(),
    SimOptions(motor_backend=backend, integrator=integrator, timestep=0.001, contact_timeconst=0.002),
  )
  scenario = scenarios.BUILTIN["tilt"].with_changes(duration=1.0)
  ep = sim.run(robot, LQRController(robot.params), scenario)
  assert ep.status is sim.EpisodeStatus.COMPLETED, ep.message
  assert ep.x.shape == (1001, 6)
  return ep.x


@pytest.fixture(scope="module")
def trajectories() -> dict:
  return {(b, i): _trajectory(b, i) for b in BACKENDS for i in ("euler", "implicitfast")}


def test_backends_same_trajectory_under_euler(trajectories):
  # Euler integrates only joint damping implicitly; back-EMF is explicit for
  # every backend, so all three are the same discrete system
  ref = trajectories[("affine", "euler")]
  for b in ("callback", "dcmotor"):
    assert np.max(np.abs(trajectories[(b, "euler")] - ref)) <= 1e-9, b


def test_implicitfast_treats_the_callback_backend_explicitly(trajectories):
  # measured behaviour, documented: implicitfast differentiates the affine and
  # the native dcmotor back-EMF (same trajectory), but not a Python callback,
  # which therefore runs exactly as under Euler
  aff = trajectories[("affine", "implicitfast")]
  assert np.max(np.abs(trajectories[("dcmotor", "implicitfast")] - aff)) <= 1e-9
  cb = trajectories[("callback", "implicitfast")]
  assert np.max(np.abs(cb - trajectories[("callback", "euler")])) <= 1e-12
  # so callback and affine disagree under implicitfast (theta' by ~0.36 rad/s)
  assert np.max(np.abs(cb[:, 2] - aff[:, 2])) > 1e-2


# --- the callbacks' guard --------------------------------------------------------


def _sentinel_gain(m, d, i):
  return 0.0


def _sentinel_bias(m, d, i):
  return 0.0


def test_callback_backend_installs_and_restores():
  with motor.callback_backend():
    assert mujoco.get_mjcb_act_gain() is not None and mujoco.get_mjcb_act_bias() is not None
  assert mujoco.get_mjcb_act_gain() is None and mujoco.get_mjcb_act_bias() is None


def test_callback_backend_restores_previous_callbacks_on_error():
  mujoco.set_mjcb_act_gain(_sentinel_gain)
  mujoco.set_mjcb_act_bias(_sentinel_bias)
  try:
    with pytest.raises(RuntimeError, match="boom"):
      with motor.callback_backend():
        assert mujoco.get_mjcb_act_gain() is not _sentinel_gain
        raise RuntimeError("boom")
    assert mujoco.get_mjcb_act_gain() is _sentinel_gain
    assert mujoco.get_mjcb_act_bias() is _sentinel_bias
  finally:
    mujoco.set_mjcb_act_gain(None)
    mujoco.set_mjcb_act_bias(None)


def test_callback_backend_nests():
  # a nested block (e.g. a plant's advance inside a user's block) must not
  # deadlock; checked in a subprocess so that a regression cannot hang the suite
  code = (
    "import mujoco\nfrom twsbr_mj.robot import motor\n"
    "with motor.callback_backend():\n"
    "  outer = mujoco.get_mjcb_act_gain()\n"
    "  with motor.callback_backend():\n"
    "    pass\n"
    "  assert mujoco.get_mjcb_act_gain() is outer\n"
    "assert mujoco.get_mjcb_act_gain() is None\n"
    "print('ok')\n"
  )
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
  assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_backend_names():
  assert MotorBackend.parse("dcmotor") is MotorBackend.DCMOTOR
  assert MotorBackend.parse("DCMotor") is MotorBackend.DCMOTOR  # any case, like the CLI
  with pytest.raises(InputError, match="affine, callback, dcmotor"):
    MotorBackend.parse("hydraulic")
