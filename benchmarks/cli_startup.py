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

from benchmarks import _harness
from twsbr_mj.core.tables import format_table

NAME = "cli_startup"

TARGET_S = 0.3
COMMANDS = (("--help",), ("params",), ("scenarios",), ("--version",))
HEAVY = ("numpy", "mujoco", "scipy", "control", "foxglove", "mcap", "matplotlib", "osqp")
REPEATS, SMOKE_REPEATS = 15, 3
IMPORT_RUNS = 3  # runs under python -X importtime (full mode; 1 in smoke mode)


def twsbr_argv() -> list[str]:
  """The installed console script next to this interpreter (else ``python -m twsbr_mj.cli``)."""
  exe = shutil.which("twsbr", path=os.path.dirname(sys.executable))
  return [exe] if exe else [sys.executable, "-m", "twsbr_mj.cli"]


def timed(argv: list[str]) -> tuple[float, float]:
  """(wall, CPU) seconds of one run of ``argv`` as a child process; it must exit 0."""
  before = resource.getrusage(resource.RUSAGE_CHILDREN)
  t0 = time.perf_counter()
  r = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=120)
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


_MAIN = (
  "import os, sys\nsys.stdout = open(os.devnull, 'w')\n"
  "from twsbr_mj.cli import main\n"
  "try:\n  main({argv!r})\nexcept SystemExit:\n  pass\n"
  "print('heavy:' + ','.join(m for m in {heavy!r} if m in sys.modules), file=sys.stderr)\n"
)


def import_cost(args: tuple[str, ...], baseline: dict[str, float], *, runs: int) -> tuple[float, list[str]]:
  """Import time [s] of ``twsbr ARGS`` beyond the names in ``baseline`` (the
  interpreter's own imports; median of ``runs``), and the heavy packages it imported."""
  code = _MAIN.format(argv=list(args), heavy=HEAVY)
  costs, heavy = [], ""
  for _ in range(runs):
    r = subprocess.run(
      [sys.executable, "-X", "importtime", "-c", code], capture_output=True, text=True, timeout=120
    )
    heavy = next((line[6:] for line in r.stderr.splitlines() if line.startswith("heavy:")), "")
    costs.append(sum(t for n, t in _top_level(r.stderr).items() if n not in baseline))
  return statistics.median(costs), [h for h in heavy.split(",") if h]


def run(*, smoke: bool) -> dict:
  repeats = SMOKE_REPEATS if smoke else REPEATS
  twsbr = twsbr_argv()
  cases = {"python -c pass": [sys.executable, "-c", "pass"]}
  for args in COMMANDS:
    cases["twsbr " + " ".join(args)] = twsbr + list(args)
  samples = _harness.interleaved({n: (lambda a=a: timed(a)) for n, a in cases.items()}, repeats)
  base_imports = _top_level(
    subprocess.run(
      [sys.executable, "-X", "importtime", "-c", "pass"], capture_output=True, text=True, timeout=60
    ).stderr
  )
  rows = []
  for n in cases:
    wall = statistics.median(w for w, _ in samples[n])
    cpu = statistics.median(c for _, c in samples[n])
    rows.append(
      {
        "case": n,
        "runs": repeats,
        "wall_median_s": wall,
        "cpu_median_s": cpu,
        "wall_min_s": min(w for w, _ in samples[n]),
        "wall_s": [w for w, _ in samples[n]],
        "cpu_s": [c for _, c in samples[n]],
      }
    )
  base = rows[0]
  for r, args in zip(rows[1:], COMMANDS):
    r["wall_ratio"] = r["wall_median_s"] / base["wall_median_s"]
    r["cpu_ratio"] = r["cpu_median_s"] / base["cpu_median_s"] if base["cpu_median_s"] else None
    r["imports_s"], r["heavy_imports"] = import_cost(args, base_imports, runs=1 if smoke else IMPORT_RUNS)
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
  return {"command": twsbr, "target_s": TARGET_S, "rows": rows, "table": table}


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
