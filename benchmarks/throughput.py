"""Throughput and scaling: episodes per second, and how time grows.

1. Many short episodes (LQR, tilt recovery cut to 2 s) on 1 and on 2 worker
   processes (multiprocessing, one robot per worker, built before the clock
   starts). Throughput = episodes / wall time from a common start to the last
   worker's end; 1- and 2-process rounds are interleaved, medians reported.
   Target: 2 processes >= 1.8x the throughput of 1. Each worker also reports
   its CPU time and the machine's idle fraction is sampled (/proc/stat), so
   the table shows how much of a core each process got: on a machine shared
   with other jobs a shortfall is visible as CPU share < 1, and the CPU time
   per episode gives what two free cores would do.
   Workers run with one BLAS thread each (OPENBLAS_NUM_THREADS=1 etc.), as
   any multi-process sweep should.
2. Wall time against episode length (LQR, "balance"): should be linear;
   reports the least-squares line and the largest relative residual.
3. MPC horizon p (m = 2, 5 V bound, "pulse"): median per-period compute and
   episode wall time for each p (the curve).

``python -m benchmarks.throughput [--smoke]``
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time

import numpy as np

from benchmarks import _harness
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.core.tables import format_table
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

NAME = "throughput"
TARGET_SPEEDUP = 1.8
SHORT = scenarios.BUILTIN["tilt"].with_changes(name="tilt_2s", duration=2.0)
_BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


# --- 1. processes ---------------------------------------------------------------


def _worker(n_episodes: int, start, ready, out) -> None:
  robot = RobotModel()
  ctrl = LQRController(robot.params)
  sim.run(robot, ctrl, SHORT)  # warm-up
  ready.release()
  start.wait()
  w0, c0 = time.perf_counter(), time.process_time()
  done = 0
  for _ in range(n_episodes):
    ep = sim.run(robot, ctrl, SHORT)
    done += ep.status is sim.EpisodeStatus.COMPLETED
  out.put((time.perf_counter() - w0, time.process_time() - c0, done))


def parallel_round(ctx, n_proc: int, n_episodes: int) -> dict:
  """One round: n_proc workers, n_episodes each, started together."""
  start, ready, out = ctx.Event(), ctx.Semaphore(0), ctx.Queue()
  procs = [ctx.Process(target=_worker, args=(n_episodes, start, ready, out)) for _ in range(n_proc)]
  # One BLAS thread per worker: OpenBLAS threads spin for a while after each
  # LAPACK call (the LQR design) and would steal the other worker's core.
  saved = {k: os.environ.get(k) for k in _BLAS_ENV}
  os.environ.update({k: "1" for k in _BLAS_ENV})
  try:
    for p in procs:
      p.start()
  finally:
    for k, v in saved.items():
      if v is None:
        os.environ.pop(k, None)
      else:
        os.environ[k] = v
  for _ in procs:
    ready.acquire()
  s0 = _cpu_ticks()
  t0 = time.perf_counter()
  start.set()
  res = [out.get() for _ in procs]
  wall = time.perf_counter() - t0
  s1 = _cpu_ticks()
  for p in procs:
    p.join()
  done = sum(r[2] for r in res)
  idle = None
  if s0 is not None and s1 is not None and s1[1] > s0[1]:
    idle = (s1[0] - s0[0]) / (s1[1] - s0[1])
  return {
    "wall_s": wall,
    "episodes": n_proc * n_episodes,
    "completed": int(done),
    "eps_per_s": n_proc * n_episodes / wall,
    "cpu_share": float(np.mean([c / w for w, c, _ in res])),
    "cpu_ms_per_episode": 1e3 * sum(c for _, c, _ in res) / (n_proc * n_episodes),
    "machine_idle": idle,
  }


def _cpu_ticks():
  """(idle, total) jiffies of the whole machine from /proc/stat (None elsewhere)."""
  try:
    with open("/proc/stat") as f:
      v = [int(x) for x in f.readline().split()[1:]]
  except (OSError, ValueError):
    return None
  return v[3] + v[4], sum(v[:8])  # idle + iowait, all but guest


def processes(*, rounds: int, n_episodes: int) -> dict:
  ctx = mp.get_context("spawn")  # a clean interpreter per worker, as a sweep tool would use
  samples = {1: [], 2: []}
  for i in range(rounds):
    for n in (1, 2) if i % 2 == 0 else (2, 1):
      samples[n].append(parallel_round(ctx, n, n_episodes))
  out = {}
  for n, rs in samples.items():
    idle = [r["machine_idle"] for r in rs if r["machine_idle"] is not None]
    out[n] = {
      "eps_per_s": float(np.median([r["eps_per_s"] for r in rs])),
      "cpu_share": float(np.median([r["cpu_share"] for r in rs])),
      "cpu_ms_per_episode": float(np.median([r["cpu_ms_per_episode"] for r in rs])),
      "machine_idle": float(np.median(idle)) if idle else None,
      "completed": int(sum(r["completed"] for r in rs)),
      "episodes": int(sum(r["episodes"] for r in rs)),
      "rounds": rs,
    }
  speedup = out[2]["eps_per_s"] / out[1]["eps_per_s"]
  paired = [b["eps_per_s"] / a["eps_per_s"] for a, b in zip(samples[1], samples[2])]
  return {
    "per_processes": out,
    "speedup": speedup,
    "speedup_paired_min": float(min(paired)),
    "speedup_paired_max": float(max(paired)),
    # throughput per unit of CPU actually received: what 2 processes would
    # give on 2 free cores
    "speedup_cpu_normalised": speedup * out[1]["cpu_share"] / out[2]["cpu_share"],
    "meets_target": bool(speedup >= TARGET_SPEEDUP),
  }


# --- 2. episode length ----------------------------------------------------------


def lengths(robot: RobotModel, durations, *, repeats: int) -> dict:
  ctrl = LQRController(robot.params)
  base = scenarios.BUILTIN["balance"]
  cases = {}
  for d in durations:
    sc = base.with_changes(duration=float(d))

    def case(sc=sc):
      with _harness.Timer() as tm:
        sim.run(robot, ctrl, sc)
      return tm.wall

    cases[d] = case
  for f in cases.values():
    f()
  t = _harness.interleaved(cases, repeats)
  med = np.array([np.median(t[d]) for d in durations])
  dur = np.asarray(durations, dtype=float)
  slope, intercept = np.polyfit(dur, med, 1)
  fit = slope * dur + intercept
  resid = float(np.max(np.abs(med - fit) / med))
  rows = [
    {"duration_s": float(d), "wall_ms": 1e3 * m, "fit_ms": 1e3 * f, "ms_per_sim_s": 1e3 * m / d}
    for d, m, f in zip(dur, med, fit)
  ]
  return {
    "rows": rows,
    "slope_ms_per_s": 1e3 * slope,
    "intercept_ms": 1e3 * intercept,
    "max_rel_residual": resid,
  }


# --- 3. MPC horizon -------------------------------------------------------------


def horizons(robot: RobotModel, ps, *, duration: float, repeats: int) -> dict:
  # imported here, not at the top: the spawned workers of part 1 import this
  # module and run LQR only, so they need not load the MPC (and OSQP)
  from twsbr_mj.controllers.mpc import MPCController

  settings = _harness.paper_mpc_settings()
  sc = scenarios.BUILTIN["pulse"].with_changes(duration=duration)
  ctrls, setup, errors = {}, {}, {}
  for p in ps:
    t0 = time.perf_counter()
    try:
      ctrls[p] = MPCController(robot.params, **{**settings, "p": p})
    except Exception as e:  # a horizon the controller cannot build is a result
      errors[p] = f"construction failed: {e!r}"
      continue
    setup[p] = time.perf_counter() - t0
  compute = {p: [] for p in ctrls}
  status = {}

  def make(p):
    def case():
      with _harness.Timer() as tm:
        ep = sim.run(robot, ctrls[p], sc)
      compute[p].append(float(np.median(ep.compute_time)) if ep.compute_time.size else np.nan)
      status[p] = ep.status.value
      return tm.wall

    return case

  t = _harness.interleaved({p: make(p) for p in ctrls}, repeats)
  rows = []
  for p in ps:
    if p in errors:
      rows.append({"p": p, "status": errors[p]})
    else:
      rows.append(
        {
          "p": p,
          "setup_ms": 1e3 * setup[p],
          "compute_median_us": 1e6 * float(np.median(compute[p])),
          "episode_ms": 1e3 * float(np.median(t[p])),
          "status": status[p],
        }
      )
  return {"duration_s": duration, "m": settings["m"], "u_limit": settings["u_limit"], "rows": rows}


def run(*, smoke: bool) -> dict:
  robot = RobotModel()
  proc = processes(rounds=1 if smoke else 5, n_episodes=3 if smoke else 40)
  lens = lengths(
    robot, [0.5, 1.0, 2.0] if smoke else [1.0, 2.0, 5.0, 10.0, 20.0, 40.0], repeats=2 if smoke else 7
  )
  hz = horizons(
    robot,
    [5, 10] if smoke else [2, 5, 10, 15, 20, 25, 30, 40],
    duration=1.0 if smoke else 16.0,
    repeats=1 if smoke else 5,
  )

  pp = proc["per_processes"]
  t1 = format_table(
    [
      {
        "procs": n,
        "eps": pp[n]["eps_per_s"],
        "share": pp[n]["cpu_share"],
        "cpu": pp[n]["cpu_ms_per_episode"],
        "idle": pp[n]["machine_idle"],
        "ok": f"{pp[n]['completed']}/{pp[n]['episodes']}",
      }
      for n in (1, 2)
    ],
    [
      ("procs", "processes", "d"),
      ("eps", "episodes/s", ".1f"),
      ("share", "CPU share/process", ".2f"),
      ("cpu", "CPU ms/episode", ".1f"),
      ("idle", "machine idle", ".2f"),
      ("ok", "completed", "s"),
    ],
  )
  t1 += (
    f"\n2 vs 1 process: {proc['speedup']:.2f}x (paired rounds {proc['speedup_paired_min']:.2f}"
    f"-{proc['speedup_paired_max']:.2f}x); target >= {TARGET_SPEEDUP}; episodes: "
    f"{SHORT.name} (LQR)\nper CPU received (2 x CPU per episode on 1 process / on 2): "
    f"{proc['speedup_cpu_normalised']:.2f}x, what 2 free cores would give"
  )
  idle1 = pp[1]["machine_idle"]
  if idle1 is not None and idle1 < 0.35:
    t1 += (
      f"\nthe second core was not free (machine idle {idle1:.2f} while 1 process ran; "
      f"0.5 = free): the wall-time speedup measures the other jobs, not the benchmark"
    )
  t2 = format_table(
    lens["rows"],
    [
      ("duration_s", "episode [s]", "g"),
      ("wall_ms", "wall [ms]", ".1f"),
      ("fit_ms", "linear fit [ms]", ".1f"),
      ("ms_per_sim_s", "ms per simulated s", ".2f"),
    ],
  )
  t2 += (
    f"\nwall = {lens['slope_ms_per_s']:.2f} ms/s * T + {lens['intercept_ms']:.2f} ms; "
    f"largest residual {100 * lens['max_rel_residual']:.1f}% (LQR, balance)"
  )
  t3 = format_table(
    hz["rows"],
    [
      ("p", "horizon p", "d"),
      ("setup_ms", "setup [ms]", ".1f"),
      ("compute_median_us", "compute/period median [us]", ".1f"),
      ("episode_ms", f"episode {hz['duration_s']:g} s [ms]", ".1f"),
      ("status", "status", "s"),
    ],
  )
  t3 += f"\nMPC m = {hz['m']}, |u| <= {hz['u_limit']:g} V, pulse"
  table = "\n\n".join([t1, t2, t3]) + f"\nload {_harness.loadavg()}"
  return {
    "processes": proc,
    "lengths": lens,
    "horizons": hz,
    "target_speedup": TARGET_SPEEDUP,
    "table": table,
  }


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
