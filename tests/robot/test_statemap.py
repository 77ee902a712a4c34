"""The map between x = [theta, psi, theta', psi', phi, phi'] and MuJoCo's qpos/qvel.

References: poses and velocities built by hand from rotation matrices
(mujoco.mju_mat2Quat, not the module's quaternion helper), the contact
forces MuJoCo reports, and the kinematics of rolling.
"""

import mujoco
import numpy as np
import pytest

from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.robot.params import RobotParams


def _rz(a):
  c, s = np.cos(a), np.sin(a)
  return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _ry(a):
  c, s = np.cos(a), np.sin(a)
  return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _quat(R: np.ndarray) -> np.ndarray:
  q = np.zeros(4)
  mujoco.mju_mat2Quat(q, R.ravel())
  return q


def _hand_pose(robot, d, *, theta, psi, phi, dtheta=0.0, dpsi=0.0, dphi=0.0):
  """qpos/qvel written from first principles: R = R_z(phi) R_y(psi)."""
  p = robot.params
  k = p.W / (2 * p.R)
  R = _rz(phi) @ _ry(psi)
  mujoco.mj_resetData(robot.model, d)
  d.qpos[0:3] = [0.1, 0.2, robot.rest_height]
  d.qpos[3:7] = _quat(R)
  il, ir = robot.idx.wheel_qpos
  d.qpos[il] = theta - k * phi - psi  # hinge = absolute wheel angle - pitch
  d.qpos[ir] = theta + k * phi - psi
  omega_world = dphi * np.array([0, 0, 1.0]) + dpsi * (_rz(phi) @ [0, 1.0, 0])
  d.qvel[0:3] = p.R * dtheta * np.array([np.cos(phi), np.sin(phi), 0])
  d.qvel[3:6] = R.T @ omega_world  # free joint: angular velocity in the body frame
  vl, vr = robot.idx.wheel_dof
  d.qvel[vl] = dtheta - k * dphi - dpsi
  d.qvel[vr] = dtheta + k * dphi - dpsi
  mujoco.mj_forward(robot.model, d)
  return R


def test_pitch_is_measured_in_the_yaw_frame(robot):
  d = robot.make_data()
  R = _hand_pose(robot, d, theta=0.4, psi=0.2, phi=1.2, dtheta=1.5, dpsi=-0.7, dphi=2.0)
  x = robot.state(d, phi_ref=1.0)
  np.testing.assert_allclose(x, [0.4, 0.2, 1.5, -0.7, 1.2, 2.0], rtol=0, atol=1e-12)
  # the naive formula reads the pitch off the world x-z plane: wrong once turned
  naive = np.arctan2(R[0, 2], R[2, 2])
  assert naive == pytest.approx(np.arctan(np.cos(1.2) * np.tan(0.2)), rel=1e-12)
  assert abs(naive - 0.2) > 0.1  # 0.075 rad instead of 0.2
  # and it is right only at phi = 0
  _hand_pose(robot, d, theta=0.0, psi=0.2, phi=0.0)
  R0 = d.xmat[robot.idx.chassis_body].reshape(3, 3)
  assert np.arctan2(R0[0, 2], R0[2, 2]) == pytest.approx(0.2, rel=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_random_states(robot, seed):
  d = robot.make_data()
  rng = np.random.default_rng(seed)
  for _ in range(20):
    x = rng.uniform(-1, 1, 6) * [20.0, 1.4, 10.0, 8.0, 12.0, 8.0]  # yaw up to +-12 rad
    robot.set_state(d, x)
    # phi_ref anywhere within pi of the true yaw picks its branch
    back = robot.state(d, phi_ref=x[4] + rng.uniform(-3.0, 3.0))
    np.testing.assert_allclose(back, x, rtol=0, atol=1e-11)
    # the same through the hand-built pose
    _hand_pose(robot, d, theta=x[0], psi=x[1], phi=x[4], dtheta=x[2], dpsi=x[3], dphi=x[5])
    np.testing.assert_allclose(robot.state(d, phi_ref=x[4]), x, rtol=0, atol=1e-11)


def test_yaw_branch_follows_phi_ref(robot):
  d = robot.make_data()
  x = np.array([0.0, 0.1, 0.0, 0.0, 7.0, 0.0])
  robot.set_state(d, x)
  assert robot.state(d, phi_ref=7.0)[4] == pytest.approx(7.0, abs=1e-12)
  assert robot.state(d, phi_ref=0.0)[4] == pytest.approx(7.0 - 2 * np.pi, abs=1e-12)
  assert robot.state(d, phi_ref=-6.0)[4] == pytest.approx(7.0 - 4 * np.pi, abs=1e-12)
  # pitch is unaffected by the branch
  assert robot.state(d, phi_ref=0.0)[1] == pytest.approx(0.1, abs=1e-12)


@pytest.mark.parametrize(
  "phis, ref",
  [
    (np.linspace(-1.0, 12.0, 400), -1.0),  # smooth, crossing +-pi several times
    (np.linspace(20.0, 21.0, 50), 20.0),  # first sample far from zero
    (np.linspace(3.0, -9.0, 37), 3.1),  # coarse: steps of 0.33 rad, turning clockwise
  ],
)
def test_states_unwraps_a_sequence(robot, phis, ref):
  d = robot.make_data()
  qpos, qvel = [], []
  for i, ph in enumerate(phis):
    _hand_pose(robot, d, theta=0.01 * i, psi=0.3 * np.sin(i), phi=ph, dphi=1.0)
    qpos.append(d.qpos.copy())
    qvel.append(d.qvel.copy())
  x = robot.states(np.array(qpos), np.array(qvel), phi_ref=ref)
  assert x.shape == (len(phis), 6)
  np.testing.assert_allclose(x[:, 4], phis, rtol=0, atol=1e-11)
  np.testing.assert_allclose(x[:, 1], 0.3 * np.sin(np.arange(len(phis))), rtol=0, atol=1e-11)


def test_sign_conventions(robot):
  p = robot.params
  d = robot.make_data()
  m = robot.model
  wl = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "wheel_l")
  ch = robot.idx.chassis_body
  robot.set_state(d, [0, 0.2, 1.0, 0, 0, 0])
  assert d.xpos[wl, 1] == pytest.approx(p.W / 2, rel=1e-12)  # left wheel at +y
  assert d.xipos[ch, 0] == pytest.approx(p.L * np.sin(0.2), rel=1e-12)  # psi > 0 leans forward
  assert d.qvel[0] == pytest.approx(p.R * 1.0, rel=1e-12)  # theta' > 0 rolls to +x
  robot.set_state(d, [0, 0, 0, 0, 0.5, 0])
  # phi > 0 is counter-clockwise: the heading turns from +x toward +y
  heading = d.xmat[ch].reshape(3, 3)[:, 0]
  np.testing.assert_allclose(heading, [np.cos(0.5), np.sin(0.5), 0], atol=1e-12)


def test_wheel_angles_follow_rolling(robot):
  # theta is the mean absolute wheel angle; theta_l,r = theta -+ W/(2R) phi
  p = robot.params
  k = p.W / (2 * p.R)
  d = robot.make_data()
  th, ps, ph = 0.7, 0.25, 1.1
  robot.set_state(d, [th, ps, 0, 0, ph, 0])
  for side, sign in (("l", -1.0), ("r", 1.0)):
    b = mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_BODY, f"wheel_{side}")
    xw = d.xmat[b].reshape(3, 3)[:, 0]  # R_z(phi) R_y(theta_i) e_x
    absolute = np.arctan2(-xw[2], xw[0] * np.cos(ph) + xw[1] * np.sin(ph))
    assert absolute == pytest.approx(th + sign * k * ph, abs=1e-12)


@pytest.mark.parametrize("seed", [3, 4])
def test_set_state_rolls_without_slip(robot, seed):
  # the wheels' material points under the axle have zero velocity
  p = robot.params
  d = robot.make_data()
  rng = np.random.default_rng(seed)
  res = np.zeros(6)
  for _ in range(5):
    x = rng.uniform(-1, 1, 6) * [5.0, 0.8, 6.0, 4.0, 6.0, 5.0]
    robot.set_state(d, x, position=(0.3, -0.2))
    for side in ("l", "r"):
      b = mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_BODY, f"wheel_{side}")
      mujoco.mj_objectVelocity(robot.model, d, mujoco.mjtObj.mjOBJ_BODY, b, res, 0)
      v_contact = res[3:] + np.cross(res[:3], [0, 0, -p.R])
      assert np.max(np.abs(v_contact)) <= 1e-12 * (1 + np.max(np.abs(x)))
    np.testing.assert_allclose(RobotModel.positions(d.qpos[None])[0], [0.3, -0.2], atol=0)


def _normal_force(m, d) -> float:
  f = np.zeros(6)
  total = 0.0
  for i in range(d.ncon):
    mujoco.mj_contactForce(m, d, i, f)
    total += f[0]
  return total


@pytest.mark.parametrize("params", [RobotParams(), RobotParams(M=1.2, R=0.05)], ids=["defaults", "heavier"])
def test_placed_at_rest_without_settling_jolt(params):
  robot = RobotModel(params)
  m = robot.model
  d = robot.make_data()
  weight = (params.M + 2 * params.m) * params.g
  robot.set_state(d, np.zeros(6))
  assert d.ncon == 2  # one contact under each wheel
  assert _normal_force(m, d) == pytest.approx(weight, rel=1e-6)
  z0 = d.qpos[2]
  vz, fn = [], []
  for _ in range(50):  # 50 ms, zero volts, upright
    mujoco.mj_step(m, d)
    vz.append(d.qvel[2])
    fn.append(_normal_force(m, d))
  assert np.max(np.abs(vz)) <= 1e-6  # measured 3e-11 m/s
  assert abs(d.qpos[2] - z0) <= 1e-9
  assert np.max(np.abs(np.array(fn) / weight - 1)) <= 1e-5
  # a placement that ignores the contact's resting depth does jolt
  mujoco.mj_resetData(m, d)
  d.qpos[2] = params.R
  mujoco.mj_forward(m, d)
  vz = []
  for _ in range(50):
    mujoco.mj_step(m, d)
    vz.append(d.qvel[2])
  assert np.max(np.abs(vz)) > 1e-3


def test_set_state_refuses_a_bad_shape(robot):
  d = robot.make_data()
  with pytest.raises(ValueError, match=r"shape \(6,\)"):
    robot.set_state(d, np.zeros(5))
