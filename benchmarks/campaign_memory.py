"""Campaign driver memory: peak RSS of the driver for N short episodes.

The claim checked: the driver streams (a bounded window of tasks in flight,
rows written in parts as they arrive), so its memory does not grow with the
number of episodes. Each size runs ``twsbr_mj.campaign.engine.run`` in a
fresh driver process (a child of this one) on the engine's own LocalCluster
of 2 workers; short episodes (LQR, 0.2 s, the initial pitch uniform in
+-0.05 rad), batch 50.

Measured on the driver process only: the workers (and their nannies) are
other processes and are not counted. The driver reads its own
``VmHWM`` (peak resident set, /proc/self/status; per address space, so it
does not inherit this process's peak as ``ru_maxrss`` of a vforked child
can) at three points:

* ``before``: imports (distributed included) done and the spec built,
  before ``engine.run``;
* ``streamed``: at the progress callback of the last row (every episode
  run and received; the parts written but the final merge not yet done);
* ``peak``: after ``engine.run`` returned (the merge of the parts into
  ``episodes.parquet`` included).

``python -m benchmarks.campaign_memory [--smoke]`` (smoke: 100 and 500
episodes; full: 1,000 and 10,000).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile

from benchmarks import _harness
from twsbr_mj.core.tables import format_table

NAME = "campaign_memory"
WORKERS = 2
BATCH = 50
DURATION = 0.2

# The driver: a fresh interpreter (the LocalCluster's workers are spawned, so
# the script is guarded by __main__).
_DRIVER = """
import json, resource, sys, time
from pathlib import Path

def status_kib(key):
  try:
    with open('/proc/self/status') as f:
      for line in f:
        if line.startswith(key + ':'):
          return int(line.split()[1])
  except OSError:
    pass
  return None

def main():
  n, workers, batch, duration, out = json.loads(sys.argv[1])
  from twsbr_mj.campaign import dataset, engine, spec
  import distributed  # noqa: F401 - in the baseline: the library, not the cluster's state
  sp = spec.from_dict({
      'name': 'memory', 'samples': n, 'seed': 0,
      'scenario': [{'name': 'short', 'duration': duration, 'initial': {'psi': 0.02}}],
      'controller': [{'key': 'lqr', 'kind': 'lqr'}],
      'factors': {'initial.psi': {'dist': 'uniform', 'low': -0.05, 'high': 0.05}}})
  before = status_kib('VmHWM')
  seen = {'streamed': None, 'rss_max': 0, 'calls': 0}
  def progress(done, total, falls):
    seen['calls'] += 1
    seen['rss_max'] = max(seen['rss_max'], status_kib('VmRSS') or 0)
    if done == total:
      seen['streamed'] = status_kib('VmHWM')
  t0 = time.perf_counter()
  o = engine.run(sp, Path(out), workers=workers, batch=batch, on_progress=progress)
  wall = time.perf_counter() - t0
  rows = dataset.read_rows(Path(out), columns=['episode', 'status'])
  print(json.dumps({
      'status': o.status, 'episodes': o.episodes, 'ran': o.ran, 'tasks': o.tasks,
      'workers': o.workers, 'rows': rows.num_rows,
      'completed': sum(s == 'completed' for s in rows.column('status').to_pylist()),
      'wall_s': wall, 'before_kib': before, 'streamed_kib': seen['streamed'],
      'peak_kib': status_kib('VmHWM'), 'rss_max_during_kib': seen['rss_max'],
      'ru_maxrss_self': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
      'progress_calls': seen['calls']}))

if __name__ == '__main__':
  main()
"""


def driver(n: int, *, timeout: float) -> dict:
  """Run a campaign of ``n`` episodes in a fresh driver process: its figures."""
  with tempfile.TemporaryDirectory(prefix="twsbr-campaign-memory-") as tmp:
    r = subprocess.run(
      [sys.executable, "-c", _DRIVER, json.dumps([n, WORKERS, BATCH, DURATION, f"{tmp}/c"])],
      capture_output=True,
      text=True,
      timeout=timeout,
    )
  if r.returncode != 0:
    raise RuntimeError(f"driver of {n} episodes exited {r.returncode}: {r.stderr[-1500:]}")
  res = json.loads(r.stdout.strip().splitlines()[-1])
  if res["status"] != "complete" or res["rows"] != n:
    raise RuntimeError(f"driver of {n} episodes: {res['status']}, {res['rows']} rows")
  mib = {k[:-4] + "_mib": (v / 1024 if v is not None else None) for k, v in res.items() if k.endswith("_kib")}
  return {"episodes": n, **{k: v for k, v in res.items() if not k.endswith("_kib")}, **mib}


def run(*, smoke: bool) -> dict:
  sizes = (100, 500) if smoke else (1000, 10000)
  load0 = _harness.loadavg()
  rows = [driver(n, timeout=600 if smoke else 3600) for n in sizes]
  small, big = rows
  grow_streamed = big["streamed_mib"] - small["streamed_mib"]
  grow_peak = big["peak_mib"] - small["peak_mib"]
  per_ep = 1024 * 1024 / (big["episodes"] - small["episodes"])
  res = {
    "workers": WORKERS,
    "batch": BATCH,
    "duration_s": DURATION,
    "sizes": list(sizes),
    "rows": rows,
    "growth_streamed_mib": grow_streamed,
    "growth_peak_mib": grow_peak,
    "growth_streamed_bytes_per_episode": grow_streamed * per_ep,
    "growth_peak_bytes_per_episode": grow_peak * per_ep,
    "loadavg_before": load0,
    "loadavg_after": _harness.loadavg(),
  }
  for r in rows:
    r["over_before_mib"] = r["peak_mib"] - r["before_mib"]
    r["rate"] = r["episodes"] / r["wall_s"]
  t = format_table(
    rows,
    [
      ("episodes", "episodes", "d"),
      ("tasks", "tasks", "d"),
      ("before_mib", "before run [MiB]", ".1f"),
      ("streamed_mib", "peak at last row [MiB]", ".1f"),
      ("peak_mib", "peak incl. merge [MiB]", ".1f"),
      ("over_before_mib", "peak - before [MiB]", ".1f"),
      ("wall_s", "wall [s]", ".1f"),
      ("rate", "episodes/s", ".0f"),
    ],
  )
  t += (
    f"\ndriver process only (VmHWM); {WORKERS} workers, batch {BATCH}, LQR {DURATION:g} s "
    f"episodes\n{sizes[1]} vs {sizes[0]} episodes: peak at last row "
    f"{grow_streamed:+.1f} MiB ({res['growth_streamed_bytes_per_episode']:.0f} B/episode), "
    f"peak incl. merge {grow_peak:+.1f} MiB ({res['growth_peak_bytes_per_episode']:.0f} "
    f"B/episode)\nload {_harness.loadavg()}"
  )
  res["table"] = t
  return res


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
