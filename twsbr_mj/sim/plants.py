"""Plants the runner can drive: the MuJoCo robot and the analytic model.

Both take a block of per-physics-step inputs (the voltage held over one
control period, plus any push force) and return the states reached after each
step, so the runner is the same for both.

A plant never prints: MuJoCo's warnings (an instability, a full contact
buffer) are collected while it works (:class:`twsbr_mj.robot.mjmodel.MujocoWarnings`)
and become the block's ``error`` (so the episode's status message), never
raw text on stdout/stderr nor a ``MUJOCO_LOG.TXT`` in the working directory;
the analytic plant's floating-point overflows are likewise an ``error``, not
RuntimeWarnings.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Protocol, runtime_checkable

import mujoco
import numpy as np
from mujoco import rollout

from twsbr_mj.robot import analytic, analytic_rhs, motor
from twsbr_mj.robot.mjmodel import MujocoWarnings, RobotModel
from twsbr_mj.robot.params import RobotParams


@dataclasses.dataclass
class Block:
  """States after each of N physics steps.

  Attributes:
    x: (N, 6) analytic state.
    pos: (N, 2) axle midpoint on the floor [m].
    qpos: (N, nq) MuJoCo positions, or None for the analytic plant.
    body_contact: (N,) True where the body touches the floor.
    error: None, or a one-line message if the integration broke down (NaN,
      a MuJoCo warning, quoted); the block is then cut at the last good step.
    sensors: (N, S) true values of the sensors chosen with ``use_sensors``
      (None when none are), row j at the state *before* step j (MuJoCo's
      sensordata of that step: row 0 is the block's start state); the
      state after the last step is read with ``plant.sense()``.
  """

  x: np.ndarray
  pos: np.ndarray
  qpos: np.ndarray | None
  body_contact: np.ndarray
  error: str | None = None
  sensors: np.ndarray | None = None


# sensordata of MuJoCo's sensors (models/twsbr.xml) for each measurement name
# of twsbr_mj.sensing.profile: (sensor name, component)
MUJOCO_SENSORS = {
  "encoder_l": ("encoder_l", 0),
  "encoder_r": ("encoder_r", 0),
  "gyro": ("gyro", 1),
  "accel_x": ("accelerometer", 0),
  "accel_z": ("accelerometer", 2),
}


@runtime_checkable
class Plant(Protocol):
  """What the runner drives: :class:`MuJoCoPlant`, :class:`AnalyticPlant`, or your own.

  ``advance(ctrl (N, 2) [V], force (N, 2) [N] or None)`` runs N physics steps
  with the given inputs and returns their :class:`Block`; ``sense()`` the true
  sensor values now (after ``use_sensors(names)``).
  """

  kind: str
  dt: float  # [s] the physics step
  v_supply: float  # [V] the motor driver's supply

  def reset(self, x0: np.ndarray, position=(0.0, 0.0)) -> None: ...

  def state(self) -> np.ndarray: ...

  def use_sensors(self, names) -> None: ...

  def sense(self) -> np.ndarray: ...

  def advance(self, ctrl: np.ndarray, force: np.ndarray | None) -> Block: ...


class MuJoCoPlant:
  """The MJCF robot; physics advances in C through mujoco.rollout.

  One ``advance`` is one rollout call of N steps with the control held: no
  Python runs per physics step (the motor's affine backend is in C too).
  """

  kind = "mujoco"

  def __init__(self, robot: RobotModel):
    self.robot = robot
    self.model = robot.model
    self.data = robot.make_data()
    self.dt = robot.timestep
    self.v_supply = robot.params.v_supply
    m = self.model
    self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    self._nstate = mujoco.mj_stateSize(m, self._spec)
    self._ctrl_spec = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED
    self._nctrl = mujoco.mj_stateSize(m, self._ctrl_spec)
    self._state0 = np.empty(self._nstate)
    self._rollout = rollout.Rollout(nthread=0)
    self._qpos_slice = slice(1, 1 + m.nq)  # FULLPHYSICS = time, qpos, qvel, act, ...
    self._qvel_slice = slice(1 + m.nq, 1 + m.nq + m.nv)
    self._buffers: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    self._forced: set[int] = set()  # buffer lengths whose force columns are non-zero
    self._phi = 0.0
    self._xfrc_col = 2 + 6 * robot.idx.chassis_body  # after ctrl (2)
    self._uses_callbacks = motor.uses_callbacks(m)
    self._said: list[str] = []  # MuJoCo's warning messages not yet reported
    self._counts = np.zeros_like(self.data.warning.number)  # counters at the last report
    self._warnings = 0
    self._sensor_cols: np.ndarray | None = None

  def use_sensors(self, names) -> None:
    """Report the true values of these measurements (names of
    :data:`MUJOCO_SENSORS`) in every block's ``sensors`` and in :meth:`sense`;
    () or None: none (the default)."""
    if not names:
      self._sensor_cols = None
      return
    cols = []
    for name in names:
      sensor, comp = MUJOCO_SENSORS[name]
      cols.append(int(self.model.sensor(sensor).adr[0]) + comp)
    self._sensor_cols = np.array(cols)
    self._sense_acc = any(MUJOCO_SENSORS[n][0] == "accelerometer" for n in names)

  def sense(self) -> np.ndarray:
    """True values of the chosen sensors at the current state (S,), from
    MuJoCo's sensors: the position and velocity stages and their sensors
    (encoders, gyro), or a whole mj_forward when an accelerometer is read."""
    m, d = self.model, self.data
    with MujocoWarnings() as mj:
      if self._sense_acc:
        mujoco.mj_forward(m, d)
      else:
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_sensorPos(m, d)
        mujoco.mj_fwdVelocity(m, d)
        mujoco.mj_sensorVel(m, d)
    if mj.messages:
      self._said = self._said + mj.messages
    return self.data.sensordata[self._sensor_cols].copy()

  def reset(self, x0: np.ndarray, position=(0.0, 0.0)) -> None:
    with MujocoWarnings() as mj:
      self.robot.set_state(self.data, x0, position=position)
    mujoco.mj_getState(self.model, self.data, self._state0, self._spec)
    self._phi = float(x0[4])
    # a warning while placing the robot (counted in data.warning) is reported
    # by the first block
    self._said = mj.messages
    self._counts = np.zeros_like(self.data.warning.number)
    self._warnings = 0

  def state(self) -> np.ndarray:
    return self.robot.state(self.data, phi_ref=self._phi)

  def _warning_count(self) -> int:
    # data.warning.number is one NumPy view over every warning type's counter
    # (iterating the MjWarningStat objects costs ~90 us, this ~1 us)
    return int(self.data.warning.number.sum())

  # the warnings that mean the numbers broke down (the others: a full buffer)
  _UNSTABLE = frozenset(
    {
      mujoco.mjtWarning.mjWARN_BADQPOS,
      mujoco.mjtWarning.mjWARN_BADQVEL,
      mujoco.mjtWarning.mjWARN_BADQACC,
      mujoco.mjtWarning.mjWARN_BADCTRL,
      mujoco.mjtWarning.mjWARN_INERTIA,
    }
  )

  def _warning_text(self) -> str:
    """One line for the warnings counted since the last report: MuJoCo's own
    words where its handler was called (the first of each kind on this data),
    else the counters' text (mju_warningText)."""
    stat = self.data.warning
    counts = np.array(stat.number)
    new = np.flatnonzero(counts != self._counts)
    self._counts = counts
    kinds = [mujoco.mjtWarning(int(i)) for i in new]
    said = [" ".join(s.split()) for s in self._said]
    self._said = []
    if not said:
      said = [mujoco.mju_warningText(k, int(stat.lastinfo[int(k)])) for k in kinds]
    label = (
      "MuJoCo instability warning"
      if not kinds or any(k in self._UNSTABLE for k in kinds)
      else "MuJoCo warning"
    )
    return f"{label}: {'; '.join(said)}" if said else label

  def _buffer(self, n: int):
    if n not in self._buffers:
      m = self.model
      self._buffers[n] = (
        np.zeros((1, n, self._nctrl)),
        np.empty((1, n, self._nstate)),
        np.empty((1, n, m.nsensordata)),
      )
    return self._buffers[n]

  def advance(self, ctrl: np.ndarray, force: np.ndarray | None) -> Block:
    """Run len(ctrl) steps. ctrl (N, 2) volts; force (N, 3) N at the body COM or None."""
    # Hot path: called once per control period. Everything here is a few
    # NumPy calls on the whole block (benchmarks/closed_loop.py measures it).
    n = ctrl.shape[0]
    control, state, sensors = self.fill(ctrl, force)
    with MujocoWarnings() as mj:
      if self._uses_callbacks:
        with motor.callback_backend():
          self._roll(control, n, state, sensors)
      else:
        self._roll(control, n, state, sensors)
    if mj.messages:
      self._said = self._said + mj.messages
    return self.block(state[0], sensors[0], self._warning_count())

  @property
  def start_state(self) -> np.ndarray:
    """(nstate,) MuJoCo's full physics state the next block starts from (read only)."""
    v = self._state0.view()
    v.flags.writeable = False
    return v

  @property
  def rollout_layout(self) -> tuple[int, int, int]:
    """(control_spec, nstate, ncontrol) of this plant's rollout rows."""
    return int(self._ctrl_spec), self._nstate, self._nctrl

  @property
  def batchable(self) -> bool:
    """Whether :class:`twsbr_mj.sim.lockstep.Batcher` may step this robot in one rollout
    call with others: not when the motor runs as a Python callback (its
    backend is process-wide state around the call)."""
    return not self._uses_callbacks

  def _roll(self, control, n, state, sensors) -> None:
    self._rollout.rollout(
      [self.model],
      [self.data],
      self._state0[None],
      control,
      control_spec=self._ctrl_spec,
      nstep=n,
      state=state,
      sensordata=sensors,
      skip_checks=True,
    )

  def fill(self, ctrl: np.ndarray, force: np.ndarray | None):
    """This robot's rollout buffers for a block of len(ctrl) steps, the
    control (1, N, nctrl) filled with ``ctrl`` and ``force``: (control,
    state (1, N, nstate), sensordata (1, N, nsensordata))."""
    n = ctrl.shape[0]
    control, state, sensors = self._buffer(n)
    control[0, :, 0:2] = ctrl
    cols = slice(self._xfrc_col, self._xfrc_col + 3)
    if force is not None:
      control[0, :, cols] = force
      self._forced.add(n)
    elif n in self._forced:  # this buffer still holds an earlier push
      control[0, :, cols] = 0.0
      self._forced.discard(n)
    return control, state, sensors

  def block(self, rows: np.ndarray, sensors: np.ndarray, warnings: int | None = None) -> Block:
    """The :class:`Block` of a rollout's ``rows`` (N, nstate) and ``sensors``
    (N, nsensordata) from :attr:`start_state`, with ``warnings`` MuJoCo's
    warning count after it (None: MuJoCo did not warn); the robot's state
    moves to the block's end."""
    if warnings is None:
      warnings = self._warnings
    n = rows.shape[0]
    qpos = rows[:, self._qpos_slice]
    qvel = rows[:, self._qvel_slice]
    x = self.robot.states(qpos, qvel, phi_ref=self._phi)
    contact = sensors[:, self.robot.idx.contact_sensor] > 0
    error = None
    # one reduction proves every entry finite; only a failed proof looks row by row
    if warnings != self._warnings or not np.isfinite(np.add.reduce(rows, axis=None)):
      bad = ~np.all(np.isfinite(rows), axis=1)
      if warnings != self._warnings or bad.any():
        # MuJoCo resets the data after an instability (time restarts at 0):
        # everything from the first non-finite or reset step on is not physics.
        reset = np.diff(rows[:, 0], prepend=self._state0[0]) <= 0
        bad |= reset
        cut = int(np.argmax(bad)) if bad.any() else n
        error = self._warning_text() if warnings != self._warnings else "non-finite state"
        x, qpos, contact = x[:cut], qpos[:cut], contact[:cut]
        self._warnings = warnings
    if error is None:
      self._state0[:] = rows[-1]
      self._phi = float(x[-1, 4])
    mujoco.mj_setState(self.model, self.data, self._state0, self._spec)
    sens = None
    if self._sensor_cols is not None:
      sens = sensors[: x.shape[0], self._sensor_cols]
    return Block(
      x=x, pos=self.robot.positions(qpos), qpos=qpos.copy(), body_contact=contact, error=error, sensors=sens
    )


# The analytic plant refuses to integrate from a state beyond MuJoCo's
# mjMAXVAL (where the MuJoCo plant reports "huge value" and resets), and gives
# up on a block that needs more than this many evaluations of the dynamics per
# physics step (a diverging state makes DOP853 shrink its step without end;
# a healthy period needs about 2 per step).
MAX_STATE = 1e10
MAX_EVALUATIONS_PER_STEP = 100


class _OutOfBudget(Exception):
  pass


class AnalyticPlant:
  """The analytic non-linear model, integrated accurately (DOP853, rtol 1e-10).

  State z = [x (6), px, py]; inputs are clipped to the supply voltage like the
  MuJoCo actuators' ctrlrange. A push force at the body's COM enters as the
  generalised forces it does work on.
  """

  kind = "analytic"

  def __init__(self, params: RobotParams, dt: float, *, rtol: float = 1e-10, atol: float = 1e-12):
    self.params = params
    self.dt = float(dt)
    self.v_supply = params.v_supply
    self.rtol, self.atol = rtol, atol
    self.z = np.zeros(8)
    self._sensors = False
    self._f: analytic_rhs.Rhs | None = None  # the model's equations for this robot, built on first use

  def use_sensors(self, names) -> None:
    """Report the true encoder and gyro values in every block and in
    :meth:`sense` (:func:`twsbr_mj.sensing.models.analytic_sensors`); the
    analytic model has no accelerometer."""
    names = tuple(names or ())
    if names and names != ("encoder_l", "encoder_r", "gyro"):
      from twsbr_mj.core.errors import InputError

      raise InputError(
        f"the analytic plant measures encoder_l, encoder_r and gyro only, not "
        f"{', '.join(n for n in names if n.startswith('accel'))} (use --plant mujoco)"
      )
    self._sensors = bool(names)

  def sense(self) -> np.ndarray:
    from twsbr_mj.sensing.models import analytic_sensors

    return analytic_sensors(self.params, self.z[None, :6])[0]

  def reset(self, x0: np.ndarray, position=(0.0, 0.0)) -> None:
    self.z = np.concatenate([np.asarray(x0, dtype=float), position])

  def state(self) -> np.ndarray:
    return self.z[:6].copy()

  def _rhs(self, u: np.ndarray, force: np.ndarray, budget: list[int]):
    """f(t, z) for one run of constant input; each call spends one of ``budget``
    and raises :class:`_OutOfBudget` when none is left."""
    p = self.params
    push = bool(np.any(force))
    if self._f is None:
      self._f = analytic_rhs.extended_rhs(p)
    rhs = self._f

    def f(_t, z):
      budget[0] -= 1
      if budget[0] < 0:
        raise _OutOfBudget
      return rhs(z, u, analytic.push_forces(p, z, force) if push else None)

    return f

  def advance(self, ctrl: np.ndarray, force: np.ndarray | None) -> Block:
    # a state that overflows is the block's error, not a RuntimeWarning
    with np.errstate(all="ignore"), warnings.catch_warnings():
      warnings.simplefilter("ignore", RuntimeWarning)
      return self._advance(ctrl, force)

  def _advance(self, ctrl: np.ndarray, force: np.ndarray | None) -> Block:
    n = ctrl.shape[0]
    u = np.clip(ctrl, -self.v_supply, self.v_supply)
    force = np.zeros((n, 3)) if force is None else force
    # integrate piecewise over runs of constant input and force
    out = np.empty((n, 8))
    change = np.flatnonzero(np.any(np.diff(np.hstack([u, force]), axis=0) != 0, axis=1)) + 1
    edges = np.concatenate([[0], change, [n]])
    z = self.z
    error = None
    budget = [MAX_EVALUATIONS_PER_STEP * n]
    for a, b in zip(edges[:-1], edges[1:]):
      if not np.max(np.abs(z[:6])) <= MAX_STATE:
        shown = ", ".join(f"{v:.3g}" for v in z[:6])
        error = f"the state [{shown}] is beyond +-{MAX_STATE:g} (MuJoCo's mjMAXVAL)"
        out = out[:a]
        break
      t_eval = self.dt * np.arange(1, b - a + 1)
      try:
        sol = _solve_ivp()(
          self._rhs(u[a], force[a], budget),
          (0.0, t_eval[-1]),
          z,
          method="DOP853",
          t_eval=t_eval,
          rtol=self.rtol,
          atol=self.atol,
        )
      except _OutOfBudget:
        error = (
          f"integration failed: more than {MAX_EVALUATIONS_PER_STEP} evaluations of the "
          f"dynamics per physics step (the state diverges or is too stiff)"
        )
        out = out[:a]
        break
      if not sol.success or not np.all(np.isfinite(sol.y)):
        error = f"integration failed: {sol.message}"
        out = out[:a]
        break
      out[a:b] = sol.y.T
      z = sol.y[:, -1]
    sens = None
    if self._sensors:
      from twsbr_mj.sensing.models import analytic_sensors

      # the state before each step
      before = np.vstack([self.z[None, :6], out[:, :6]])[: out.shape[0]]
      sens = analytic_sensors(self.params, before)
    if error is None:
      self.z = z.copy()
    x = out[:, :6]
    return Block(
      x=x,
      pos=out[:, 6:8].copy(),
      qpos=None,
      body_contact=np.abs(x[:, 1]) >= np.pi / 2,
      error=error,
      sensors=sens,
    )


def _solve_ivp():
  """scipy.integrate.solve_ivp, imported on the analytic plant's first step:
  scipy.integrate costs ~0.5 s to import, which a MuJoCo run does not need."""
  from scipy.integrate import solve_ivp

  return solve_ivp
