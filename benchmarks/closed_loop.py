"""Closed loop vs bare physics: what the Python glue costs on top of MuJoCo.

For a 20 s episode (scenario "balance", and "pulse" stretched to 20 s) the
wall time of ``sim.run`` (the whole call: set-up, controller, plant, records)
is measured next to the bare physics of the *same trajectory*: the same model
and MjData settings, the same number of ``mj_step`` calls, from the states the
closed loop passed through, with the voltages it applied. That reference
replays each control period as ``mj_setState`` + ``d.ctrl[:] = u`` +
``mj_step(m, d, nstep=Ts/dt)`` (one C call per period; 200 Python calls in
all). A second reference, ``mj_step(m, d, nstep=N)`` in one call from rest, is
shown for information. Cases are interleaved (A, B, A, B, ...) and the ratio
is of medians. Target: ratio <= 1.3.

MPC: the reference is the bare physics plus the time the controller reports
inside OSQP (``solve_time``, summed over the episode, taken from the same
timed runs), so the ratio is the glue's cost over physics + solver.

Sensing rows: the LQR through the ``nxt`` sensors and the Kalman
filter (sensor sampling at 250 Hz, noise models, MuJoCo's position and velocity
stages once per period for the sample at the control instant, the filter over
the period's 25 samples), against the bare physics of the same trajectory.
Target: ratio <= 1.5.

``python -m benchmarks.closed_loop [--smoke]``
"""

from __future__ import annotations

import sys

import mujoco
import numpy as np

from benchmarks import _harness
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.controllers.mpc import MPCController
from twsbr_mj.core.tables import format_table
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios
from twsbr_mj.sim.plants import MuJoCoPlant

NAME = "closed_loop"
TARGET_RATIO = 1.3
TARGET_SENSING = 1.5  # with sensors and an estimator in the loop
DURATION = 20.0  # s: the episode length of the target
FULL_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


class _RecordingPlant(MuJoCoPlant):
  """A MuJoCo plant that remembers each period's start state and input block."""

  def reset(self, x0, position=(0.0, 0.0)):
    super().reset(x0, position)
    self.periods: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []

  def advance(self, ctrl, force):
    s = np.empty(mujoco.mj_stateSize(self.model, FULL_STATE))
    mujoco.mj_getState(self.model, self.data, s, FULL_STATE)
    self.periods.append((s, ctrl.copy(), None if force is None else force.copy()))
    return super().advance(ctrl, force)


def make_mpc(params):
  """The MPC controller with the paper's settings.

  The MPC is a required part of the package: if it cannot be built the
  benchmark fails rather than reporting its rows as missing.
  """
  settings = _harness.paper_mpc_settings()
  try:
    return MPCController(params, **settings)
  except Exception as e:
    # keep the original exception (type and traceback); only say which call failed
    e.add_note(f"closed_loop: building MPCController(params, **{settings})")
    raise


def bare_replay(robot: RobotModel, periods):
  """A function timing the recorded trajectory's physics with bare mj_step.

  Per period: mj_setState to the recorded start, the held voltage (and push)
  into d.ctrl (d.xfrc_applied), mj_step(m, d, nstep) in one C call. Periods
  whose inputs vary inside (voltage-offset or push edges) step row by row.
  """
  m = robot.model
  d = robot.make_data()
  body = robot.idx.chassis_body
  plan = []
  for s, ctrl, force in periods:
    f = np.zeros((ctrl.shape[0], 3)) if force is None else force
    const = bool(np.all(ctrl == ctrl[0])) and bool(np.all(f == f[0]))
    plan.append((s, ctrl, f, const))

  def once() -> tuple[float, float]:
    step, set_state, ctrl_buf, xfrc = mujoco.mj_step, mujoco.mj_setState, d.ctrl, d.xfrc_applied
    with _harness.Timer() as tm:
      for s, ctrl, f, const in plan:
        set_state(m, d, s, FULL_STATE)
        if const:
          ctrl_buf[:] = ctrl[0]
          xfrc[body, 0:3] = f[0]
          step(m, d, ctrl.shape[0])
        else:
          for i in range(ctrl.shape[0]):
            ctrl_buf[:] = ctrl[i]
            xfrc[body, 0:3] = f[i]
            step(m, d)
    return tm.wall, tm.cpu

  return once


def bare_rest(robot: RobotModel, n: int):
  """A function timing mj_step(m, d, nstep=n) in one call from rest."""
  m = robot.model
  d = robot.make_data()

  def once() -> tuple[float, float]:
    robot.set_state(d, np.zeros(6))
    with _harness.Timer() as tm:
      mujoco.mj_step(m, d, n)
    return tm.wall, tm.cpu

  return once


def measure(
  robot: RobotModel, controller, scenario, *, repeats: int, add_solver: bool, loop: dict | None = None
) -> dict:
  """Interleaved closed-loop and bare-physics timings of one episode.

  add_solver: add the controller's reported solver time to the reference
  (MPC: physics + OSQP is the floor; LQR has no solver). loop: the sensing
  keyword arguments of sim.run (None: ideal).
  """
  loop = loop or {}
  rec = _RecordingPlant(robot)
  ep = sim.run(robot, controller, scenario, plant=rec, **loop)
  if ep.status is not sim.EpisodeStatus.COMPLETED:
    return {"status": ep.status.value, "message": ep.message}
  n_steps = ep.t.size - 1
  n_periods = ep.tc.size
  solve: list[float] = []
  compute: list[float] = []

  def closed() -> tuple[float, float]:
    with _harness.Timer() as tm:
      e = sim.run(robot, controller, scenario, **loop)
    solve.append(float(e.solve_time.sum()) if add_solver else 0.0)
    compute.append(float(e.compute_time.sum()))
    return tm.wall, tm.cpu

  cases = {"closed": closed, "bare": bare_replay(robot, rec.periods), "bare_rest": bare_rest(robot, n_steps)}
  for f in cases.values():  # warm-up (allocations, caches)
    f()
  solve.clear()
  compute.clear()
  t = _harness.interleaved(cases, repeats)
  wall = {k: np.array([w for w, _ in v]) for k, v in t.items()}
  cpu = {k: np.array([c for _, c in v]) for k, v in t.items()}
  osqp_s = np.array(solve)
  out = {
    "status": ep.status.value,
    "steps": n_steps,
    "periods": int(n_periods),
    "repeats": repeats,
    "solve_ms": 1e3 * float(np.median(osqp_s)) if add_solver else None,
    "compute_ms": 1e3 * float(np.median(compute)),
  }
  for kind, tt in (("wall", wall), ("cpu", cpu)):
    closed_med, bare_med = float(np.median(tt["closed"])), float(np.median(tt["bare"]))
    ref = bare_med + float(np.median(osqp_s))
    paired = tt["closed"] / (tt["bare"] + osqp_s)
    sfx = "" if kind == "wall" else "_cpu"
    out.update(
      {
        f"closed_ms{sfx}": 1e3 * closed_med,
        f"bare_ms{sfx}": 1e3 * bare_med,
        f"bare_rest_ms{sfx}": 1e3 * float(np.median(tt["bare_rest"])),
        f"us_per_step_bare{sfx}": 1e6 * bare_med / n_steps,
        f"glue_us_per_period{sfx}": 1e6 * (closed_med - ref) / n_periods,
        f"ratio{sfx}": closed_med / ref,
        f"ratio_paired_median{sfx}": float(np.median(paired)),
        f"ratio_best{sfx}": float(tt["closed"].min() / (tt["bare"].min() + osqp_s.min())),
        f"ratio_paired_p10{sfx}": float(np.percentile(paired, 10)),
        f"ratio_paired_p90{sfx}": float(np.percentile(paired, 90)),
        f"samples_s{sfx}": {k: v.tolist() for k, v in tt.items()},
      }
    )
  out["solve_s"] = osqp_s.tolist()
  return out


def run(*, smoke: bool) -> dict:
  robot = RobotModel()
  duration = 2.0 if smoke else DURATION
  repeats = 3 if smoke else 25
  from twsbr_mj import sensing
  from twsbr_mj.estimators.kalman import KalmanFilter

  nxt = sensing.load("nxt")
  kf_loop = {"sensing": nxt, "estimator": KalmanFilter(robot.params, nxt), "seed": 0}
  controllers = [
    ("LQR", LQRController(robot.params), None),
    ("MPC", make_mpc(robot.params), None),
    ("LQR nxt+kf", LQRController(robot.params), kf_loop),
  ]
  rows = []
  for cname, ctrl, loop in controllers:
    for sname in ("balance", "pulse"):
      sc = scenarios.BUILTIN[sname].with_changes(duration=duration)
      row = {"controller": cname, "scenario": sname, "duration_s": duration}
      row.update(measure(robot, ctrl, sc, repeats=repeats, add_solver=cname == "MPC", loop=loop))
      target = TARGET_RATIO if loop is None else TARGET_SENSING
      if "ratio" in row:  # absent when the episode did not complete (status says why)
        row["target"] = target
        row["meets_target"] = bool(row["ratio"] <= target)
        row["meets_target_cpu"] = bool(row["ratio_cpu"] <= target)
      rows.append(row)
  table = format_table(
    rows,
    [
      ("controller", "ctrl", "s"),
      ("scenario", "scenario", "s"),
      ("steps", "mj_steps", "d"),
      ("closed_ms", "closed loop [ms]", ".1f"),
      ("bare_ms", "bare mj_step [ms]", ".1f"),
      ("solve_ms", "+ OSQP [ms]", ".2f"),
      ("ratio", "ratio", ".3f"),
      ("ratio_paired_median", "paired", ".3f"),
      ("ratio_best", "best", ".3f"),
      ("ratio_paired_p10", "p10", ".2f"),
      ("ratio_paired_p90", "p90", ".2f"),
      ("ratio_cpu", "CPU ratio", ".3f"),
      ("glue_us_per_period_cpu", "glue/period CPU [us]", ".0f"),
      ("us_per_step_bare_cpu", "us/mj_step CPU", ".2f"),
      ("status", "status", "s"),
    ],
  )
  table += (
    f"\n{repeats} interleaved repeats. ratio = median closed / (median bare + median OSQP) "
    f"(wall); paired = median of the per-repeat ratios, p10/p90 their spread; best = "
    f"fastest closed / fastest bare; CPU = the same with this thread's CPU time. "
    f"Target <= {TARGET_RATIO} (with nxt sensing + KF <= {TARGET_SENSING}); "
    f"load {_harness.loadavg()}"
  )
  return {"target_ratio": TARGET_RATIO, "target_sensing": TARGET_SENSING, "rows": rows, "table": table}


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
