"""The MuJoCo robot built from parameters, and the map between its state and x.

``models/twsbr.xml`` holds the defaults; :func:`build` loads it as a
``mujoco.MjSpec``, writes every number that a :class:`RobotParams` defines
(masses, inertias, geometry, motor) and compiles it. So one parameter set
yields both this model and the analytic one.

State map (conventions in the README):

* theta: mean absolute wheel angle = psi + mean(hinge angles);
* psi: body pitch measured in the yaw frame,
  psi = atan2(z_b . (cos phi, sin phi, 0), z_b . z) with z_b the body's z
  axis. (atan2(R[0,2], R[2,2]) is only right at phi = 0.)
* phi: yaw from the axle direction y_b, unwrapped continuously.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib.resources
from pathlib import Path

import mujoco
import numpy as np
from scipy import optimize

from twsbr_mj.motor import DCMotor, MotorBackend
from twsbr_mj.params import RobotParams

WHEEL_JOINTS = ("wheel_l", "wheel_r")
MOTORS = ("motor_l", "motor_r")


class ModelFileError(RuntimeError):
  """The MJCF file is missing or cannot be compiled."""


class Integrator(str, enum.Enum):
  EULER = "euler"
  IMPLICITFAST = "implicitfast"
  IMPLICIT = "implicit"
  RK4 = "rk4"

  @property
  def mj(self) -> int:
    return {
        Integrator.EULER: mujoco.mjtIntegrator.mjINT_EULER,
        Integrator.IMPLICITFAST: mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
        Integrator.IMPLICIT: mujoco.mjtIntegrator.mjINT_IMPLICIT,
        Integrator.RK4: mujoco.mjtIntegrator.mjINT_RK4,
    }[self]


@dataclasses.dataclass(frozen=True)
class SimOptions:
  """Physics settings (chosen by measurement, see README "Fidelity").

  Attributes:
    timestep: physics step [s].
    integrator: one of :class:`Integrator`.
    contact_timeconst: solref time constant of the wheel-floor contact [s];
      about 2 * timestep keeps the contact apart from the motor's fast mode.
    motor_backend: one of :class:`twsbr_mj.motor.MotorBackend`.
  """

  timestep: float = 0.001
  integrator: str = Integrator.EULER.value
  contact_timeconst: float = 0.002
  motor_backend: str = MotorBackend.AFFINE.value

  def __post_init__(self):
    for name in ("timestep", "contact_timeconst"):
      v = getattr(self, name)
      if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
        raise ValueError(f"SimOptions.{name} must be a positive number of seconds, got {v!r}")
    try:
      Integrator(self.integrator)
    except ValueError:
      raise ValueError(f"SimOptions.integrator must be one of "
                       f"{', '.join(i.value for i in Integrator)}; got {self.integrator!r}") from None
    MotorBackend.parse(self.motor_backend)


def default_model_path() -> Path:
  """The packaged ``twsbr.xml`` (installed as package data twsbr_mj.models)."""
  try:
    res = importlib.resources.files("twsbr_mj.models").joinpath("twsbr.xml")
    with importlib.resources.as_file(res) as path:
      if path.is_file():
        return Path(path)
  except ModuleNotFoundError:
    pass
  # a source checkout without installation
  return Path(__file__).resolve().parent.parent / "models" / "twsbr.xml"


def load_spec(path: str | Path | None = None) -> mujoco.MjSpec:
  """Parse the MJCF file into a spec; a clear ModelFileError if it cannot."""
  path = Path(path) if path is not None else default_model_path()
  if not path.is_file():
    raise ModelFileError(f"model file {str(path)!r} does not exist")
  try:
    return mujoco.MjSpec.from_file(str(path))
  except Exception as e:  # mujoco raises ValueError with the parser's message
    raise ModelFileError(f"model file {str(path)!r} is not valid MJCF: {e}") from None


def apply_params(spec: mujoco.MjSpec, p: RobotParams, options: SimOptions) -> None:
  """Write every parameter-defined number of the robot into ``spec``."""
  if p.f_w != 0.0:
    # MuJoCo has no viscous wheel-floor friction; refusing beats silently
    # simulating a different robot than the analytic model.
    raise ValueError(f"parameter 'f_w' = {p.f_w!r}: the MuJoCo model supports only f_w = 0")
  spec.option.timestep = options.timestep
  spec.option.integrator = Integrator(options.integrator).mj
  spec.option.gravity = [0.0, 0.0, -p.g]

  chassis = spec.body("chassis")
  chassis.pos = [0.0, 0.0, p.R]
  chassis.mass = p.M
  chassis.ipos = [0.0, 0.0, p.L]
  chassis.inertia = [p.J_roll, p.J_psi, p.J_phi]
  chassis.iquat = [1.0, 0.0, 0.0, 0.0]
  box = spec.geom("chassis")
  box.size = [p.D / 2, p.W / 2, p.H / 2]
  box.pos = [0.0, 0.0, p.H / 2]
  spec.site("imu").pos = [0.0, 0.0, p.L]

  for side, sign in (("l", 1.0), ("r", -1.0)):
    wheel = spec.body(f"wheel_{side}")
    wheel.pos = [0.0, sign * p.W / 2, 0.0]
    wheel.mass = p.m
    wheel.ipos = [0.0, 0.0, 0.0]
    wheel.inertia = [p.J_wd, p.J_w, p.J_wd]
    wheel.iquat = [1.0, 0.0, 0.0, 0.0]
    collision = spec.geom(f"wheel_{side}_collision")
    collision.size = [p.R, 0.0, 0.0]
    collision.solref = [options.contact_timeconst, 1.0]
    visual = spec.geom(f"wheel_{side}_visual")
    visual.size = [p.R, visual.size[1], 0.0]
  spec.geom("floor").solref = [options.contact_timeconst, 1.0]

  DCMotor.from_params(p).install(spec, MOTORS, WHEEL_JOINTS, options.motor_backend)
  key = spec.key("upright")
  key.qpos = [0.0, 0.0, p.R, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]


@dataclasses.dataclass(frozen=True)
class Indices:
  chassis_body: int
  wheel_qpos: tuple[int, int]
  wheel_dof: tuple[int, int]
  contact_sensor: int  # sensordata address of chassis-floor "found"


class RobotModel:
  """A compiled robot: MjModel, its parameters and the x <-> MuJoCo state map."""

  def __init__(self, params: RobotParams | None = None, options: SimOptions | None = None,
               *, model_path: str | Path | None = None):
    self.params = params if params is not None else RobotParams()
    self.options = options if options is not None else SimOptions()
    spec = load_spec(model_path)
    apply_params(spec, self.params, self.options)
    try:
      self.model = spec.compile()
    except Exception as e:
      raise ModelFileError(f"model does not compile with these parameters: {e}") from None
    self.xml = spec.to_xml()
    m = self.model
    jl, jr = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in WHEEL_JOINTS)
    sensor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "chassis_floor")
    self.idx = Indices(
        chassis_body=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis"),
        wheel_qpos=(int(m.jnt_qposadr[jl]), int(m.jnt_qposadr[jr])),
        wheel_dof=(int(m.jnt_dofadr[jl]), int(m.jnt_dofadr[jr])),
        contact_sensor=int(m.sensor_adr[sensor]))
    self.rest_height = _resting_height(m, self.params.R)

  @property
  def timestep(self) -> float:
    return float(self.model.opt.timestep)

  def make_data(self) -> mujoco.MjData:
    return mujoco.MjData(self.model)

  # --- x -> MuJoCo ---------------------------------------------------------
  def set_state(self, d: mujoco.MjData, x, *, position=(0.0, 0.0)) -> None:
    """Place the robot in state ``x`` (6,) with its wheels resting on the floor.

    The axle midpoint goes to ``position`` (m, world x/y) at the height where
    the contact carries the robot's weight, so the run starts without a
    settling jolt. Wheel hinge angles follow the rolling relation
    theta_l,r = theta -+ W/(2R) phi.
    """
    x = np.asarray(x, dtype=float)
    if x.shape != (6,):
      raise ValueError(f"x must have shape (6,), got {x.shape}")
    p = self.params
    th, ps, dth, dps, ph, dph = x
    mujoco.mj_resetData(self.model, d)
    k = p.W / (2 * p.R)
    qpos = d.qpos
    qpos[0:3] = [position[0], position[1], self.rest_height]
    qpos[3:7] = _quat_yaw_pitch(ph, ps)
    il, ir = self.idx.wheel_qpos
    qpos[il] = th - k * ph - ps
    qpos[ir] = th + k * ph - ps
    qvel = d.qvel
    qvel[0:3] = [p.R * dth * np.cos(ph), p.R * dth * np.sin(ph), 0.0]
    # body angular velocity psi' e2 + phi' z, in the body frame
    qvel[3:6] = [-dph * np.sin(ps), dps, dph * np.cos(ps)]
    vl, vr = self.idx.wheel_dof
    qvel[vl] = dth - k * dph - dps
    qvel[vr] = dth + k * dph - dps
    mujoco.mj_forward(self.model, d)

  # --- MuJoCo -> x ---------------------------------------------------------
  def state(self, d: mujoco.MjData, *, phi_ref: float = 0.0) -> np.ndarray:
    """x (6,) of one MjData; ``phi_ref`` picks the branch of the yaw angle."""
    return self.states(d.qpos[None, :], d.qvel[None, :], phi_ref=phi_ref)[0]

  def states(self, qpos: np.ndarray, qvel: np.ndarray, *, phi_ref: float = 0.0) -> np.ndarray:
    """x for a sequence: qpos (N, nq), qvel (N, nv) -> (N, 6).

    Yaw is unwrapped along the sequence, starting from the branch nearest
    ``phi_ref``.
    """
    w, qx, qy, qz = qpos[:, 3], qpos[:, 4], qpos[:, 5], qpos[:, 6]
    # columns of the body rotation matrix in world coordinates
    xb = np.stack([1 - 2 * (qy**2 + qz**2), 2 * (qx * qy + w * qz), 2 * (qx * qz - w * qy)], 1)
    yb = np.stack([2 * (qx * qy - w * qz), 1 - 2 * (qx**2 + qz**2), 2 * (qy * qz + w * qx)], 1)
    zb = np.stack([2 * (qx * qz + w * qy), 2 * (qy * qz - w * qx), 1 - 2 * (qx**2 + qy**2)], 1)
    phi_raw = np.arctan2(-yb[:, 0], yb[:, 1])
    phi = np.unwrap(np.concatenate([[phi_ref], phi_raw]))[1:]
    c, s = np.cos(phi), np.sin(phi)
    psi = np.arctan2(zb[:, 0] * c + zb[:, 1] * s, zb[:, 2])
    wl = qvel[:, 3:6]
    omega = xb * wl[:, 0:1] + yb * wl[:, 1:2] + zb * wl[:, 2:3]
    dpsi = -omega[:, 0] * s + omega[:, 1] * c
    dphi = omega[:, 2]
    il, ir = self.idx.wheel_qpos
    vl, vr = self.idx.wheel_dof
    theta = psi + 0.5 * (qpos[:, il] + qpos[:, ir])
    dtheta = dpsi + 0.5 * (qvel[:, vl] + qvel[:, vr])
    return np.stack([theta, psi, dtheta, dpsi, phi, dphi], 1)

  @staticmethod
  def positions(qpos: np.ndarray) -> np.ndarray:
    """Axle midpoint on the floor, (N, nq) -> (N, 2) [m]."""
    return qpos[:, 0:2].copy()


def _quat_yaw_pitch(phi: float, psi: float) -> np.ndarray:
  """wxyz quaternion of R_z(phi) R_y(psi)."""
  cf, sf = np.cos(phi / 2), np.sin(phi / 2)
  cp, sp = np.cos(psi / 2), np.sin(psi / 2)
  return np.array([cf * cp, -sf * sp, cf * sp, sf * cp])


def _resting_height(m: mujoco.MjModel, wheel_radius: float) -> float:
  """Axle height at which the soft contact carries the weight (qacc_z = 0).

  MuJoCo contacts are soft: at rest the wheels sink by a small depth that
  depends on solref/solimp and the mass. Starting at that depth avoids the
  settling jolt (measured 0.37 m/s slip spikes otherwise).
  """
  d = mujoco.MjData(m)

  def vertical_acc(z: float) -> float:
    mujoco.mj_resetData(m, d)
    d.qpos[2] = z
    mujoco.mj_forward(m, d)
    return float(d.qacc[2])

  lo, hi = wheel_radius - 5e-3, wheel_radius
  if not (vertical_acc(lo) > 0 > vertical_acc(hi)):
    raise ModelFileError("cannot find the wheels' resting height: check the contact settings")
  return float(optimize.brentq(vertical_acc, lo, hi, xtol=1e-13, rtol=1e-14))
