"""The closed loop: a controller called once per control period, voltage held.

At t_k = k*Ts the runner reads the state, calls ``controller(t_k, x, ref)``,
holds the returned voltage (zero-order hold) and advances the plant by
Ts/dt physics steps in one C call. It records at physics rate and at control
rate into NumPy arrays and ends with an :class:`EpisodeStatus`; a fall, a
diverging simulation or a misbehaving controller is a result, never an
exception.
"""

from __future__ import annotations

import dataclasses
import enum
import time
from typing import Any, Protocol, Sequence

import numpy as np

from twsbr_mj.controllers.base import ControlInfo, ControlStatus
from twsbr_mj.mjmodel import RobotModel
from twsbr_mj.params import check_seconds
from twsbr_mj.plants import AnalyticPlant, Block, MuJoCoPlant
from twsbr_mj.scenarios import Scenario

DEFAULT_PSI_LIMIT = 1.0  # rad; beyond it the robot counts as fallen


class EpisodeStatus(str, enum.Enum):
  COMPLETED = "completed"
  FELL = "fell"                    # |psi| beyond the limit or the body touched the floor
  DIVERGED = "diverged"            # NaN or a MuJoCo instability warning
  CONTROLLER_ERROR = "controller_error"  # the controller raised or returned a bad input
  INTERRUPTED = "interrupted"      # stopped from outside (Ctrl-C, SIGTERM)


def compute_n_steps(control_period: float, physics_timestep: float) -> int:
  """Physics steps per control period; refuses a period that is no multiple of the step."""
  check_seconds("control period Ts", control_period)
  check_seconds("physics timestep", physics_timestep)
  n = round(control_period / physics_timestep)
  if n < 1 or abs(n * physics_timestep - control_period) > 1e-9 * control_period:
    raise ValueError(f"control period Ts = {control_period!r} s is not an integer multiple of the "
                     f"physics timestep {physics_timestep!r} s")
  return int(n)


@dataclasses.dataclass
class Episode:
  """Everything one run produced. Physics-rate arrays have n_phys rows
  (the initial state plus one per step), control-rate arrays n_ctrl rows.

  Physics rate: t (n,), x (n, 6), u (n, 2) volts applied from t[i] on,
  r (n, 3) output reference, pos (n, 2) m, qpos (n, nq) or None.
  Control rate: tc (k,), xc (k, 6), rc (k, 3), u_cmd (k, 2) the controller's
  output, u_applied (k, 2) what the motors got (offsets and supply limit
  included), status (k,) ControlStatus codes, compute_time (k,) s of the whole
  controller call, solve_time (k,) s, iterations (k,), saturated (k,) bool.
  """

  status: EpisodeStatus
  message: str
  end_time: float
  dt: float
  Ts: float
  t: np.ndarray
  x: np.ndarray
  u: np.ndarray
  r: np.ndarray
  pos: np.ndarray
  qpos: np.ndarray | None
  tc: np.ndarray
  xc: np.ndarray
  rc: np.ndarray
  u_cmd: np.ndarray
  u_applied: np.ndarray
  ctrl_status: np.ndarray
  compute_time: np.ndarray
  solve_time: np.ndarray
  iterations: np.ndarray
  saturated: np.ndarray
  meta: dict[str, Any] = dataclasses.field(default_factory=dict)

  @property
  def fell(self) -> bool:
    return self.status is EpisodeStatus.FELL


class Observer(Protocol):
  """Sees the run as it happens (e.g. the MCAP logger); never changes it.

  ``period`` gets the physics-rate rows produced by one control period and
  that period's control record.
  """

  def start(self, meta: dict[str, Any], t0: float, x0: np.ndarray, pos0: np.ndarray,
            qpos0: np.ndarray | None, r0: np.ndarray) -> None: ...

  def period(self, k: int, tk: float, xk: np.ndarray, rk: np.ndarray, u_cmd: np.ndarray,
             u_applied: np.ndarray, info: ControlInfo, compute_time: float,
             t: np.ndarray, block: Block, u: np.ndarray, r: np.ndarray) -> None: ...

  def finish(self, episode: Episode) -> None: ...


def make_plant(robot: RobotModel, kind: str = "mujoco"):
  """A plant of the given kind for ``robot``: "mujoco" or "analytic"."""
  if kind == "mujoco":
    return MuJoCoPlant(robot)
  if kind == "analytic":
    return AnalyticPlant(robot.params, robot.timestep)
  raise ValueError(f"plant must be 'mujoco' or 'analytic', got {kind!r}")


def run(robot: RobotModel, controller, scenario: Scenario, *, plant=None,
        psi_limit: float = DEFAULT_PSI_LIMIT, observers: Sequence[Observer] = (),
        stop=None) -> Episode:
  """Run ``controller`` on ``scenario`` and return the :class:`Episode`.

  Args:
    robot: the compiled robot (parameters, physics step).
    controller: see :mod:`twsbr_mj.controllers.base`.
    scenario: duration, initial state, references, disturbances.
    plant: a plant from :func:`make_plant` (default: the MuJoCo robot).
    psi_limit: |psi| [rad] beyond which the robot has fallen.
    observers: objects told about every control period (logging).
    stop: optional callable returning True to end the run early
      (status INTERRUPTED), checked once per period.
  """
  if isinstance(psi_limit, bool) or not isinstance(psi_limit, (int, float)) or not 0 < psi_limit <= np.pi:
    raise ValueError(f"psi_limit must be in (0, pi] rad, got {psi_limit!r}")
  plant = plant if plant is not None else MuJoCoPlant(robot)
  dt = plant.dt
  Ts = controller.Ts
  nstep = compute_n_steps(Ts, dt)
  n_ctrl = int(np.ceil(scenario.duration / Ts - 1e-9))
  n_phys = n_ctrl * nstep + 1
  R = robot.params.R
  preview = int(getattr(controller, "preview", 0))

  # everything that does not depend on the run is computed up front
  t = dt * np.arange(n_phys)
  r = scenario.reference(t, R)
  tc = Ts * np.arange(n_ctrl)
  ref_ctrl = scenario.reference(Ts * np.arange(n_ctrl + preview + 1), R)
  force = scenario.push_force(t[:-1])
  has_force = bool(np.any(force))
  offset = scenario.voltage_offset(t[:-1])
  has_offset = bool(np.any(offset))

  x = np.full((n_phys, 6), np.nan)
  pos = np.full((n_phys, 2), np.nan)
  u = np.zeros((n_phys, 2))
  qpos = None
  xc = np.full((n_ctrl, 6), np.nan)
  u_cmd = np.full((n_ctrl, 2), np.nan)
  u_applied = np.full((n_ctrl, 2), np.nan)
  status_c = np.zeros(n_ctrl, dtype=np.int8)
  compute = np.zeros(n_ctrl)
  solve = np.zeros(n_ctrl)
  iters = np.zeros(n_ctrl, dtype=np.int32)
  sat = np.zeros(n_ctrl, dtype=bool)

  controller.reset()
  x0 = scenario.x0
  plant.reset(x0)
  x[0] = plant.state()
  pos[0] = 0.0
  if isinstance(plant, MuJoCoPlant):
    qpos = np.full((n_phys, robot.model.nq), np.nan)
    qpos[0] = plant.data.qpos
  meta = {"scenario": scenario.name, "plant": plant.kind, "dt": dt, "Ts": Ts,
          "controller": getattr(controller, "name", type(controller).__name__)}
  for obs in observers:
    obs.start(meta, 0.0, x[0], pos[0], None if qpos is None else qpos[0], r[0])

  status, message, end = EpisodeStatus.COMPLETED, "", n_phys - 1
  k_done = 0
  u_ctrl = np.empty((nstep, 2))
  perf = time.perf_counter
  v_supply = plant.v_supply
  for k in range(n_ctrl):
    i0 = k * nstep
    xk = x[i0]
    xc[k] = xk
    rk = ref_ctrl[k:k + preview + 1]
    t_start = perf()
    try:
      uk, info = controller(tc[k], xk, rk)
      uk = np.asarray(uk, dtype=float)
      ok = uk.shape == (2,) and bool(np.isfinite(uk).all())
      err = None if ok else f"controller returned {uk!r}, expected 2 finite volts"
    except Exception as e:  # a benchmark reports a broken controller, it does not crash
      info, ok, err = ControlInfo(status=ControlStatus.FAILED), False, f"controller raised {e!r}"
    compute[k] = perf() - t_start
    if not ok:
      status, message, end = EpisodeStatus.CONTROLLER_ERROR, err, i0
      break
    u_cmd[k] = uk
    status_c[k] = int(info.status)
    solve[k] = info.solve_time
    iters[k] = info.iterations
    sat[k] = info.saturated
    u_ctrl[:] = uk
    if has_offset:
      u_ctrl += offset[i0:i0 + nstep]
    u_ctrl.clip(-v_supply, v_supply, out=u_ctrl)  # the method: half np.clip's overhead
    u_applied[k] = u_ctrl[0]
    u[i0:i0 + nstep] = u_ctrl
    block = plant.advance(u_ctrl, force[i0:i0 + nstep] if has_force else None)
    nb = block.x.shape[0]
    x[i0 + 1:i0 + 1 + nb] = block.x
    pos[i0 + 1:i0 + 1 + nb] = block.pos
    if qpos is not None and block.qpos is not None:
      qpos[i0 + 1:i0 + 1 + nb] = block.qpos
    k_done = k + 1
    for obs in observers:
      obs.period(k, tc[k], xk, rk[0], uk, u_applied[k], info, compute[k],
                 t[i0 + 1:i0 + 1 + nb], block, u[i0:i0 + nb], r[i0 + 1:i0 + 1 + nb])
    fallen = (np.abs(block.x[:, 1]) > psi_limit) | block.body_contact
    if fallen.any():
      j = int(np.argmax(fallen))
      status, end = EpisodeStatus.FELL, i0 + 1 + j
      why = "body touched the floor" if block.body_contact[j] else f"|psi| > {psi_limit:g} rad"
      message = f"fell at t = {t[end]:.3f} s ({why})"
      break
    if block.error is not None:
      status, end = EpisodeStatus.DIVERGED, i0 + nb
      message = f"diverged at t = {t[end]:.3f} s: {block.error}"
      break
    if stop is not None and stop():
      status, end = EpisodeStatus.INTERRUPTED, i0 + nstep
      message = f"interrupted at t = {t[end]:.3f} s"
      break

  kc = k_done  # periods whose input was applied (a failed call is not recorded)
  sl = slice(0, end + 1)
  ep = Episode(
      status=status, message=message, end_time=float(t[end]), dt=dt, Ts=Ts,
      t=t[sl], x=x[sl], u=u[sl], r=r[sl], pos=pos[sl], qpos=None if qpos is None else qpos[sl],
      tc=tc[:kc], xc=xc[:kc], rc=ref_ctrl[:kc], u_cmd=u_cmd[:kc], u_applied=u_applied[:kc],
      ctrl_status=status_c[:kc], compute_time=compute[:kc], solve_time=solve[:kc],
      iterations=iters[:kc], saturated=sat[:kc], meta=meta)
  if ep.u.shape[0] > 1:
    ep.u[-1] = ep.u[-2]  # the last sample has no step after it: repeat the held input
  for obs in observers:
    obs.finish(ep)
  return ep
