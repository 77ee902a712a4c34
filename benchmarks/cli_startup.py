"""Start-up time of the light ``twsbr`` commands, as whole processes.

``twsbr --help``, ``twsbr params``, ``twsbr scenarios`` and ``twsbr --version``
need none of NumPy, MuJoCo, SciPy, python-control or the Foxglove SDK; each
should start in <= 0.3 s. Every case is the console script run as a new
process (output to /dev/null), several times, interleaved with the others
(``_harness.interleaved``) and beside ``python -c pass``, the interpreter's
own start-up, as the baseline. Figures per case: median wall time, median CPU
time of the child (user + system: steadier on a loaded machine), the ratio of
the medians to the baseline's, and what the imports cost (``python -X
importtime``, median of 3 runs: the imports beyond those of ``python -c
pass``, and which heavy packages were among them). The 0.3 s target is judged
on the CPU median: on a shared machine the wall time also holds the waits for
a core.

A second table times what a run and a campaign worker wait for before any
work (issue 24), beside ``python -c pass`` and ``python -c "import mujoco"``
(the floor of anything that simulates) and ``python -c "import distributed"``
(the floor of a Dask worker): ``twsbr run --scenario tilt`` whole (a 5 s
LQR episode included; target <= 0.9 s wall) and a "worker ready" process,
which imports what a LocalCluster worker imports before its first episode
(Dask's worker, the preload, the episode code) and rebuilds the
campaign_scaling spec as a worker's first task does (the spec's check
designs its controller; target <= 1.5 s wall). Medians of interleaved runs
with the load average; the heavy packages each imported. Both run once untimed
first: the timed runs find the designs of the design cache
(``twsbr_mj.core.diskcache``) as a user's second run does; a third case runs
``twsbr run`` with the cache off (``TWSBR_CACHE_DIR=off``: every process
designs with SciPy), the figure of a first run.

Every child runs with this checkout first on PYTHONPATH: the figures are
this tree's, not those of a copy installed in the environment.

``python -m benchmarks.cli_startup [--smoke] [--out DIR]``
"""

from __future__ import annotations

import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

from benchmarks import _harness
from twsbr_mj.core.tables import format_table

NAME = "cli_startup"

TARGET_S = 0.3
COMMANDS = (("--help",), ("params",), ("scenarios",), ("--version",))
HEAVY = ("numpy", "mujoco", "scipy", "control", "foxglove", "mcap", "matplotlib", "osqp")
ROOT = Path(__file__).resolve().parents[1]
RUN_ARGS = ("run", "--scenario", "tilt")
RUN_TARGET_S, WORKER_TARGET_S = 0.9, 1.5  # wall, issue 24
# the SciPy subpackages a MuJoCo run does not need, listed when a case imports them
HEAVY_RUN = (
  "control",
  "matplotlib",
  "scipy.linalg",
  "scipy.signal",
  "scipy.optimize",
  "scipy.integrate",
  "scipy.sparse",
  "glfw",
)
# what a LocalCluster worker imports before its first episode (the preload: imported, then
# its dask_setup called), then the first task's spec rebuild
WORKER_CODE = (
  "import distributed.nanny, distributed.worker\n"
  "import twsbr_mj.campaign.worker_setup\n"
  "twsbr_mj.campaign.worker_setup.dask_setup(None)\n"
  "from twsbr_mj.campaign import episode\n"
  "from twsbr_mj.campaign import spec as specs\n"
  "s = specs.from_dict({spec!r})\n"
  "episode.spec_for(s.identity(), s.digest())\n"
  "from twsbr_mj.controllers import catalog\n"
  "from twsbr_mj.robot.mjmodel import RobotModel\n"
  "from twsbr_mj.sim import runner\n"
)
# the campaign_scaling benchmark's spec (benchmarks/campaign_scaling.py), as plain data
SCALING_SPEC = {
  "name": "scaling",
  "samples": 150,
  "seed": 0,
  "scenarios": ["tilt"],
  "controller": [{"key": "lqr", "kind": "lqr"}],
  "factors": {f"robot.{k}": {"dist": "relative", "spread": 0.1} for k in ("M", "H", "R_m", "K_t", "R", "m")},
}


def child_env() -> dict[str, str]:
  """The environment of every child: this checkout first on PYTHONPATH."""
  env = dict(os.environ)
  env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
  return env


REPEATS, SMOKE_REPEATS = 15, 3
RUN_REPEATS, SMOKE_RUN_REPEATS = 9, 1  # the start-up of runs and workers (seconds each)
IMPORT_RUNS = 3  # runs under python -X importtime (full mode; 1 in smoke mode)


def twsbr_argv() -> list[str]:
  """The installed console script next to this interpreter (else ``python -m twsbr_mj.cli``)."""
  exe = shutil.which("twsbr", path=os.path.dirname(sys.executable))
  return [exe] if exe else [sys.executable, "-m", "twsbr_mj.cli"]


def timed(argv: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
  """(wall, CPU) seconds of one run of ``argv`` as a child process (``env``: more
  variables); it must exit 0."""
  before = resource.getrusage(resource.RUSAGE_CHILDREN)
  t0 = time.perf_counter()
  r = subprocess.run(
    argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=120, env={**child_env(), **(env or {})}
  )
  wall = time.perf_counter() - t0
  after = resource.getrusage(resource.RUSAGE_CHILDREN)
  if r.returncode != 0:
    raise RuntimeError(f"{' '.join(argv)} exited {r.returncode}: {r.stderr.decode()[-500:]}")
  cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
  return wall, cpu


def _top_level(importtime: str) -> dict[str, float]:
  """name -> cumulative time [s] of the top-level (not nested) imports in
  ``python -X importtime`` output."""
  out = {}
  for line in importtime.splitlines():
    if line.startswith("import time:") and line.count("|") == 2:
      _, cumulative, name = line.split("|")
      if cumulative.strip().isdigit() and not name.startswith("  "):
        out[name.strip()] = out.get(name.strip(), 0.0) + int(cumulative) * 1e-6
  return out


# main() as the console script calls it: its arguments in sys.argv
_MAIN = (
  "import os, sys\nsys.stdout = open(os.devnull, 'w')\nsys.argv = ['twsbr', *{argv!r}]\n"
  "from twsbr_mj.cli import main\n"
  "try:\n  main()\nexcept SystemExit:\n  pass\n"
)
_HEAVY_REPORT = (
  "\nimport sys\nprint('heavy:' + ','.join(m for m in {heavy!r} if m in sys.modules), file=sys.stderr)\n"
)


def import_cost(
  code: str, baseline: dict[str, float], *, runs: int, heavy: tuple[str, ...] = HEAVY
) -> tuple[float, list[str]]:
  """Import time [s] of running ``code`` beyond the names in ``baseline`` (the
  interpreter's own imports; median of ``runs``), and which of ``heavy`` it imported."""
  code = code + _HEAVY_REPORT.format(heavy=heavy)
  costs, found = [], ""
  for _ in range(runs):
    r = subprocess.run(
      [sys.executable, "-X", "importtime", "-c", code],
      capture_output=True,
      text=True,
      timeout=120,
      env=child_env(),
    )
    if r.returncode != 0:
      raise RuntimeError(f"python -X importtime -c ... exited {r.returncode}: {r.stderr[-500:]}")
    found = next((line[6:] for line in r.stderr.splitlines() if line.startswith("heavy:")), "")
    costs.append(sum(t for n, t in _top_level(r.stderr).items() if n not in baseline))
  return statistics.median(costs), [h for h in found.split(",") if h]


def _row(name: str, samples: list[tuple[float, float]]) -> dict:
  return {
    "case": name,
    "runs": len(samples),
    "wall_median_s": statistics.median(w for w, _ in samples),
    "cpu_median_s": statistics.median(c for _, c in samples),
    "wall_min_s": min(w for w, _ in samples),
    "wall_s": [w for w, _ in samples],
    "cpu_s": [c for _, c in samples],
  }


def startup(*, repeats: int, import_runs: int, baseline: dict[str, float]) -> dict:
  """``twsbr run --scenario tilt`` and a campaign worker's start, beside their floors."""
  twsbr = twsbr_argv()
  worker = WORKER_CODE.format(spec=SCALING_SPEC)
  py = sys.executable
  run = "twsbr " + " ".join(RUN_ARGS)
  off = {"TWSBR_CACHE_DIR": "off"}
  cases = {  # name -> (argv, more environment)
    "python -c pass": ([py, "-c", "pass"], None),
    'python -c "import mujoco"': ([py, "-c", "import mujoco"], None),
    'python -c "import distributed"': ([py, "-c", "import distributed"], None),
    run: (twsbr + list(RUN_ARGS), None),
    run + " (design cache off)": (twsbr + list(RUN_ARGS), off),
    "worker ready": ([py, "-c", worker], None),
  }
  codes = {run: _MAIN.format(argv=list(RUN_ARGS)), "worker ready": worker}
  targets = {run: RUN_TARGET_S, "worker ready": WORKER_TARGET_S}
  for name in codes:  # the designs stored, as a user's second run finds them
    timed(*cases[name])
  load0 = _harness.loadavg()
  samples = _harness.interleaved({n: (lambda c=c: timed(*c)) for n, c in cases.items()}, repeats)
  load1 = _harness.loadavg()
  rows = [_row(n, samples[n]) for n in cases]
  base, mj, dist = (r["wall_median_s"] for r in rows[:3])
  for r in rows:
    r["x_pass"] = r["wall_median_s"] / base
    r["x_mujoco"] = r["wall_median_s"] / mj
    r["x_distributed"] = r["wall_median_s"] / dist
    if r["case"] in codes:
      r["imports_s"], r["heavy_imports"] = import_cost(
        codes[r["case"]], baseline, runs=import_runs, heavy=HEAVY_RUN
      )
      r["heavy"] = ",".join(r["heavy_imports"]) or "none"
      r["target_s"] = targets[r["case"]]
      r["within_target"] = r["wall_median_s"] <= r["target_s"]
      r["ok"] = "yes" if r["within_target"] else "NO"
  table = format_table(
    rows,
    [
      ("case", "process", "s"),
      ("runs", "runs", "d"),
      ("wall_median_s", "wall med [s]", ".3f"),
      ("cpu_median_s", "cpu med [s]", ".3f"),
      ("x_mujoco", "x import mujoco", ".2f"),
      ("x_distributed", "x import distributed", ".2f"),
      ("imports_s", "imports [s]", ".3f"),
      ("heavy", "not needed, imported", "s"),
      ("target_s", "target wall [s]", ".1f"),
      ("ok", "met", "s"),
    ],
  )
  table += (
    f"\nwhole processes, medians of {repeats} interleaved runs; twsbr run: a 5 s LQR episode "
    "included, its design from the design cache (a first run's: cache off); worker ready: a "
    "LocalCluster worker's imports and its first task's spec rebuild (the campaign_scaling "
    f"spec); load average {load0} before, {load1} after"
  )
  return {"rows": rows, "table": table, "loadavg": [load0, load1]}


def run(*, smoke: bool) -> dict:
  repeats = SMOKE_REPEATS if smoke else REPEATS
  twsbr = twsbr_argv()
  cases = {"python -c pass": [sys.executable, "-c", "pass"]}
  for args in COMMANDS:
    cases["twsbr " + " ".join(args)] = twsbr + list(args)
  samples = _harness.interleaved({n: (lambda a=a: timed(a)) for n, a in cases.items()}, repeats)
  base_imports = _top_level(
    subprocess.run(
      [sys.executable, "-X", "importtime", "-c", "pass"],
      capture_output=True,
      text=True,
      timeout=60,
      env=child_env(),
    ).stderr
  )
  rows = [_row(n, samples[n]) for n in cases]
  base = rows[0]
  for r, args in zip(rows[1:], COMMANDS):
    r["wall_ratio"] = r["wall_median_s"] / base["wall_median_s"]
    r["cpu_ratio"] = r["cpu_median_s"] / base["cpu_median_s"] if base["cpu_median_s"] else None
    code = _MAIN.format(argv=list(args))
    r["imports_s"], r["heavy_imports"] = import_cost(code, base_imports, runs=1 if smoke else IMPORT_RUNS)
    r["heavy"] = ",".join(r["heavy_imports"]) or "none"
    # judged on CPU time: on an idle machine wall ~ CPU; on a loaded one the wall
    # time also counts the waits for a core (see the load averages in the JSON)
    r["within_target"] = r["cpu_median_s"] <= TARGET_S
    r["ok"] = "yes" if r["within_target"] else "NO"
  table = format_table(
    rows,
    [
      ("case", "command", "s"),
      ("runs", "runs", "d"),
      ("wall_median_s", "wall med [s]", ".3f"),
      ("wall_ratio", "x python", ".1f"),
      ("cpu_median_s", "cpu med [s]", ".3f"),
      ("cpu_ratio", "x python", ".1f"),
      ("imports_s", "imports [s]", ".3f"),
      ("heavy", "heavy imports", "s"),
      ("ok", f"cpu <= {TARGET_S:g} s", "s"),
    ],
  )
  table += (
    f"\nwhole processes ({' '.join(twsbr)} ...), medians of {repeats} interleaved runs; "
    "x python: ratio to the median of `python -c pass`; imports: python -X importtime "
    f"(median of {1 if smoke else IMPORT_RUNS}), beyond the interpreter's own; "
    f"load average {_harness.loadavg()}"
  )
  runs = startup(
    repeats=SMOKE_RUN_REPEATS if smoke else RUN_REPEATS,
    import_runs=1 if smoke else IMPORT_RUNS,
    baseline=base_imports,
  )
  return {
    "command": twsbr,
    "target_s": TARGET_S,
    "rows": rows,
    "startup": runs,
    "table": table + "\n\n" + runs["table"],
  }


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
