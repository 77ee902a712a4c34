"""Campaign engine: throughput on 1 and 2 Dask workers, and engine overhead.

A campaign of identical-cost episodes (LQR on ``tilt``, 5 s, each of M, H,
R_m, K_t, R, m +-10 % uniform: every episode compiles its robot and designs
its controller) is run with :func:`twsbr_mj.campaign.engine.run` on the
engine's own ``LocalCluster`` (processes, one thread each), as
``twsbr campaign SPEC --workers N`` does, at the engine's default batch.
1- and 2-worker runs are interleaved (1, 2, 2, 1, 1, 2, ...); medians and
the ratio of medians are reported, with the machine's idle fraction during
each run (/proc/stat) and the load average: the machine has 2 cores shared
with other jobs.

Each run is timed from the ``engine.run`` call to its return ("call": what a
user waits for, cluster start-up, worker imports and shutdown included) and,
from the progress callback's times, over the "stream": from the first rows
received to the last (the steady state, start-up and shutdown left out).

* Throughput [episodes/s]: call = N / call time; stream = the episodes
  after the first task / stream time. Target: 2 workers >= 1.8x 1 worker.
* Engine overhead (1 worker) = time x workers / summed episode wall times
  - 1, for the call and for the stream (the stream's episode time is the
  mean episode time x its episodes). Target <= 5 %. The call figure counts
  start-up, which is a fixed cost of a few seconds (measured separately
  below): it is the figure for a campaign of this length (~1 min), and
  shrinks in proportion for longer campaigns.
* CPU/worker: the CPU time the worker processes (and their nannies, this
  process's descendants, psutil) used during the stream / (workers x stream
  time): below 1 when other jobs took the cores. The stream speedup
  multiplied by CPU/worker(1) / CPU/worker(2) is what 2 free cores would give.

Against the physics limit: the serial bare-physics time of the campaign's
episodes is measured in this process for a sample of them (each episode
run once with its sampled robot, its trajectory's physics then replayed
with bare ``mj_step``: ``benchmarks.closed_loop.bare_replay``, median of 3;
the campaign's figure is the sample's mean x its episodes). Reported:
episodes per second per core (call and stream) beside the limit (1 /
mean bare time), and the call time over the serial bare-physics time
(issue 24's target: <= 0.65 on 2 workers, start-up included; the limit is
1 / workers).

A separate cluster of each size measures the fixed costs: cluster start
(LocalCluster + Client), the import of the episode code still left for a
worker's first task (``client.run``), shutdown, the round trip of a no-op
task, and checks that every worker has OPENBLAS/OMP/MKL_NUM_THREADS=1.
Spawned workers re-import the parent's ``__main__`` module: run as
``python -m benchmarks.campaign_scaling`` (which imports the simulator),
the workers import the episode code while the cluster starts, so it is in
"cluster start" and little is left for the first task; under ``twsbr
campaign`` the split differs, the sum (cluster start + first task) is the
start-up either way.

``python -m benchmarks.campaign_scaling [--smoke]``
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import _harness
from benchmarks.throughput import _cpu_ticks
from twsbr_mj.core.tables import format_table

NAME = "campaign_scaling"
TARGET_SPEEDUP = 1.8
TARGET_OVERHEAD = 0.05
TARGET_OVER_BARE = 0.65  # 2 workers: call time / serial bare-physics time (issue 24)
FACTORS = ("M", "H", "R_m", "K_t", "R", "m")


def campaign(samples: int):
  """The benchmark's spec: ``samples`` LQR episodes on tilt, robots +-10 %."""
  from twsbr_mj.campaign import spec

  return spec.from_dict(
    {
      "name": "scaling",
      "description": "LQR on tilt, robot factors +-10 % uniform",
      "samples": samples,
      "seed": 0,
      "scenarios": ["tilt"],
      "controller": [{"key": "lqr", "kind": "lqr"}],
      "factors": {f"robot.{k}": {"dist": "relative", "spread": 0.1} for k in FACTORS},
    }
  )


# issue 24's campaign: the robustness campaign's first four controllers (the
# LQR, the LQ tracker and the two MPCs it had when the issue was filed) on its
# first samples, both paper cases: ROBUSTNESS_SAMPLES x 2 x 4 = 200 episodes
ROBUSTNESS_CONTROLLERS = ("lqr", "lqt", "mpc_u_psi", "mpc_pre_u_psi")
ROBUSTNESS_SAMPLES = 25


def robustness_slice(samples: int):
  """The built-in robustness spec cut to ``samples`` and
  :data:`ROBUSTNESS_CONTROLLERS` (its batch, seed and factors unchanged)."""
  import dataclasses

  from twsbr_mj.campaign import spec

  full = spec.load("robustness")
  keep = tuple(c for c in full.controllers if c.key in ROBUSTNESS_CONTROLLERS)
  return dataclasses.replace(full, samples=samples, controllers=keep)


# --- one campaign run -----------------------------------------------------------


def one_run(spec, workers: int) -> dict:
  """Run ``spec`` on a fresh LocalCluster of ``workers``: times and counts."""
  import psutil

  from twsbr_mj.campaign import dataset, engine

  calls: list[tuple[float, int, float]] = []  # (time, done, CPU of our descendants [s])
  me = psutil.Process()

  def progress(done: int, total: int, falls: int) -> None:
    calls.append((time.perf_counter(), done, _descendants_cpu(me)))

  with tempfile.TemporaryDirectory(prefix="twsbr-scaling-") as tmp:
    out = Path(tmp) / "c"
    s0 = _cpu_ticks()
    load0 = _harness.loadavg()
    t0 = time.perf_counter()
    outcome = engine.run(spec, out, workers=workers, on_progress=progress)
    t1 = time.perf_counter()
    s1 = _cpu_ticks()
    rows = dataset.read_rows(out, columns=["episode", "status", "wall_s", "worker"])
  n = spec.n_episodes
  if outcome.status != "complete" or rows.num_rows != n:
    raise RuntimeError(f"campaign on {workers} workers: {outcome.status}, {rows.num_rows} of {n} rows")
  walls = np.asarray(rows.column("wall_s").to_numpy(), dtype=float)
  arrivals = [c for c in calls if c[1] > 0]
  first_t, first_done, first_cpu = arrivals[0]
  last_t, _, last_cpu = arrivals[-1]
  stream_n = n - first_done
  # the stream needs a few arrivals to be a rate (smoke runs have two tasks)
  stream_s = last_t - first_t if len(arrivals) >= 4 else 0.0
  stream_episode_s = float(walls.mean()) * stream_n
  idle = None
  if s0 is not None and s1 is not None and s1[1] > s0[1]:
    idle = (s1[0] - s0[0]) / (s1[1] - s0[1])
  statuses = rows.column("status").to_pylist()
  # the CPU the worker processes got during the stream, per worker and second
  share = (last_cpu - first_cpu) / (workers * stream_s) if stream_s > 0 else None
  return {
    "workers": workers,
    "episodes": n,
    "tasks": outcome.tasks,
    "status": outcome.status,
    "completed": int(sum(s == "completed" for s in statuses)),
    "distinct_workers": len(set(rows.column("worker").to_pylist())),
    "call_s": t1 - t0,
    "engine_wall_s": outcome.wall_s,
    "episode_s": outcome.episode_s,
    "episode_mean_ms": 1e3 * float(walls.mean()),
    "episode_cv": float(walls.std() / walls.mean()),
    "to_first_rows_s": first_t - t0,
    "stream_s": stream_s,
    "after_last_row_s": t1 - last_t,
    "call_eps_per_s": n / (t1 - t0),
    "stream_eps_per_s": stream_n / stream_s if stream_s > 0 else None,
    "call_overhead": (t1 - t0) * workers / outcome.episode_s - 1,
    "stream_overhead": stream_s * workers / stream_episode_s - 1 if stream_s > 0 else None,
    "worker_cpu_share": share,
    "machine_idle": idle,
    "loadavg_before": load0,
    "loadavg_after": _harness.loadavg(),
  }


def _descendants_cpu(proc) -> float:
  """User + system CPU time [s] of every live descendant of ``proc`` (the
  LocalCluster's nannies and workers)."""
  import psutil

  total = 0.0
  for p in proc.children(recursive=True):
    try:
      c = p.cpu_times()
      total += c.user + c.system
    except psutil.Error:  # ended between the listing and the read
      pass
  return total


# --- the physics limit --------------------------------------------------------------

BARE_SAMPLE = 12  # episodes whose bare physics is timed (full mode; 3 in smoke mode)


def bare_physics(spec, episodes) -> dict:
  """Bare-physics wall time [s] of ``episodes`` of ``spec``: each run once in this
  process with its sampled robot and the spec's controller, then its trajectory's
  physics replayed with bare mj_step (median of 3 replays)."""
  from benchmarks.closed_loop import _RecordingPlant, bare_replay
  from twsbr_mj.campaign import episode as ep
  from twsbr_mj.campaign import factors as fx
  from twsbr_mj.controllers import catalog
  from twsbr_mj.robot.mjmodel import RobotModel
  from twsbr_mj.robot.params import RobotParams
  from twsbr_mj.sim import runner as sim

  bare, closed = [], []
  for k in episodes:
    sample, cell, entry = spec.locate(k)
    params, scenario = fx.apply(ep.sample_values(spec, sample, cell), RobotParams(), cell.scenario)
    robot = RobotModel(params)
    controller = catalog.build(entry.kind, RobotParams(), entry.options, cache=True)
    plant = _RecordingPlant(robot)
    t0 = time.perf_counter()
    sim.run(robot, controller, scenario, plant=plant)
    closed.append(time.perf_counter() - t0)
    replay = bare_replay(robot, plant.periods)
    bare.append(float(np.median([replay()[0] for _ in range(3)])))
  return {
    "episodes": [int(k) for k in episodes],
    "bare_s": bare,
    "bare_mean_s": float(np.mean(bare)),
    "in_process_mean_s": float(np.mean(closed)),
    "in_process_over_bare": float(np.mean(closed) / np.mean(bare)),
  }


# --- fixed costs of a cluster ---------------------------------------------------


def fixed_costs(workers: int, *, imports: bool, noop_tasks: int) -> dict:
  """Start a cluster as the engine does, probe its workers, close it."""
  from distributed import wait

  from benchmarks import _campaign_probe as probe
  from twsbr_mj.campaign import engine

  t0 = time.perf_counter()
  client, cluster = engine.local_cluster(workers)
  start = time.perf_counter() - t0
  try:
    env = client.run(probe.blas_env)
    imp = client.run(probe.episode_imports) if imports else {}
    t1 = time.perf_counter()
    futs = [client.submit(probe.noop, i, pure=False) for i in range(noop_tasks)]
    wait(futs)
    noop_ms = 1e3 * (time.perf_counter() - t1) / max(noop_tasks, 1)
    del futs
  finally:
    t2 = time.perf_counter()
    client.close(timeout=10)
    cluster.close(timeout=10)
    close = time.perf_counter() - t2
  pinned = all(all(v == "1" for v in e.values()) for e in env.values())
  return {
    "workers": workers,
    "cluster_start_s": start,
    "close_s": close,
    "import_s": [float(v) for v in imp.values()],
    "noop_task_ms": noop_ms,
    "noop_tasks": noop_tasks,
    "blas_env": list(env.values()),
    "blas_pinned": pinned,
  }


# --- the benchmark --------------------------------------------------------------


def _median(rs: list[dict], key: str):
  v = [r[key] for r in rs if r.get(key) is not None]
  return float(np.median(v)) if v else None


def run(*, smoke: bool) -> dict:
  from twsbr_mj.campaign import engine

  samples, rounds = (6, 1) if smoke else (150, 3)
  spec = campaign(samples)
  # smoke: the 2-worker cluster only (BLAS pinning, no-op round trip), no import probe
  costs = [
    fixed_costs(n, imports=not smoke, noop_tasks=20 if smoke else 200) for n in ((2,) if smoke else (1, 2))
  ]
  runs = _harness.interleaved({1: lambda: one_run(spec, 1), 2: lambda: one_run(spec, 2)}, rounds)
  n_bare = 3 if smoke else BARE_SAMPLE
  limit = bare_physics(spec, np.linspace(0, spec.n_episodes - 1, n_bare).round().astype(int))
  serial_bare_s = limit["bare_mean_s"] * spec.n_episodes
  for n, rs in runs.items():
    for r in rs:
      r["call_over_serial_bare"] = r["call_s"] / serial_bare_s
      r["call_eps_per_s_per_core"] = r["call_eps_per_s"] / n
      sps = r["stream_eps_per_s"]
      r["stream_eps_per_s_per_core"] = sps / n if sps is not None else None
  med = {
    n: {
      k: _median(rs, k)
      for k in (
        "call_s",
        "stream_s",
        "to_first_rows_s",
        "after_last_row_s",
        "call_eps_per_s",
        "stream_eps_per_s",
        "call_overhead",
        "stream_overhead",
        "episode_mean_ms",
        "worker_cpu_share",
        "machine_idle",
        "call_over_serial_bare",
        "call_eps_per_s_per_core",
        "stream_eps_per_s_per_core",
      )
    }
    for n, rs in runs.items()
  }
  speedup_call = med[2]["call_eps_per_s"] / med[1]["call_eps_per_s"]
  speedup_stream = (
    med[2]["stream_eps_per_s"] / med[1]["stream_eps_per_s"]
    if med[1]["stream_eps_per_s"] and med[2]["stream_eps_per_s"]
    else None
  )
  share1, share2 = med[1]["worker_cpu_share"], med[2]["worker_cpu_share"]
  # the stream speedup per unit of CPU the workers received: what 2 free cores give
  speedup_cpu = speedup_stream * share1 / share2 if speedup_stream is not None and share1 and share2 else None
  paired = [b["call_eps_per_s"] / a["call_eps_per_s"] for a, b in zip(runs[1], runs[2])]
  result = {
    "spec": {
      "samples": samples,
      "episodes": spec.n_episodes,
      "scenario": "tilt",
      "controller": "lqr",
      "factors": [f"robot.{k}" for k in FACTORS],
      "spread": 0.1,
      "batch": {
        str(n): engine.task_size(spec.batch or engine.DEFAULT_BATCH, spec.n_episodes, n) for n in (1, 2)
      },
    },
    "rounds": rounds,
    "runs": {str(n): rs for n, rs in runs.items()},
    "medians": {str(n): m for n, m in med.items()},
    "fixed_costs": costs,
    "physics_limit": {
      **limit,
      "serial_bare_s": serial_bare_s,
      "limit_eps_per_s_per_core": 1.0 / limit["bare_mean_s"],
      "target_call_over_serial_bare_2_workers": TARGET_OVER_BARE,
    },
    "speedup_call": speedup_call,
    "speedup_stream": speedup_stream,
    "speedup_stream_cpu_normalised": speedup_cpu,
    "speedup_call_paired": paired,
    "overhead_call": med[1]["call_overhead"],
    "overhead_stream": med[1]["stream_overhead"],
    "target_speedup": TARGET_SPEEDUP,
    "target_overhead": TARGET_OVERHEAD,
    "meets_speedup_call": bool(speedup_call >= TARGET_SPEEDUP),
    "meets_speedup_stream": bool(speedup_stream is not None and speedup_stream >= TARGET_SPEEDUP),
    "meets_overhead_call": bool(med[1]["call_overhead"] <= TARGET_OVERHEAD),
    "meets_overhead_stream": bool(
      med[1]["stream_overhead"] is not None and med[1]["stream_overhead"] <= TARGET_OVERHEAD
    ),
  }
  result["robustness_slice"] = robustness_run(smoke=smoke)
  result["table"] = _table(result, runs, med, costs) + "\n\n" + _robustness_table(result["robustness_slice"])
  return result


def robustness_run(*, smoke: bool) -> dict:
  """Issue 24's measure: :func:`robustness_slice` on 2 workers, the call
  against the serial bare physics of its episodes."""
  from twsbr_mj.campaign import engine

  spec = robustness_slice(2 if smoke else ROBUSTNESS_SAMPLES)
  n_bare = 3 if smoke else BARE_SAMPLE
  limit = bare_physics(spec, np.linspace(0, spec.n_episodes - 1, n_bare).round().astype(int))
  serial = limit["bare_mean_s"] * spec.n_episodes
  r = one_run(spec, 2)
  return {
    "episodes": spec.n_episodes,
    "controllers": list(ROBUSTNESS_CONTROLLERS),
    "batch": engine.task_size(spec.batch or engine.DEFAULT_BATCH, spec.n_episodes, 2),
    "run": r,
    "physics_limit": limit,
    "serial_bare_s": serial,
    "call_over_serial_bare": r["call_s"] / serial,
    "target_call_over_serial_bare_2_workers": TARGET_OVER_BARE,
    "meets_call_over_serial_bare": bool(r["call_s"] / serial <= TARGET_OVER_BARE),
  }


def _robustness_table(rs: dict) -> str:
  r, lim = rs["run"], rs["physics_limit"]
  return (
    f"issue 24's campaign: the robustness spec's {', '.join(rs['controllers'])} on "
    f"{rs['episodes'] // 8} samples, both cases ({rs['episodes']} episodes, batch {rs['batch']}), 2 workers\n"
    f"call {r['call_s']:.1f} s (start-up included; {r['episode_mean_ms']:.0f} ms per episode in a worker), "
    f"serial bare physics {rs['serial_bare_s']:.1f} s ({1e3 * lim['bare_mean_s']:.0f} ms per episode, "
    f"{len(lim['episodes'])} episodes replayed; in process {lim['in_process_over_bare']:.2f}x): "
    f"call / serial bare {rs['call_over_serial_bare']:.2f}, target <= {TARGET_OVER_BARE} (floor 0.5)"
  )


def _table(res: dict, runs: dict, med: dict, costs: list[dict]) -> str:
  rows = [
    {
      "w": n,
      "call": m["call_s"],
      "first": m["to_first_rows_s"],
      "stream": m["stream_s"],
      "tail": m["after_last_row_s"],
      "eps_call": m["call_eps_per_s"],
      "eps_stream": m["stream_eps_per_s"],
      "ep": m["episode_mean_ms"],
      "ovh_call": 100 * m["call_overhead"],
      "ovh_stream": None if m["stream_overhead"] is None else 100 * m["stream_overhead"],
      "share": m["worker_cpu_share"],
      "idle": m["machine_idle"],
      "n": len(runs[n]),
    }
    for n, m in med.items()
  ]
  t = format_table(
    rows,
    [
      ("w", "workers", "d"),
      ("n", "runs", "d"),
      ("call", "call [s]", ".1f"),
      ("first", "to 1st rows [s]", ".1f"),
      ("stream", "stream [s]", ".1f"),
      ("tail", "after last [s]", ".1f"),
      ("eps_call", "eps/s call", ".2f"),
      ("eps_stream", "eps/s stream", ".2f"),
      ("ep", "episode [ms]", ".0f"),
      ("ovh_call", "overhead call [%]", "+.1f"),
      ("ovh_stream", "overhead stream [%]", "+.1f"),
      ("share", "CPU/worker", ".2f"),
      ("idle", "machine idle", ".2f"),
    ],
  )
  sp = res["spec"]
  st = res["speedup_stream"]
  t += (
    f"\nmedians of {res['rounds']} interleaved runs per size; {sp['episodes']} episodes "
    f"(LQR, tilt 5 s, 6 robot factors +-10 %), engine default batch ({sp['batch']['1']} on 1 worker, "
    f"{sp['batch']['2']} on 2)"
  )
  t += (
    f"\n2 vs 1 worker: {res['speedup_call']:.2f}x over the call (paired "
    f"{min(res['speedup_call_paired']):.2f}-{max(res['speedup_call_paired']):.2f}x), "
    + (f"{st:.2f}x over the stream" if st is not None else "stream -")
    + f"; target >= {TARGET_SPEEDUP}"
  )
  if res["speedup_stream_cpu_normalised"] is not None:
    t += (
      f"\nper CPU the workers received (CPU/worker: their CPU time / stream time): "
      f"{res['speedup_stream_cpu_normalised']:.2f}x, what 2 free cores would give"
    )
  ovs = res["overhead_stream"]
  t += (
    f"\nengine overhead, 1 worker: {100 * res['overhead_call']:+.1f} % over the call "
    f"(start-up and shutdown included), "
    + (f"{100 * ovs:+.1f} % over the stream" if ovs is not None else "stream -")
    + f"; target <= {100 * TARGET_OVERHEAD:.0f} %"
  )
  t2 = format_table(
    [
      {
        "w": c["workers"],
        "start": c["cluster_start_s"],
        "imp": max(c["import_s"]) if c["import_s"] else None,
        "close": c["close_s"],
        "noop": c["noop_task_ms"],
        "blas": "yes" if c["blas_pinned"] else f"NO {c['blas_env']}",
      }
      for c in costs
    ],
    [
      ("w", "workers", "d"),
      ("start", "cluster start [s]", ".2f"),
      ("imp", "import left for 1st task [s]", ".2f"),
      ("close", "shutdown [s]", ".2f"),
      ("noop", "no-op task [ms]", ".2f"),
      ("blas", "BLAS 1 thread", "s"),
    ],
  )
  lim = res["physics_limit"]
  t3 = format_table(
    [
      {
        "w": n,
        "call": m["call_eps_per_s_per_core"],
        "stream": m["stream_eps_per_s_per_core"],
        "limit": lim["limit_eps_per_s_per_core"],
        "frac": m["call_eps_per_s_per_core"] / lim["limit_eps_per_s_per_core"],
        "over": m["call_over_serial_bare"],
        "floor": 1.0 / n,
      }
      for n, m in med.items()
    ],
    [
      ("w", "workers", "d"),
      ("call", "eps/s/core call", ".2f"),
      ("stream", "eps/s/core stream", ".2f"),
      ("limit", "bare-physics limit", ".2f"),
      ("frac", "call / limit", ".2f"),
      ("over", "call / serial bare", ".2f"),
      ("floor", "its floor", ".2f"),
    ],
  )
  t3 += (
    f"\nbare physics of {len(lim['episodes'])} of the episodes (bare mj_step over each one's trajectory): "
    f"mean {1e3 * lim['bare_mean_s']:.0f} ms, serial {lim['serial_bare_s']:.1f} s for the campaign; "
    f"in process an episode takes {lim['in_process_over_bare']:.2f}x its bare physics; "
    f"target call / serial bare <= {TARGET_OVER_BARE} on 2 workers"
  )
  return (
    t
    + "\n\nagainst the physics limit\n"
    + t3
    + "\n\nfixed costs (a separate cluster of each size)\n"
    + t2
    + f"\nload {_harness.loadavg()}"
  )


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
