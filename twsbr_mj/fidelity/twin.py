"""The contact-free MuJoCo twin of the robot, for exact model comparisons.

The robot on the floor (``models/twsbr.xml``) reaches the rolling constraint
only through a soft contact, so its one-step map never equals the analytic
model's. The twin removes the contact and builds the rolling kinematics into
its joints, from the same :class:`~twsbr_mj.robot.params.RobotParams`:

* body ``axle`` at height R: a slide joint ``x`` along the world x axis (the
  axle's forward displacement R*theta) and a hinge ``yaw`` about z;
* two massive wheel bodies fixed to the axle at +-W/2 (mass m, diametral
  inertia J_wd: they yaw with the axle);
* body ``chassis`` on a hinge ``pitch`` about the axle (mass M, COM at L,
  inertias J_roll, J_psi, J_phi);
* four fixed tendons: ``spin_l``/``spin_r`` are the absolute wheel angles
  theta -+ W/(2R) phi (armature J_w: the wheels' spin inertia), and
  ``motor_l``/``motor_r`` the wheel angles relative to the body,
  theta -+ W/(2R) phi - psi, carrying the rotor (armature n^2 J_m), the
  friction f_m (damping) and the DC motors (affine actuators).

Its mass matrix is D(q) of :mod:`twsbr_mj.robot.analytic` at phi = 0 and any pitch,
and at upright rest its one-step map equals the analytic linear model
stepped by the same integrator (:func:`analytic_step`). Being holonomic it
lacks the non-holonomic velocity terms of the rolling robot, so only
comparisons at rest or in D are exact.

MuJoCo coordinates are z = [x, phi, psi, x', phi', psi'] (joint order);
:func:`to_analytic` maps them to x = [theta, psi, theta', psi', phi, phi'].
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from twsbr_mj.core.validators import seconds as check_seconds
from twsbr_mj.robot import analytic
from twsbr_mj.robot.mjmodel import Integrator
from twsbr_mj.robot.motor import DCMotor
from twsbr_mj.robot.params import RobotParams

TWIN_JOINTS = ("x", "yaw", "pitch")
TWIN_MOTORS = ("motor_l", "motor_r")
# indices of q = [theta, psi, phi] and of their rates in x
_Q = (0, 1, 4)
_DQ = (2, 3, 5)


def _f(v: float) -> str:
  """A float as MJCF text that parses back to the same double."""
  return repr(float(v))


def twin_xml(p: RobotParams, *, timestep: float, integrator: str) -> str:
  """MJCF text of the twin for parameters ``p``."""
  integ = Integrator.parse(integrator)
  name = {
    Integrator.EULER: "Euler",
    Integrator.IMPLICITFAST: "implicitfast",
    Integrator.IMPLICIT: "implicit",
    Integrator.RK4: "RK4",
  }[integ]
  check_seconds("timestep", timestep)
  motor = DCMotor.from_params(p)
  k = p.W / (2 * p.R)
  inv_r = 1.0 / p.R
  wheel_inertia = f"{_f(p.J_wd)} {_f(p.J_w)} {_f(p.J_wd)}"
  body_inertia = f"{_f(p.J_roll)} {_f(p.J_psi)} {_f(p.J_phi)}"
  tendons = []
  for side, sign in (("l", -1.0), ("r", 1.0)):
    tendons.append(
      f'    <fixed name="spin_{side}" armature="{_f(p.J_w)}">\n'
      f'      <joint joint="x" coef="{_f(inv_r)}"/>\n'
      f'      <joint joint="yaw" coef="{_f(sign * k)}"/>\n'
      f"    </fixed>"
    )
  for side, sign in (("l", -1.0), ("r", 1.0)):
    tendons.append(
      f'    <fixed name="motor_{side}" armature="{_f(motor.armature)}" '
      f'damping="{_f(motor.f_m)}">\n'
      f'      <joint joint="x" coef="{_f(inv_r)}"/>\n'
      f'      <joint joint="yaw" coef="{_f(sign * k)}"/>\n'
      f'      <joint joint="pitch" coef="-1"/>\n'
      f"    </fixed>"
    )
  actuators = [
    f'    <general name="motor_{side}" tendon="motor_{side}" gainprm="{_f(motor.gain)}" '
    f'biastype="affine" biasprm="0 0 {_f(-motor.back_emf_damping)}" '
    f'ctrlrange="{_f(-motor.v_supply)} {_f(motor.v_supply)}"/>'
    for side in ("l", "r")
  ]
  newline = "\n"
  return f"""<mujoco model="twsbr_twin">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="{_f(timestep)}" integrator="{name}" gravity="0 0 {_f(-p.g)}"/>
  <worldbody>
    <body name="axle" pos="0 0 {_f(p.R)}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <body name="wheel_l" pos="0 {_f(p.W / 2)} 0">
        <inertial pos="0 0 0" mass="{_f(p.m)}" diaginertia="{wheel_inertia}"/>
      </body>
      <body name="wheel_r" pos="0 {_f(-p.W / 2)} 0">
        <inertial pos="0 0 0" mass="{_f(p.m)}" diaginertia="{wheel_inertia}"/>
      </body>
      <body name="chassis">
        <joint name="pitch" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 {_f(p.L)}" mass="{_f(p.M)}" diaginertia="{body_inertia}"/>
      </body>
    </body>
  </worldbody>
  <tendon>
{newline.join(tendons)}
  </tendon>
  <actuator>
{newline.join(actuators)}
  </actuator>
</mujoco>
"""


@dataclasses.dataclass
class Twin:
  """A compiled twin: its MjModel, MJCF text and parameters."""

  params: RobotParams
  model: mujoco.MjModel
  xml: str

  @property
  def timestep(self) -> float:
    return float(self.model.opt.timestep)


def build_twin(
  params: RobotParams | None = None,
  *,
  timestep: float = 0.001,
  integrator: str = Integrator.IMPLICITFAST.value,
) -> Twin:
  """Compile the twin of ``params`` (defaults: the NXTway-GS robot)."""
  p = params if params is not None else RobotParams()
  xml = twin_xml(p, timestep=timestep, integrator=integrator)
  return Twin(params=p, model=mujoco.MjModel.from_xml_string(xml), xml=xml)


def coordinate_map(p: RobotParams) -> np.ndarray:
  """S, shape (6, 6), with z = S x: analytic state x to twin state z."""
  S = np.zeros((6, 6))
  # z = [x, phi, psi, x', phi', psi'];  x = [theta, psi, theta', psi', phi, phi']
  S[0, 0] = p.R
  S[1, 4] = 1.0
  S[2, 1] = 1.0
  S[3, 2] = p.R
  S[4, 5] = 1.0
  S[5, 3] = 1.0
  return S


def to_analytic(p: RobotParams, z: np.ndarray) -> np.ndarray:
  """Twin state z (..., 6) -> analytic x (..., 6)."""
  return np.asarray(z) @ np.linalg.inv(coordinate_map(p)).T


def set_state(twin: Twin, d: mujoco.MjData, x) -> None:
  """Put the twin in analytic state ``x`` (6,) and run mj_forward."""
  x = np.asarray(x, dtype=float)
  if x.shape != (6,):
    raise ValueError(f"x must have shape (6,), got {x.shape}")
  z = coordinate_map(twin.params) @ x
  mujoco.mj_resetData(twin.model, d)
  d.qpos[:] = z[:3]
  d.qvel[:] = z[3:]
  mujoco.mj_forward(twin.model, d)


def mass_matrix(twin: Twin, psi: float) -> np.ndarray:
  """The twin's mass matrix at pitch ``psi`` in analytic coordinates, (3, 3).

  Ordered q = [theta, psi, phi] like :func:`twsbr_mj.robot.analytic.mass_matrix`.
  """
  m = twin.model
  d = mujoco.MjData(m)
  set_state(twin, d, np.array([0.0, psi, 0.0, 0.0, 0.0, 0.0]))
  Mz = np.zeros((m.nv, m.nv))
  mujoco.mj_fullM(m, d, Mz)
  # dq_mj = T dq, T maps [theta', psi', phi'] to [x', phi', psi']
  T = np.zeros((3, 3))
  T[0, 0] = twin.params.R
  T[1, 2] = 1.0
  T[2, 1] = 1.0
  return T.T @ Mz @ T


def transition(twin: Twin, *, x=None, u=None, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
  """One-step map of the twin by mjd_transitionFD, in analytic coordinates.

  Centered differences, solver tolerance 0. Returns A (6, 6), B (6, 2) with
  x(k+1) ~ A x(k) + B u(k) around ``x`` (default upright rest) and ``u``
  (default 0 V).
  """
  m = twin.model
  saved = m.opt.tolerance
  m.opt.tolerance = 0.0
  try:
    d = mujoco.MjData(m)
    set_state(twin, d, np.zeros(6) if x is None else x)
    d.ctrl[:] = 0.0 if u is None else u
    if m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
      A, B = _step_fd(m, d, eps)  # mjd_transitionFD refuses RK4
    else:
      A = np.zeros((2 * m.nv + m.na, 2 * m.nv + m.na))
      B = np.zeros((2 * m.nv + m.na, m.nu))
      mujoco.mjd_transitionFD(m, d, eps, True, A, B, None, None)
  finally:
    m.opt.tolerance = saved
  S = coordinate_map(twin.params)
  Si = np.linalg.inv(S)
  return Si @ A @ S, Si @ B


def _step_fd(m: mujoco.MjModel, d: mujoco.MjData, eps: float) -> tuple[np.ndarray, np.ndarray]:
  """Centered differences of one mj_step; the twin's joints are all scalar.

  Returns A (2nv, 2nv), B (2nv, nu) in [qpos, qvel] order like mjd_transitionFD.
  """
  nv, nu = m.nv, m.nu
  z0 = np.concatenate([d.qpos, d.qvel])
  u0 = d.ctrl.copy()
  work = mujoco.MjData(m)

  def step(z, u):
    work.time = d.time
    work.qpos[:] = z[:nv]
    work.qvel[:] = z[nv:]
    work.ctrl[:] = u
    mujoco.mj_step(m, work)
    return np.concatenate([work.qpos, work.qvel])

  A = np.zeros((2 * nv, 2 * nv))
  B = np.zeros((2 * nv, nu))
  for j in range(2 * nv):
    dz = np.zeros(2 * nv)
    dz[j] = eps
    A[:, j] = (step(z0 + dz, u0) - step(z0 - dz, u0)) / (2 * eps)
  for j in range(nu):
    du = np.zeros(nu)
    du[j] = eps
    B[:, j] = (step(z0, u0 + du) - step(z0, u0 - du)) / (2 * eps)
  return A, B


def analytic_step(params: RobotParams, dt: float, integrator: str) -> tuple[np.ndarray, np.ndarray]:
  """The analytic model linearised at upright, stepped once like MuJoCo does.

  At rest the Coriolis terms vanish to first order, so the linear model
  q'' = Kq q + Kv q' + Bu u (from :func:`twsbr_mj.robot.analytic.linearize`) is all
  there is, and each MuJoCo integrator becomes a matrix:

  * ``implicitfast`` / ``implicit``: v+ = v + dt (I - dt Kv)^-1 (Kq q + Kv v + Bu u),
    q+ = q + dt v+ (every damping and back-EMF term is implicit, D - dt F);
  * ``euler``: the same with explicit velocity terms (the twin's damping sits
    on tendons and its back-EMF in actuators, which Euler's implicit joint
    damping does not cover);
  * ``rk4``: the classical Runge-Kutta step of x' = A x + B u with u held.

  Returns Ad (6, 6), Bd (6, 2) for x = [theta, psi, theta', psi', phi, phi'].
  """
  integ = Integrator.parse(integrator)
  check_seconds("dt", dt)
  A, B, _ = analytic.linearize(params)
  n = analytic.NX
  if integ is Integrator.RK4:
    hA = dt * A
    I = np.eye(n)
    hA2 = hA @ hA
    hA3 = hA2 @ hA
    Ad = I + hA + hA2 / 2 + hA3 / 6 + hA3 @ hA / 24
    Bd = dt * (I + hA / 2 + hA2 / 6 + hA3 / 24) @ B
    return Ad, Bd
  q, dq = list(_Q), list(_DQ)
  Kq, Kv, Bu = A[np.ix_(dq, q)], A[np.ix_(dq, dq)], B[dq]
  if integ is Integrator.EULER:
    acc_q, acc_v, acc_u = Kq, Kv, Bu
  else:
    S = np.linalg.inv(np.eye(3) - dt * Kv)
    acc_q, acc_v, acc_u = S @ Kq, S @ Kv, S @ Bu
  # v+ = v + dt (acc_q q + acc_v v + acc_u u);  q+ = q + dt v+
  Avq, Avv, Bv = dt * acc_q, np.eye(3) + dt * acc_v, dt * acc_u
  Ad = np.zeros((n, n))
  Bd = np.zeros((n, analytic.NU))
  Ad[np.ix_(dq, q)] = Avq
  Ad[np.ix_(dq, dq)] = Avv
  Ad[np.ix_(q, q)] = np.eye(3) + dt * Avq
  Ad[np.ix_(q, dq)] = dt * Avv
  Bd[dq] = Bv
  Bd[q] = dt * Bv
  return Ad, Bd
