"""DC motor model: volts and relative wheel speed to torque.

Yamamoto's motor, per wheel, with omega the wheel's rate relative to the body:

    tau = n*K_t/R_m * (v - n*K_b*omega) - f_m*omega

The model installs itself into a MuJoCo spec with one of three backends, all
giving the same torque (tests/robot/test_motor.py):

* ``"affine"`` (default): MuJoCo's general actuator with an affine bias,
  gain = n K_t/R_m, bias = -n^2 K_t K_b/R_m * omega. Evaluated in C: no Python
  per physics step.
* ``"callback"``: the same law evaluated in Python through mjcb_act_gain and
  mjcb_act_bias. Those callbacks are global to the process, so they are only
  active inside :func:`callback_backend` (a context manager that restores
  whatever was installed before). Slower; a reference and an extension point.
* ``"dcmotor"``: MuJoCo 4's native ``<dcmotor>``. It uses one constant K for
  torque and back-EMF (sqrt(K_t K_e) if both are given), which is 21.5% off
  for NXT motors (K_t != K_b). The exact equivalent is motorconst = K_b and
  resistance = R_m K_b / K_t, gear = n.

In every backend f_m is the hinge's joint damping and n^2 J_m its armature:
MuJoCo integrates those implicitly, which keeps the stiff motor mode stable.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import threading
from collections.abc import Iterator

import mujoco
import numpy as np

from twsbr_mj.core import validators
from twsbr_mj.robot.params import RobotParams


class MotorBackend(str, enum.Enum):
  AFFINE = "affine"
  CALLBACK = "callback"
  DCMOTOR = "dcmotor"

  @classmethod
  def parse(cls, value: str | MotorBackend) -> MotorBackend:
    """The member for ``value`` (any case); an InputError naming the choices."""
    return cls(validators.choice("motor backend", value, [b.value for b in cls]))


@dataclasses.dataclass(frozen=True)
class DCMotor:
  """Owns the motor constants and the supply limit (all SI)."""

  K_t: float
  K_b: float
  R_m: float
  f_m: float
  J_m: float
  n: float
  v_supply: float

  @classmethod
  def from_params(cls, p: RobotParams) -> DCMotor:
    return cls(K_t=p.K_t, K_b=p.K_b, R_m=p.R_m, f_m=p.f_m, J_m=p.J_m, n=p.n, v_supply=p.v_supply)

  @property
  def gain(self) -> float:
    """Torque per volt at the wheel [N m/V]."""
    return self.n * self.K_t / self.R_m

  @property
  def back_emf_damping(self) -> float:
    """Torque per rad/s of relative wheel speed from back-EMF [N m s/rad]."""
    return self.n**2 * self.K_t * self.K_b / self.R_m

  @property
  def dcmotor_resistance(self) -> float:
    """The resistance that makes MuJoCo's one-constant ``<dcmotor>`` (motorconst
    = K_b) exact: R_m K_b / K_t [ohm]."""
    return self.R_m * self.K_b / self.K_t

  @property
  def armature(self) -> float:
    """Rotor inertia reflected to the wheel hinge [kg m^2]."""
    return self.n**2 * self.J_m

  def torque(self, v, omega):
    """Shaft torque on the wheel [N m] for voltage ``v`` and relative rate ``omega``.

    Broadcasts over arrays. ``v`` is applied as given: the supply limit is
    enforced by the actuator's ctrlrange, not here.
    """
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    return self.gain * v - (self.back_emf_damping + self.f_m) * omega

  def install(
    self, spec: mujoco.MjSpec, actuator_names, joint_names, backend: str | MotorBackend = MotorBackend.AFFINE
  ) -> None:
    """Write the motor into ``spec``'s actuators and hinges (in place)."""
    backend = MotorBackend.parse(backend)
    for jname in joint_names:
      joint = spec.joint(jname)
      joint.damping = [self.f_m, 0.0, 0.0]  # linear term only
      joint.armature = self.armature
    for aname in actuator_names:
      act = spec.actuator(aname)
      act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
      act.ctrlrange = [-self.v_supply, self.v_supply]
      if backend is MotorBackend.DCMOTOR:
        # exact equivalent of Yamamoto's two constants (module docstring)
        act.set_to_dcmotor(motorconst=[self.K_b, 0.0], resistance=self.dcmotor_resistance)
        act.gear = [self.n, 0, 0, 0, 0, 0]
        # set_to_dcmotor resets the control range
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-self.v_supply, self.v_supply]
        continue
      act.gear = [1, 0, 0, 0, 0, 0]
      act.dyntype = mujoco.mjtDyn.mjDYN_NONE
      gain = np.zeros(10)
      bias = np.zeros(10)
      gain[0] = self.gain
      bias[2] = -self.back_emf_damping
      act.gainprm = gain
      act.biasprm = bias
      if backend is MotorBackend.AFFINE:
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
      else:
        # gainprm/biasprm still hold the constants: the callbacks read them
        # from the compiled model, so one model can carry several motors.
        act.gaintype = mujoco.mjtGain.mjGAIN_USER
        act.biastype = mujoco.mjtBias.mjBIAS_USER


# --- the Python callback backend ---------------------------------------------


def _user_gain(m: mujoco.MjModel, d: mujoco.MjData, i: int) -> float:
  return m.actuator_gainprm[i, 0]


def _user_bias(m: mujoco.MjModel, d: mujoco.MjData, i: int) -> float:
  return m.actuator_biasprm[i, 2] * d.actuator_velocity[i]


# re-entrant: a block may nest inside another in the same thread (e.g. a
# MuJoCoPlant.advance inside a user's own `with callback_backend():`)
_callback_lock = threading.RLock()


@contextlib.contextmanager
def callback_backend() -> Iterator[None]:
  """Install the Python motor callbacks for the duration of a ``with`` block.

  MuJoCo's callbacks are process-global: the lock keeps two blocks from
  interleaving, and the previous callbacks are restored on exit, even on error.
  """
  with _callback_lock:
    prev_gain = mujoco.get_mjcb_act_gain()
    prev_bias = mujoco.get_mjcb_act_bias()
    mujoco.set_mjcb_act_gain(_user_gain)
    mujoco.set_mjcb_act_bias(_user_bias)
    try:
      yield
    finally:
      mujoco.set_mjcb_act_gain(prev_gain)
      mujoco.set_mjcb_act_bias(prev_bias)


def uses_callbacks(model: mujoco.MjModel) -> bool:
  """True if any actuator of ``model`` needs :func:`callback_backend`."""
  return bool(
    np.any(model.actuator_gaintype == mujoco.mjtGain.mjGAIN_USER)
    or np.any(model.actuator_biastype == mujoco.mjtBias.mjBIAS_USER)
  )
