"""Peak memory: resident set size of one episode and of ``twsbr bench paper``.

Each case runs in its own process, started by a small launcher process that
reports resource.getrusage(RUSAGE_CHILDREN).ru_maxrss once that only child
has ended (launched straight from this process, a child would inherit this
process's peak RSS). Baselines separate what the interpreter and the imports
cost from what a run adds:

* ``python``: an empty interpreter;
* ``import``: import twsbr_mj and its dependencies, compile the robot;
* ``episode LQR`` / ``episode MPC``: one 20 s episode ("pulse" stretched),
  the physics-rate arrays included (20 001 rows);
* ``bench paper``: ``twsbr bench paper`` (its default outputs: tables, JSON,
  figures, MCAP logs) into a temporary folder. Skipped in smoke mode (~25 s).

``python -m benchmarks.memory [--smoke]``
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile

from benchmarks import _harness
from twsbr_mj.core.tables import format_table

NAME = "memory"

_IMPORT = (
  "import twsbr_mj.sim.runner, twsbr_mj.sim.scenarios\n"
  "from twsbr_mj.robot.mjmodel import RobotModel\n"
  "robot = RobotModel()\n"
)
_EPISODE = _IMPORT + (
  "from twsbr_mj.sim import scenarios; from twsbr_mj.sim import runner as sim\n"
  "sc = scenarios.BUILTIN['pulse'].with_changes(duration={duration})\n"
  "{make}\n"
  "ep = sim.run(robot, ctrl, sc)\n"
  "assert ep.status is sim.EpisodeStatus.COMPLETED, ep.message\n"
  "print(ep.t.size)\n"
)
_LQR = "from twsbr_mj.controllers.lqr import LQRController\nctrl = LQRController(robot.params)"
_MPC = (
  "from twsbr_mj.controllers.mpc import MPCController\nctrl = MPCController(robot.params, **{settings!r})"
)


# A small launcher between us and the measured child: a child inherits the
# peak RSS of the process it was forked (or vforked) from, which for this
# benchmark process would be ~150 MiB. The launcher is a fresh interpreter of
# a few MiB; the figure is its RUSAGE_CHILDREN after its only child ended.
_LAUNCHER = (
  "import json, resource, subprocess, sys, time\n"
  "argv, cwd, timeout = json.loads(sys.argv[1])\n"
  "t0 = time.perf_counter()\n"
  "try:\n"
  "  r = subprocess.run(argv, cwd=cwd, timeout=timeout, capture_output=True)\n"
  "  rc, err = r.returncode, r.stderr.decode(errors='replace')[-2000:]\n"
  "except subprocess.TimeoutExpired:\n"
  "  rc, err = None, f'timed out after {timeout:g} s'\n"
  "print(json.dumps({'rc': rc, 'err': err, 'wall': time.perf_counter() - t0,\n"
  "                  'maxrss': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))\n"
)


def run_child(argv: list[str], *, timeout: float, cwd: str | None = None) -> dict:
  """Run argv in a child of a small launcher: its peak RSS [MiB] and wall time."""
  r = subprocess.run(
    [sys.executable, "-c", _LAUNCHER, json.dumps([argv, cwd, timeout])],
    capture_output=True,
    text=True,
    timeout=timeout + 60,
  )
  if r.returncode != 0:
    return {"ok": False, "error": f"launcher failed: {r.stderr[-500:]}"}
  res = json.loads(r.stdout)
  # ru_maxrss is in KiB on Linux, bytes on macOS
  scale = 1.0 / 1024 / 1024 if sys.platform == "darwin" else 1.0 / 1024
  ok = res["rc"] == 0
  return {
    "ok": ok,
    "returncode": res["rc"],
    "wall_s": res["wall"],
    "peak_rss_mib": res["maxrss"] * scale,
    "stderr": "" if ok else res["err"],
    "error": None if res["rc"] is not None else res["err"],
  }


def bench_paper_argv() -> list[str]:
  """The command that starts ``twsbr``, checked with ``twsbr bench paper --help``.

  ``twsbr bench paper`` is a required part of the package: if the probe
  fails, the install is broken and the benchmark fails with the reason.
  """
  # the venv's own script first: PATH may hold another install's twsbr
  exe = shutil.which("twsbr", path=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
  argv = [exe] if exe else [sys.executable, "-m", "twsbr_mj.cli"]
  r = subprocess.run(argv + ["bench", "paper", "--help"], capture_output=True, text=True, timeout=60)
  if r.returncode != 0:
    raise RuntimeError(
      f"{' '.join(argv)} bench paper --help exited {r.returncode}: {r.stderr.strip()[-500:]}"
    )
  return argv


def run(*, smoke: bool) -> dict:
  # probed first, and in smoke mode too: a broken ``twsbr bench paper`` fails
  # the run before minutes go into the other cases
  paper_argv = bench_paper_argv()
  py = sys.executable
  duration = 2.0 if smoke else 20.0
  cases = [
    ("python", [py, "-c", "pass"], "an empty interpreter"),
    ("import", [py, "-c", _IMPORT], "imports + compiled robot"),
    (
      "episode LQR",
      [py, "-c", _EPISODE.format(duration=duration, make=_LQR)],
      f"one {duration:g} s episode (pulse)",
    ),
  ]
  if smoke:  # each child pays ~2 s of imports: prove the mechanism on two
    cases = [cases[0], cases[2]]
  else:
    settings = _harness.paper_mpc_settings()
    cases.append(
      (
        "episode MPC",
        [py, "-c", _EPISODE.format(duration=duration, make=_MPC.format(settings=settings))],
        f"one {duration:g} s episode (pulse), p = {settings['p']}",
      )
    )
  rows = []
  for name, argv, what in cases:
    r = run_child(argv, timeout=300)
    rows.append({"case": name, "what": what, **r})
  if smoke:
    rows.append(
      {
        "case": "bench paper",
        "what": "twsbr bench paper",
        "ok": None,
        "note": "skipped in smoke mode (~25 s)",
      }
    )
  else:
    with tempfile.TemporaryDirectory() as tmp:
      r = run_child(paper_argv + ["bench", "paper", "--out", tmp], timeout=900, cwd=tmp)
    rows.append({"case": "bench paper", "what": "twsbr bench paper (default outputs)", **r})
  base = next((r["peak_rss_mib"] for r in rows if r["case"] == "import" and r.get("ok")), None)
  for r in rows:
    if r.get("ok") and base is not None and r["case"] not in ("python", "import"):
      r["over_import_mib"] = r["peak_rss_mib"] - base
    if r.get("ok") is False and not r.get("note"):
      r["note"] = r.get("error") or f"exit {r.get('returncode')}: {r.get('stderr', '')[-200:]}"
  table = format_table(
    rows,
    [
      ("case", "case", "s"),
      ("what", "what", "s"),
      ("peak_rss_mib", "peak RSS [MiB]", ".1f"),
      ("over_import_mib", "over import [MiB]", ".1f"),
      ("wall_s", "wall [s]", ".2f"),
      ("note", "note", "s"),
    ],
  )
  table += "\npeak RSS of each case's own process (RUSAGE_CHILDREN of a small launcher)"
  return {"rows": rows, "table": table}


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
