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
import math
import sys
import threading
import warnings
from pathlib import Path

import mujoco
import numpy as np

from twsbr_mj.core import choices, roots, validators  # roots: not scipy.optimize, 0.3 s to import
from twsbr_mj.core.choices import CONTACT_CONES
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot.motor import DCMotor, MotorBackend
from twsbr_mj.robot.params import ParameterError, RobotParams, describe_changes, name_fields

WHEEL_JOINTS = ("wheel_l", "wheel_r")
MOTORS = ("motor_l", "motor_r")


# the elliptic cone's frictional-to-normal impedance ratio: 100 makes the tangential
# constraint nearly hard (sagittal eigenvalues to 5e-5 on the robustness box's corners)
ELLIPTIC_IMPRATIO = 100.0


class ModelFileError(RuntimeError):
  """The MJCF file is missing or cannot be compiled."""


class Integrator(str, enum.Enum):
  EULER = "euler"
  IMPLICITFAST = "implicitfast"
  IMPLICIT = "implicit"
  RK4 = "rk4"

  @classmethod
  def parse(cls, value: str | Integrator, name: str = "integrator") -> Integrator:
    """The member for ``value`` (any case); an InputError naming ``name`` and the choices."""
    return cls(validators.choice(name, value, [i.value for i in cls]))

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
    motor_backend: one of :class:`twsbr_mj.robot.motor.MotorBackend`.
    contact_cone: the friction cone of the wheel-floor contact, one of
      :data:`~twsbr_mj.core.choices.CONTACT_CONES`: "pyramidal" (MuJoCo's
      default), or "elliptic" with impratio :data:`ELLIPTIC_IMPRATIO`, which
      removes the contact's tangential compliance (the wheel's slip under the
      motor torque, which slows the fast motor mode by up to 1.5 % on small,
      light wheels; docs/fidelity.md).
  """

  # declared in core.choices (the CLI's help shows them without importing MuJoCo)
  timestep: float = choices.DEFAULT_TIMESTEP
  integrator: str = choices.DEFAULT_INTEGRATOR
  contact_timeconst: float = choices.DEFAULT_CONTACT_TIMECONST
  motor_backend: str = choices.DEFAULT_MOTOR
  contact_cone: str = choices.DEFAULT_CONTACT_CONE

  def __post_init__(self):
    for name in ("timestep", "contact_timeconst"):
      object.__setattr__(self, name, validators.seconds(f"SimOptions.{name}", getattr(self, name)))
    object.__setattr__(self, "integrator", Integrator.parse(self.integrator, "SimOptions.integrator").value)
    object.__setattr__(self, "motor_backend", MotorBackend.parse(self.motor_backend).value)
    cone = validators.choice("SimOptions.contact_cone", self.contact_cone, CONTACT_CONES)
    object.__setattr__(self, "contact_cone", cone)

  def changes(self) -> dict[str, str]:
    """The settings that differ from the defaults, as ``{name: "value unit"}`` for messages."""
    out = {}
    for f in dataclasses.fields(self):
      value, default = getattr(self, f.name), f.default
      if value != default:
        out[f.name] = f"{value:.6g} s" if isinstance(value, float) else repr(value)
    return out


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
  return Path(__file__).resolve().parents[2] / "models" / "twsbr.xml"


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
  "geom": ("chassis", "floor", "wheel_l_collision", "wheel_r_collision", "wheel_l_visual", "wheel_r_visual"),
  "site": ("imu",),
  "joint": WHEEL_JOINTS,
  "actuator": MOTORS,
  "sensor": ("chassis_floor",),
  "key": ("upright",),
}


def _check_elements(spec: mujoco.MjSpec) -> None:
  missing = [
    f"{kind} {name!r}"
    for kind, names in REQUIRED_ELEMENTS.items()
    for name in names
    if getattr(spec, kind)(name) is None
  ]
  if missing:
    raise ModelFileError(f"model file lacks the robot's {', '.join(missing)}")


# --- what MuJoCo can build ----------------------------------------------------

# Beyond this sink depth at rest (a fraction of R) the soft contact, not the
# wheel radius, sets the rolling radius: the MuJoCo robot is no longer the
# analytic one. The defaults sink 4.5e-5 R; a 25 ms timestep (MuJoCo then
# softens the contact to a 50 ms time constant) 0.05 R.
MAX_SINK = 0.1


def _describe(p: RobotParams, options: SimOptions) -> str:
  return describe_changes(p, options.changes())


def check_buildable(p: RobotParams, options: SimOptions) -> None:
  """Refuse, before any compile, what MuJoCo cannot build; a :class:`ParameterError`
  naming the fields, their values and the reason.

  * f_w != 0: MuJoCo has no viscous wheel-floor friction (refusing beats
    silently simulating another robot than the analytic model);
  * a body's mass or principal inertia below ``mujoco.mjMINVAL`` (MuJoCo
    refuses such moving bodies);
  * body inertias that break the triangle inequality J_roll + J_psi >= J_phi
    (no rigid body has such inertias; MuJoCo refuses them). Yamamoto's
    J_psi = M L^2/3 ignores the depth D, so this needs H >= D/sqrt(2);
  * the dcmotor backend's resistance R_m K_b/K_t overflowing.
  """
  if p.f_w != 0.0:
    raise ParameterError(f"parameter 'f_w' = {p.f_w!r}: the MuJoCo model supports only f_w = 0")
  minval = mujoco.mjMINVAL
  for what, formula, unit, fields, value in (
    ("body's mass M", "", "kg", ("M",), p.M),
    ("body's roll inertia J_roll", "M (W^2 + H^2)/12", "kg*m^2", ("M", "W", "H"), p.J_roll),
    ("body's pitch inertia J_psi", "M L^2/3", "kg*m^2", ("M", "H"), p.J_psi),
    ("body's yaw inertia J_phi", "M (W^2 + D^2)/12", "kg*m^2", ("M", "W", "D"), p.J_phi),
    ("wheel's mass m", "", "kg", ("m",), p.m),
    ("wheel's axial inertia J_w", "m R^2/2", "kg*m^2", ("m", "R"), p.J_w),
    ("wheel's diametral inertia J_wd", "m R^2/4", "kg*m^2", ("m", "R"), p.J_wd),
  ):
    if value < minval:
      shown = f"{formula} = {value:.3g} {unit}" if formula else f"{value:.3g} {unit}"
      raise ParameterError(
        f"{name_fields(fields, p)}: the {what} = {shown} is below MuJoCo's smallest mass or "
        f"inertia of a moving body (mjMINVAL = {minval:g})"
      )
  if p.J_roll + p.J_psi < p.J_phi:
    raise ParameterError(
      f"{name_fields(('D', 'H'), p)}: the body's inertias break the triangle inequality "
      f"J_roll + J_psi >= J_phi of every rigid body (MuJoCo refuses them): with Yamamoto's "
      f"J_psi = M L^2/3, which ignores the depth D, the height H must be at least "
      f"D/sqrt(2) = {p.D / math.sqrt(2):.6g} m"
    )
  if MotorBackend(options.motor_backend) is MotorBackend.DCMOTOR:
    r = DCMotor.from_params(p).dcmotor_resistance
    if not (math.isfinite(r) and r > 0):
      raise ParameterError(
        f"{name_fields(('R_m', 'K_b', 'K_t'), p)}: the dcmotor backend's resistance "
        f"R_m K_b/K_t = {r:.3g} ohm is not a finite positive number"
      )


def apply_params(spec: mujoco.MjSpec, p: RobotParams, options: SimOptions) -> None:
  """Write every parameter-defined number of the robot into ``spec`` (after
  :func:`check_buildable`)."""
  check_buildable(p, options)
  _check_elements(spec)
  spec.option.timestep = options.timestep
  spec.option.integrator = Integrator(options.integrator).mj
  spec.option.gravity = [0.0, 0.0, -p.g]
  # both cones set explicitly: the file's own (elliptic) must not outlive a pyramidal choice
  elliptic = options.contact_cone == "elliptic"
  spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC if elliptic else mujoco.mjtCone.mjCONE_PYRAMIDAL
  spec.option.impratio = ELLIPTIC_IMPRATIO if elliptic else 1.0  # 1: MuJoCo's default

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

  def __init__(
    self,
    params: RobotParams | None = None,
    options: SimOptions | None = None,
    *,
    model_path: str | Path | None = None,
  ):
    self.params = params if params is not None else RobotParams()
    self.options = options if options is not None else SimOptions()
    spec = load_spec(model_path)
    apply_params(spec, self.params, self.options)
    self.model, self.xml = _compile(spec, self.params, self.options)
    m = self.model
    jl, jr = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in WHEEL_JOINTS)
    sensor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "chassis_floor")
    self.idx = Indices(
      chassis_body=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis"),
      wheel_qpos=(int(m.jnt_qposadr[jl]), int(m.jnt_qposadr[jr])),
      wheel_dof=(int(m.jnt_dofadr[jl]), int(m.jnt_dofadr[jr])),
      contact_sensor=int(m.sensor_adr[sensor]),
    )
    self.rest_height = _resting_height(m, self.params, self.options)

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
      raise InputError(f"x must have shape (6,), got {x.shape}")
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
    with MujocoWarnings():  # counted in d.warning; a plant reports them with its next block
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
  terms = {
    0: [(y, y, -2), (z, z, -2)],
    1: [(x, y, 2), (w, z, -2)],
    2: [(x, z, 2), (w, y, 2)],
    3: [(x, y, 2), (w, z, 2)],
    4: [(x, x, -2), (z, z, -2)],
    5: [(y, z, 2), (w, x, -2)],
    6: [(x, z, 2), (w, y, -2)],
    7: [(y, z, 2), (w, x, 2)],
    8: [(x, x, -2), (y, y, -2)],
  }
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


def _one_line(text: str) -> str:
  return "; ".join(s.strip() for s in str(text).splitlines() if s.strip())


def _compile(spec: mujoco.MjSpec, p: RobotParams, options: SimOptions):
  """(MjModel, XML) of ``spec``. A compile error, or a warning (MuJoCo's
  bindings turn the compiler's into Python warnings: e.g. an inertia matrix
  too close to singular), is a :class:`ParameterError` naming the fields that
  differ from the defaults, or a :class:`ModelFileError` if none does (then
  the file is at fault)."""
  with warnings.catch_warnings(record=True) as caught, MujocoWarnings() as mj:
    warnings.simplefilter("always")
    try:
      model = spec.compile()
      xml = spec.to_xml()
      error = None
    except ValueError as e:  # mujoco raises ValueError with the compiler's message
      error = _one_line(str(e)).removeprefix("Error: ")
  if error is None:
    said = [_one_line(str(w.message)) for w in caught] + [_one_line(s) for s in mj.messages]
    if not said:
      return model, xml
    error = f"MuJoCo warns: {said[0]}"
  if not p.changes() and not options.changes():
    raise ModelFileError(f"model does not compile with the default parameters: {error}")
  raise ParameterError(f"{_describe(p, options)}: the MuJoCo model cannot be built: {error}")


def _resting_height(m: mujoco.MjModel, p: RobotParams, options: SimOptions) -> float:
  """Axle height at which the soft contact carries the weight (qacc_z = 0).

  MuJoCo contacts are soft: at rest the wheels sink by a small depth that
  depends on gravity, solref/solimp and the timestep (MuJoCo raises the
  contact's time constant to at least 2 timesteps), not on the mass. Starting
  at that depth avoids the settling jolt (measured 0.37 m/s slip spikes
  otherwise). The depth is bracketed on a geometric grid from R 2^-52 to R
  and refined by Brent's method; no root, a depth beyond :data:`MAX_SINK` R
  or non-finite accelerations raise a :class:`ParameterError` naming the
  fields that differ from the defaults.
  """
  R = p.R
  d = mujoco.MjData(m)

  def vertical_acc(z: float) -> float:
    mujoco.mj_resetData(m, d)
    d.qpos[2] = z
    mujoco.mj_forward(m, d)
    return float(d.qacc[2])

  sink = None
  with MujocoWarnings() as mj, np.errstate(all="ignore"):
    f = top = vertical_acc(R)
    if math.isfinite(f) and f >= 0:
      return R  # gravity too weak to press the wheels in
    finite = math.isfinite(f)
    # axle heights: the weight wins at `above`, the contact at `below` (< above)
    above, below = R, None
    for k in range(52, -1, -1) if finite else ():
      z = R - R * 2.0**-k
      f = vertical_acc(z)
      if not math.isfinite(f):
        finite = False
        break
      if f > 0:  # a contact that carries the weight pushes up once deep enough
        below = z
        break
      above, top = z, max(top, f)
    if below is not None:
      sink = R - float(roots.brentq(vertical_acc, below, above, xtol=1e-13 * max(1.0, R), rtol=1e-14))
  if sink is not None and sink <= MAX_SINK * R:
    return R - sink
  if not finite:
    why = "MuJoCo's accelerations are not finite numbers (a numerical overflow)"
  elif sink is not None:
    why = (
      f"the wheels would sink {sink:.3g} m = {sink / R:.0%} of their radius into the "
      f"floor, more than {MAX_SINK:.0%}"
    )
  elif top < 0:
    why = (
      "the soft wheel-floor contact cannot carry the robot's weight (MuJoCo's vertical "
      "acceleration stays negative until the wheels have sunk to the axle)"
    )
  else:
    why = (
      "MuJoCo's vertical acceleration is 0 whatever the wheels' depth: the contact has no "
      "effect on the model's numbers (numerically degenerate)"
    )
  timeconst = max(options.contact_timeconst, 2 * options.timestep)
  if 2 * options.timestep > options.contact_timeconst:
    why += (
      f"; MuJoCo softens the contact to a time constant of 2 timesteps = {timeconst:.3g} s "
      f"(a smaller --timestep stiffens it)"
    )
  if mj.messages:
    why += f"; MuJoCo warns: {_one_line(mj.messages[0])}"
  raise ParameterError(f"{_describe(p, options)}: the wheels' resting height cannot be found: {why}")


# --- MuJoCo's warnings -------------------------------------------------------


class MujocoWarnings:
  """``with MujocoWarnings() as w:`` collects MuJoCo's warnings (``mju_warning``:
  "Nan, Inf or huge value in QACC ...", a full contact buffer, ...) in
  ``w.messages`` instead of letting MuJoCo print them and append them to
  ``MUJOCO_LOG.TXT`` in the working directory.

  MuJoCo's warning handler is process-global: the first active block in any
  thread installs a dispatcher, the last one to end restores the handler that
  was there before. The dispatcher gives a warning to every block active in the
  thread that raised it (blocks nest); a warning from a thread with no active
  block goes to the previous handler, or is printed and logged as MuJoCo would.
  MuJoCo only calls the handler for the first warning of each kind on an
  MjData (``mj_warning``); ``MjData.warning`` counts them all.
  """

  __slots__ = ("messages",)
  _lock = threading.Lock()
  _active = 0
  _previous = None
  _local = threading.local()

  def __init__(self):
    self.messages: list[str] = []

  def __enter__(self) -> MujocoWarnings:
    local = MujocoWarnings._local
    try:
      local.stack.append(self.messages)
    except AttributeError:
      local.stack = [self.messages]
    cls = MujocoWarnings
    with cls._lock:
      if cls._active == 0:
        cls._previous = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(_dispatch_warning)
      cls._active += 1
    return self

  def __exit__(self, *exc) -> None:
    cls = MujocoWarnings
    with cls._lock:
      cls._active -= 1
      if cls._active == 0:
        mujoco.set_mju_user_warning(cls._previous)
        cls._previous = None
    cls._local.stack.pop()


def _dispatch_warning(message: str) -> None:
  stack = getattr(MujocoWarnings._local, "stack", None)
  if stack:
    for messages in stack:
      messages.append(str(message))
    return
  previous = MujocoWarnings._previous
  if callable(previous):
    previous(message)
  else:  # MuJoCo's default handler, for another thread's MuJoCo calls
    print(f"WARNING: {message}", file=sys.stderr)
    mujoco.mju_writeLog("WARNING", str(message))
