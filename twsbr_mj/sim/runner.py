"""The closed loop: a controller called once per control period, voltage held.

At t_k = k*Ts the runner reads the state, calls ``controller(t_k, x, ref)``,
holds the returned voltage (zero-order hold) and advances the plant by
Ts/dt physics steps in one C call. It fills a :class:`~twsbr_mj.sim.record.RunRecord`
in place and ends with an :class:`~twsbr_mj.sim.record.EpisodeStatus`; a fall, a
diverging simulation or a misbehaving controller is a result, never an
exception.

The run stops at the scenario's duration: the last physics row is the last
whole physics step at or before it, and a last control period that the
duration cuts short holds its input for the steps that remain.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Generator, Sequence
from typing import Protocol

import numpy as np

from twsbr_mj.controllers.base import ControlInfo, Controller, ControlStatus
from twsbr_mj.core import choices, validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.estimators.base import Estimator
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.sensing import loop as sensing_loop
from twsbr_mj.sensing.profile import SensingProfile
from twsbr_mj.sim.plants import AnalyticPlant, Block, MuJoCoPlant, Plant
from twsbr_mj.sim.record import (
  CONTROL,
  PHYSICS,
  EpisodeStatus,
  MetricOptions,
  Period,
  RunRecord,
  RunSettings,
  bytes_per_row,
  control_rows,
  physics_rows,
)

# the fall limit lives with the scenarios (an initial state must be inside it)
from twsbr_mj.sim.scenarios import DEFAULT_PSI_LIMIT, Scenario

# the record of one run lives in memory; a run that would need more is refused
DEFAULT_MAX_MEMORY = 4 * 2**30  # bytes
PLANTS = choices.PLANTS

__all__ = [
  "EpisodeStatus",
  "RunRecord",
  "Observer",
  "run",
  "make_plant",
  "compute_n_steps",
  "DEFAULT_PSI_LIMIT",
]


class RunSizeError(InputError):
  """A run would not fit in memory; the message gives the size and the remedy."""


def compute_n_steps(control_period: float, physics_timestep: float) -> int:
  """Physics steps per control period; refuses a period that is no multiple of the step.

  "A multiple" within floating-point rounding only (:data:`twsbr_mj.core.validators.MULTIPLE_RTOL`):
  a period such as 0.1000000001 s, 200 steps of 0.5 ms only within 1e-9, is
  refused rather than run as 0.1 s. Recording the effective period n*dt
  instead would not make the run agree with itself: the controller was
  designed (discretised, its MPC predicted) at the Ts it was given, and the
  runner cannot rebuild an arbitrary controller at n*dt.
  """
  validators.seconds("control period Ts", control_period)
  validators.seconds("physics timestep", physics_timestep)
  ratio = control_period / physics_timestep
  if not ratio < 2**53:  # a denormal step: no whole count of steps fits in a float
    raise InputError(
      f"control period Ts = {control_period!r} s is {ratio:.3g} physics steps of "
      f"{physics_timestep!r} s: choose a longer physics timestep"
    )
  n = validators.whole_multiple(control_period, physics_timestep)
  if n is None:
    below = max(1, int(ratio))
    near = ", ".join(f"{k * physics_timestep:.12g} s" for k in sorted({below, below + 1}))
    raise InputError(
      f"control period Ts = {control_period!r} s is not an integer multiple of the "
      f"physics timestep {physics_timestep!r} s (nearest: {near})"
    )
  return n


class Observer(Protocol):
  """Sees the run as it happens (e.g. the MCAP logger); never changes it.

  ``start`` gets the record once its settings and initial row are set;
  ``period`` after each control period, with the rows that became final
  (:class:`~twsbr_mj.sim.record.Period`); ``finish`` once the status is set and
  the last row is final.
  """

  def start(self, rec: RunRecord) -> None: ...

  def period(self, rec: RunRecord, period: Period) -> None: ...

  def finish(self, rec: RunRecord) -> None: ...


def _stiff_hint(plant) -> str:
  """The remedy a divergence under RK4 has: RK4 is explicit, and a robot far
  stiffer than the default (a much faster motor mode, very light wheels)
  leaves its stability region, where implicitfast integrates the motor and
  the contact's damping implicitly (docs/fidelity.md, "Robustness")."""
  import mujoco

  model = getattr(plant, "model", None)
  if model is None or model.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4:
    return ""
  return (
    " (RK4 is explicit: for a robot this stiff use --integrator implicitfast --timestep 0.0005, "
    "which integrates the motor and the contact implicitly)"
  )


def make_plant(robot: RobotModel, kind: str = "mujoco"):
  """A plant of the given kind for ``robot``: "mujoco" or "analytic" (any case)."""
  kind = validators.choice("plant", kind, PLANTS)
  if kind == "mujoco":
    return MuJoCoPlant(robot)
  return AnalyticPlant(robot.params, robot.timestep)


def _controller_record(controller) -> dict:
  settings = controller.settings() if callable(getattr(controller, "settings", None)) else {}
  return {
    "name": str(getattr(controller, "name", type(controller).__name__)),
    "class": f"{type(controller).__module__}.{type(controller).__qualname__}",
    "settings": dict(settings),
  }


def _settings_and_loop(
  robot: RobotModel,
  controller,
  scenario: Scenario,
  *,
  plant,
  psi_limit: float,
  metrics: MetricOptions | None,
  sensing,
  estimator,
  delay: float,
  seed: int | None,
) -> tuple[RunSettings, sensing_loop.Loop]:
  """The :class:`RunSettings` a run of ``controller`` on ``scenario`` will have.

  Validates what the run is given (Ts a multiple of dt, psi_limit, a
  duration of at least one physics step, an initial pitch inside the fall
  limit, the sensing loop: :func:`twsbr_mj.sensing.loop.plan`). ``metrics``
  default: the controller's own ``u_limit`` and a lead of preview * Ts.
  """
  psi_limit = validators.in_range("psi_limit", psi_limit, 0.0, np.pi, lo_open=True, unit="rad")
  dt = float(plant.dt)
  Ts = float(controller.Ts)
  n_steps = compute_n_steps(Ts, dt)
  duration = float(scenario.duration)
  if physics_rows(duration, dt) < 2:
    raise InputError(
      f"scenario {scenario.name!r}: duration = {duration!r} s is shorter than one physics step ({dt!r} s)"
    )
  psi0 = float(scenario.x0[1])
  if abs(psi0) >= psi_limit:
    raise InputError(
      f"scenario {scenario.name!r}: initial psi = {psi0!r} rad is beyond the fall limit {psi_limit:g} rad"
    )
  preview = int(getattr(controller, "preview", 0))
  u_limit = getattr(controller, "u_limit", None)
  u_limit = None if u_limit is None else float(u_limit)
  if metrics is None:
    metrics = MetricOptions(u_limit=u_limit, lead=preview * Ts)
  nq = int(robot.model.nq) if isinstance(plant, MuJoCoPlant) else 0
  loop = sensing_loop.plan(sensing, estimator, delay=delay, seed=seed, dt=dt, Ts=Ts, n_steps=n_steps)
  settings = RunSettings(
    dt=dt,
    Ts=Ts,
    n_steps=n_steps,
    duration=duration,
    preview=preview,
    psi_limit=psi_limit,
    v_supply=float(plant.v_supply),
    wheel_radius=float(robot.params.R),
    nq=nq,
    plant=plant.kind,
    scenario=scenario.as_dict(),
    controller=_controller_record(controller),
    u_limit=u_limit,
    metrics=metrics,
    sensing=loop.settings(),
    n_meas=loop.n_meas,
    n_bias=loop.n_bias,
  )
  return settings, loop


def check_size(settings: RunSettings, *, max_memory: float = DEFAULT_MAX_MEMORY) -> int:
  """Bytes the run will hold in memory; refuses (RunSizeError) a run above
  ``max_memory``, naming the duration, the timestep and the size."""
  steps = settings.duration / settings.dt  # a float: it may be beyond any row count
  n_ctrl = steps / settings.n_steps
  # the record, plus the reference, force and offset arrays computed up front
  need = steps * (bytes_per_row(settings, PHYSICS) + 8 * (1 + 3 + 3 + 2)) + n_ctrl * bytes_per_row(
    settings, CONTROL
  )
  if not need <= max_memory:
    raise RunSizeError(
      f"scenario {settings.scenario_name!r}: duration = {settings.duration:g} s at physics "
      f"timestep {settings.dt:g} s is {steps:.3g} physics steps, {need / 2**30:.3g} GiB of "
      f"memory (limit {max_memory / 2**30:.3g} GiB): shorten the duration or lengthen the "
      f"timestep (--timestep)"
    )
  return int(need)


def _call(controller, tk: float, xk: np.ndarray, rk: np.ndarray):
  """One controller call -> (u (2,), info, None) or (None, None, why it is unusable)."""
  try:
    out = controller(tk, xk, rk)
  except Exception as e:  # a benchmark reports a broken controller, it does not crash
    return None, None, f"controller raised {e!r}"
  if not isinstance(out, tuple) or len(out) != 2:
    return (
      None,
      None,
      (f"controller returned {type(out).__name__} {out!r}; expected a tuple (u, ControlInfo)"),
    )
  uk, info = out
  if not isinstance(info, ControlInfo):
    return (
      None,
      None,
      (
        f"controller returned info {info!r} ({type(info).__name__}); expected a "
        f"twsbr_mj.controllers.base.ControlInfo"
      ),
    )
  # the checks of every period in few, cheap operations: the call is timed, and
  # after 200 physics steps each NumPy or Enum call costs several times its warm time
  try:
    known = int(info.status) in _STATUS_CODES
  except (TypeError, ValueError):
    known = False
  if not known:
    return None, None, f"controller returned info.status = {info.status!r}; expected a ControlStatus"
  if type(uk) is not np.ndarray or uk.dtype != _FLOAT:  # a float array needs no conversion
    try:
      uk = np.asarray(uk, dtype=float)
    except (TypeError, ValueError):
      return None, None, f"controller returned u = {uk!r}; expected 2 finite volts"
  if uk.shape != (2,) or not (math.isfinite(uk[0]) and math.isfinite(uk[1])):
    return None, None, f"controller returned u = {uk!r}; expected 2 finite volts"
  return uk, info, None


_STATUS_CODES = frozenset(int(s) for s in ControlStatus)
_FLOAT = np.dtype(float)


@dataclasses.dataclass(frozen=True)
class RunPlan:
  """A run checked once, before any work: what :func:`execute` runs.

  ``settings`` go into the record; ``loop`` is the sensing loop's timing
  (:func:`twsbr_mj.sensing.loop.plan`); ``size`` the bytes the record will hold.
  """

  robot: RobotModel
  controller: Controller
  scenario: Scenario
  plant: Plant
  estimator: Estimator | None
  settings: RunSettings
  loop: sensing_loop.Loop
  size: int


def plan(
  robot: RobotModel,
  controller: Controller,
  scenario: Scenario,
  *,
  plant: Plant | None = None,
  psi_limit: float = DEFAULT_PSI_LIMIT,
  metrics: MetricOptions | None = None,
  max_memory: float = DEFAULT_MAX_MEMORY,
  sensing: SensingProfile | None = None,
  estimator: Estimator | None = None,
  delay: float = 0.0,
  seed: int | None = None,
) -> RunPlan:
  """Check everything a run is given (the arguments of :func:`run`) and
  return its :class:`RunPlan`; an :class:`InputError` names what is wrong
  (the run size: :class:`RunSizeError`)."""
  plant = plant if plant is not None else MuJoCoPlant(robot)
  # a delay predictor (twsbr_mj.controllers.delay) compensates the run's delay: it
  # learns it here, before its preview is read (one it was built with must match)
  bind = getattr(controller, "bind_delay", None)
  if callable(bind):
    bind(delay)
  settings, loop = _settings_and_loop(
    robot,
    controller,
    scenario,
    plant=plant,
    psi_limit=psi_limit,
    metrics=metrics,
    sensing=sensing,
    estimator=estimator,
    delay=delay,
    seed=seed,
  )
  size = check_size(settings, max_memory=max_memory)
  scenario.check_limits()  # values only too large: after everything wrong outright
  return RunPlan(robot, controller, scenario, plant, estimator, settings, loop, size)


def run(
  robot: RobotModel,
  controller: Controller,
  scenario: Scenario,
  *,
  plant: Plant | None = None,
  psi_limit: float = DEFAULT_PSI_LIMIT,
  observers: Sequence[Observer] = (),
  stop: Callable[[], bool] | None = None,
  metrics: MetricOptions | None = None,
  max_memory: float = DEFAULT_MAX_MEMORY,
  sensing: SensingProfile | None = None,
  estimator: Estimator | None = None,
  delay: float = 0.0,
  seed: int | None = None,
) -> RunRecord:
  """Run ``controller`` on ``scenario`` and return its :class:`RunRecord`:
  :func:`plan`, then :func:`execute`.

  Args:
    robot: the compiled robot (parameters, physics step).
    controller: see :mod:`twsbr_mj.controllers.base`.
    scenario: duration, initial state, references, disturbances.
    plant: a plant from :func:`make_plant` (default: the MuJoCo robot).
    psi_limit: |psi| [rad] beyond which the robot has fallen.
    observers: objects told about every control period (logging).
    stop: optional callable returning True to end the run early
      (status INTERRUPTED), checked once per period.
    metrics: the record's metric options (default: the controller's own u_limit
      and a lead of preview * Ts).
    max_memory: [bytes] a run whose record would need more is refused
      before any work (:class:`RunSizeError`).
    sensing: a :class:`~twsbr_mj.sensing.profile.SensingProfile` (default
      ideal: the controller sees the exact state); with sensors, the plant's
      sensors are sampled at its rate, read through its models and given
      to ``estimator`` (:mod:`twsbr_mj.estimators`), whose estimate the
      controller sees (:mod:`twsbr_mj.sensing.loop` gives the timing).
    estimator: required with sensors, refused without.
    delay: [s] computation/actuation delay, a multiple of dt in [0, Ts]:
      the input computed at t_k is applied from t_k + delay.
    seed: the sensor noise's seed (default 0; recorded in the settings).
  """
  p = plan(
    robot,
    controller,
    scenario,
    plant=plant,
    psi_limit=psi_limit,
    metrics=metrics,
    max_memory=max_memory,
    sensing=sensing,
    estimator=estimator,
    delay=delay,
    seed=seed,
  )
  return execute(p, observers=observers, stop=stop)


def execute(
  p: RunPlan, *, observers: Sequence[Observer] = (), stop: Callable[[], bool] | None = None
) -> RunRecord:
  """The closed loop of a checked :class:`RunPlan` (nothing is checked again)."""
  loop = closed_loop(p, observers=observers, stop=stop)
  advance = p.plant.advance
  try:
    request = next(loop)
    while True:
      request = loop.send(advance(*request))
  except StopIteration as done:
    return done.value


def closed_loop(
  p: RunPlan, *, observers: Sequence[Observer] = (), stop: Callable[[], bool] | None = None
) -> Generator[tuple[np.ndarray, np.ndarray | None], Block, RunRecord]:
  """:func:`execute` as a generator, for a driver that steps the physics
  itself (:mod:`twsbr_mj.sim.lockstep`): it yields each period's
  ``(ctrl (N, 2) [V], force (N, 3) [N] or None)``, is sent the plant's
  :class:`~twsbr_mj.sim.plants.Block` for them, and returns the record.
  ``ctrl`` is a buffer the next period overwrites."""
  controller, scenario, plant, estimator, settings = (
    p.controller,
    p.scenario,
    p.plant,
    p.estimator,
    p.settings,
  )
  dt, Ts, nstep, R = settings.dt, settings.Ts, settings.n_steps, settings.wheel_radius
  preview, psi_limit = settings.preview, settings.psi_limit
  n_phys = physics_rows(settings.duration, dt)
  n_ctrl = control_rows(n_phys, nstep)
  rec = RunRecord.allocate(settings, n_phys, n_ctrl)
  b = rec.buffers
  t, x, u, r, pos, qpos = b["t"], b["x"], b["u"], b["r"], b["pos"], b.get("qpos")

  # everything that does not depend on the run is computed up front
  t[:] = dt * np.arange(n_phys)
  r[:] = scenario.reference(t, R)
  b["tc"][:] = Ts * np.arange(n_ctrl)
  ref_ctrl = scenario.reference(Ts * np.arange(n_ctrl + preview + 1), R)
  b["rc"][:] = ref_ctrl[:n_ctrl]
  # each step gets the disturbance's average over it: a push's impulse is exact
  force = scenario.push_force(t[:-1], dt)
  has_force = bool(np.any(force))
  offset = scenario.voltage_offset(t[:-1], dt)
  has_offset = bool(np.any(offset))

  loop = p.loop
  sensed, n_delay = loop.sensed, loop.n_delay
  controller.reset()
  plant.reset(scenario.x0)
  if sensed:
    from twsbr_mj.sensing.models import SensorSuite

    suite = SensorSuite(loop.profile, seed=loop.seed)
    plant.use_sensors(loop.profile.measurements)
    estimator.reset(scenario.x0)
    ns = loop.n_sample
    # the mean over each sample interval of a period's per-step inputs, as one product
    interval_mean = np.kron(np.eye(nstep // ns), np.full((1, ns), 1.0 / ns))
    yc, bias_c = b["yc"], b["bias_c"]
    y_last = suite.read(plant.sense()[None])[0]  # the sample at t = 0 (recorded)
    y_block = u_samples = None
  u_prev = np.zeros(2)  # what the motors hold before the first (delayed) input
  x[0] = plant.state()
  pos[0] = 0.0
  if qpos is not None:
    qpos[0] = plant.data.qpos
  rec.n_phys, rec.n_ctrl = 1, 0
  for obs in observers:
    obs.start(rec)

  status, message, end = EpisodeStatus.COMPLETED, "", n_phys - 1
  xc, u_cmd, u_applied = b["xc"], b["u_cmd"], b["u_applied"]
  status_c, compute, solve = b["ctrl_status"], b["compute_time"], b["solve_time"]
  iters, sat = b["iterations"], b["saturated"]
  u_full = np.empty((nstep, 2))
  perf = time.perf_counter
  v_supply = settings.v_supply
  tc = b["tc"]
  for k in range(n_ctrl):
    i0 = k * nstep
    m = min(nstep, n_phys - 1 - i0)  # the duration may cut the last period short
    xk = x[i0]
    if sensed:
      yc[k] = y_last
      if k > 0:
        try:
          xk, einfo = estimator.update(y_block, u_samples)
          xk = np.asarray(xk, dtype=float)
          bias_c[k] = einfo.bias
        except Exception as e:  # a broken estimator ends the run like a broken controller
          status, message, end = EpisodeStatus.CONTROLLER_ERROR, f"estimator raised {e!r}", i0
          break
        if xk.shape != (6,) or not bool(np.isfinite(xk).all()):
          status, end = EpisodeStatus.CONTROLLER_ERROR, i0
          message = f"estimator returned x_hat = {xk!r}; expected 6 finite numbers"
          break
      else:
        xk = scenario.x0  # the prior: where the robot was placed
    xc[k] = xk
    rk = ref_ctrl[k : k + preview + 1]
    t_start = perf()
    uk, info, err = _call(controller, tc[k], xk, rk)
    compute[k] = perf() - t_start
    if err is not None:
      status, message, end = EpisodeStatus.CONTROLLER_ERROR, err, i0
      break
    u_cmd[k] = uk
    status_c[k] = int(info.status)
    solve[k] = info.solve_time
    iters[k] = info.iterations
    sat[k] = info.saturated
    u_ctrl = u_full[:m]
    if n_delay:
      u_ctrl[:n_delay] = u_prev
      u_ctrl[n_delay:] = uk
      u_prev = uk
    else:
      u_ctrl[:] = uk
    # the estimator gets the inputs the robot knows it applied (no disturbance),
    # averaged over each sample interval
    known = sensed and k + 1 < n_ctrl and m == nstep
    if known and has_offset:
      u_samples = interval_mean @ u_ctrl.clip(-v_supply, v_supply)
    if has_offset:
      u_ctrl += offset[i0 : i0 + m]
    u_ctrl.clip(-v_supply, v_supply, out=u_ctrl)  # the method: half np.clip's overhead
    if known and not has_offset:
      u_samples = interval_mean @ u_ctrl
    u_applied[k] = u_ctrl[0]
    u[i0 : i0 + m] = u_ctrl
    block = yield u_ctrl, (force[i0 : i0 + m] if has_force else None)
    nb = block.x.shape[0]
    x[i0 + 1 : i0 + 1 + nb] = block.x
    pos[i0 + 1 : i0 + 1 + nb] = block.pos
    if qpos is not None and block.qpos is not None:
      qpos[i0 + 1 : i0 + 1 + nb] = block.qpos
    rec.n_ctrl = k + 1
    last = i0 + nb  # the period's rows are final up to here
    fallen = (np.abs(block.x[:, 1]) > psi_limit) | block.body_contact
    if fallen.any():
      j = int(np.argmax(fallen))
      status, end = EpisodeStatus.FELL, i0 + 1 + j
      why = "body touched the floor" if block.body_contact[j] else f"|psi| > {psi_limit:g} rad"
      message = f"fell at t = {t[end]:.3f} s ({why})"
      last = end
    elif block.error is not None:
      status, end = EpisodeStatus.DIVERGED, i0 + nb
      message = f"diverged at t = {t[end]:.3f} s: {block.error}{_stiff_hint(plant)}"
    elif sensed and k + 1 < n_ctrl and nb == nstep:
      # the period's samples: every ns-th step, the last at the next control instant
      true = np.empty((nstep // ns, loop.n_meas))
      true[:-1] = block.sensors[ns::ns]
      true[-1] = plant.sense()
      y_block = suite.read(true)
      y_last = y_block[-1]
    # the last row's input is set at the end; the rows before it are final now
    rec.n_phys = last + 1
    if observers:
      period = Period(k=k, rows=slice(i0, last), info=info)
      for obs in observers:
        obs.period(rec, period)
    if status is not EpisodeStatus.COMPLETED:
      break
    if stop is not None and stop():  # after the observers: a signal during them counts now
      status, end = EpisodeStatus.INTERRUPTED, i0 + nb
      message = f"interrupted at t = {t[end]:.3f} s"
      break

  rec.n_phys = end + 1
  if end > 0:
    u[end] = u[end - 1]  # the last row has no step after it: repeat the held input
  rec.status, rec.message = status, message
  for obs in observers:
    obs.finish(rec)
  return rec
