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
from twsbr_mj.params import RobotParams, check_seconds

WHEEL_JOINTS = ("wheel_l", "wheel_r")
MOTORS = ("motor_l", "motor_r")


class ModelFileError(RuntimeError):
  """The MJCF file is missing or cannot be compiled."""


class Integrator(str, enum.Enum):
  EULER = "euler"
  IMPLICITFAST = "implicitfast"
  IMPLICIT = "implicit"
  RK4 = "rk4"

  @classmethod
  def parse(cls, value: "str | Integrator", name: str = "integrator") -> "Integrator":
    """The member for ``value``; a ValueError naming ``name`` and the choices."""
    try:
      return cls(value)
    except ValueError:
      raise ValueError(f"{name} must be one of {', '.join(i.value for i in cls)}; "
                       f"got {value!r}") from None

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

  timestep: float = 0.0005
  integrator: str = Integrator.IMPLICITFAST.value
  contact_timeconst: float = 0.001
  motor_backend: str = MotorBackend.AFFINE.value

  def __post_init__(self):
    for name in ("timestep", "contact_timeconst"):
      check_seconds(f"SimOptions.{name}", getattr(self, name))
    Integrator.parse(self.integrator, "SimOptions.integrator")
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


# elements of the MJCF that apply_params and RobotModel look up by name
REQUIRED_ELEMENTS = {
    "body": ("chassis", "wheel_l", "wheel_r"),
    "geom": ("chassis", "floor", "wheel_l_collision", "wheel_r_collision", "wheel_l_visual",
             "wheel_r_visual"),
    "site": ("imu",),
    "joint": WHEEL_JOINTS,
    "actuator": MOTORS,
    "sensor": ("chassis_floor",),
    "key": ("upright",),
}


def _check_elements(spec: mujoco.MjSpec) -> None:
  missing = [f"{kind} {name!r}" for kind, names in REQUIRED_ELEMENTS.items() for name in names
             if getattr(spec, kind)(name) is None]
  if missing:
    raise ModelFileError(f"model file lacks the robot's {', '.join(missing)}")


def apply_params(spec: mujoco.MjSpec, p: RobotParams, options: SimOptions) -> None:
  """Write every parameter-defined number of the robot into ``spec``."""
  if p.f_w != 0.0:
    # MuJoCo has no viscous wheel-floor friction; refusing beats silently
    # simulating a different robot than the analytic model.
    raise ValueError(f"parameter 'f_w' = {p.f_w!r}: the MuJoCo model supports only f_w = 0")
  _check_elements(spec)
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
    qpos[3:7] = quat_yaw_pitch(ph, ps)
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
    # Vectorised with few NumPy calls: the runner converts every control
    # period's block of ~100 rows, where per-call overhead, not arithmetic,
    # is the cost (benchmarks/closed_loop.py).
    n = qpos.shape[0]
    quat = qpos[:, 3:7]
    # body rotation matrix, row-major (R[:, 3 i + j] = R_ij), from the ten
    # products q_a q_b (a <= b): R = sum q_a q_b _QUAT_TO_MAT[ab] + _MAT_ONE
    rot = (quat[:, _QA] * quat[:, _QB]) @ _QUAT_TO_MAT
    rot += _MAT_ONE
    # axle y_b = column 1, body z_b = column 2
    phi = _unwrap_from(phi_ref, np.arctan2(-rot[:, 1], rot[:, 4]))
    c, s = np.cos(phi), np.sin(phi)
    out = np.empty((n, 6))
    psi = np.arctan2(rot[:, 2] * c + rot[:, 5] * s, rot[:, 8], out=out[:, 1])
    # world-frame angular velocity R w (summed in the order x, y, z)
    omega = rot[:, 0::3] * qvel[:, 3:4] + rot[:, 1::3] * qvel[:, 4:5] + rot[:, 2::3] * qvel[:, 5:6]
    dpsi = np.subtract(omega[:, 1] * c, omega[:, 0] * s, out=out[:, 3])
    il, ir = self.idx.wheel_qpos
    vl, vr = self.idx.wheel_dof
    out[:, 0] = psi + 0.5 * (qpos[:, il] + qpos[:, ir])
    out[:, 2] = dpsi + 0.5 * (qvel[:, vl] + qvel[:, vr])
    out[:, 4] = phi
    out[:, 5] = omega[:, 2]
    return out

  @staticmethod
  def positions(qpos: np.ndarray) -> np.ndarray:
    """Axle midpoint on the floor, (N, nq) -> (N, 2) [m]."""
    return qpos[:, 0:2].copy()


def _quat_to_mat() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
  """Constant maps for R(q) = sum_{a<=b} q_a q_b M[ab] + C, q = (w, x, y, z).

  Returns (a, b) index arrays of the ten products, M (10, 9) and C (9,)."""
  w, x, y, z = range(4)
  terms = {0: [(y, y, -2), (z, z, -2)], 1: [(x, y, 2), (w, z, -2)], 2: [(x, z, 2), (w, y, 2)],
           3: [(x, y, 2), (w, z, 2)], 4: [(x, x, -2), (z, z, -2)], 5: [(y, z, 2), (w, x, -2)],
           6: [(x, z, 2), (w, y, -2)], 7: [(y, z, 2), (w, x, 2)], 8: [(x, x, -2), (y, y, -2)]}
  pairs = [(a, b) for a in range(4) for b in range(a, 4)]
  m = np.zeros((len(pairs), 9))
  for col, entries in terms.items():
    for a, b, v in entries:
      m[pairs.index((min(a, b), max(a, b))), col] += v
  one = np.zeros(9)
  one[[0, 4, 8]] = 1.0
  qa, qb = (np.array(v) for v in zip(*pairs))
  return qa, qb, m, one


_QA, _QB, _QUAT_TO_MAT, _MAT_ONE = _quat_to_mat()


def _unwrap_from(ref: float, raw: np.ndarray) -> np.ndarray:
  """np.unwrap(concatenate([[ref], raw]))[1:], exactly, with less overhead.

  The common case (no jump of pi or more inside ``raw``) needs only the
  first correction, which np.unwrap would add to every sample.
  """
  if raw.shape[0] == 0:
    return raw.copy()
  if raw.shape[0] > 1 and np.abs(raw[1:] - raw[:-1]).max() >= np.pi:
    return np.unwrap(np.concatenate([[ref], raw]))[1:]
  d0 = float(raw[0]) - float(ref)
  if abs(d0) < np.pi:
    return raw + 0.0
  mod = (d0 + np.pi) % (2 * np.pi) - np.pi  # np.unwrap's correction, in the same float steps
  if mod == -np.pi and d0 > 0:
    mod = np.pi
  return raw + (mod - d0)


def quat_yaw_pitch(phi, psi) -> np.ndarray:
  """wxyz quaternion of R_z(phi) R_y(psi): scalars -> (4,), arrays (n,) -> (n, 4)."""
  cf, sf = np.cos(phi / 2), np.sin(phi / 2)
  cp, sp = np.cos(psi / 2), np.sin(psi / 2)
  return np.stack([cf * cp, -sf * sp, cf * sp, sf * cp], axis=-1)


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
