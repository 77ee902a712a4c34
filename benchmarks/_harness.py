"""Shared plumbing for the benchmark scripts: arguments, machine info, JSON.

A benchmark module defines ``NAME`` and ``run(*, smoke: bool) -> dict`` (its
figures, JSON-serialisable, including a ``"table"`` string to print) and ends
with ``if __name__ == "__main__": sys.exit(harness.main(NAME, run))``.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import platform
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from twsbr_mj.core.jsonio import write_json

PACKAGES = (
  "twsbr-mj",
  "mujoco",
  "numpy",
  "scipy",
  "osqp",
  "control",
  "mcap",
  "foxglove-sdk",
  "cvxpy",
  "do-mpc",
  "casadi",
)


def machine_info() -> dict:
  """What the figures were measured on: CPU, cores, Python, library versions."""
  versions = {}
  for pkg in PACKAGES:
    try:
      versions[pkg] = importlib.metadata.version(pkg)
    except importlib.metadata.PackageNotFoundError:
      pass
  cpu = platform.processor()
  try:
    with open("/proc/cpuinfo") as f:
      for line in f:
        if line.startswith("model name"):
          cpu = line.split(":", 1)[1].strip()
          break
  except OSError:
    pass
  try:
    rev = subprocess.run(
      ["git", "describe", "--always", "--dirty"],
      capture_output=True,
      text=True,
      timeout=5,
      cwd=Path(__file__).parent,
    ).stdout.strip()
  except (OSError, subprocess.SubprocessError):
    rev = ""
  return {
    "cpu": cpu,
    "cores": os.cpu_count(),
    "python": platform.python_version(),
    "platform": platform.platform(),
    "versions": versions,
    "git": rev,
    "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
  }


def loadavg() -> list[float] | None:
  """The 1, 5 and 15 minute load averages (None where the OS has none)."""
  try:
    return [round(v, 2) for v in os.getloadavg()]
  except OSError:
    return None


def interleaved(cases: dict[str, Callable[[], object]], repeats: int) -> dict[str, list]:
  """Run every case once per round, ``repeats`` rounds (A, B, A, B, ...).

  Each case returns its own measurement (e.g. a time [s], so it can leave
  set-up out, or a (wall, cpu) pair from :class:`Timer`). The order inside a
  round alternates so that no case always runs first. Interleaving spreads
  slow phases of a shared machine over all cases, so ratios of medians stay
  meaningful under load.
  """
  names = list(cases)
  out: dict[str, list] = {n: [] for n in names}
  for i in range(repeats):
    for n in names if i % 2 == 0 else names[::-1]:
      out[n].append(cases[n]())
  return out


class Timer:
  """Wall and CPU time of a block: ``with Timer() as t: ...; t.wall, t.cpu``.

  CPU time is this thread's (time.thread_time): it leaves out the time the
  process waited for a core, so on a shared, loaded machine the CPU-time
  ratio is the steadier figure; wall time is what users see.
  """

  __slots__ = ("wall", "cpu", "_w", "_c")

  def __enter__(self):
    self._c = time.thread_time()
    self._w = time.perf_counter()
    return self

  def __exit__(self, *exc):
    self.wall = time.perf_counter() - self._w
    self.cpu = time.thread_time() - self._c
    return False


def paper_mpc_settings() -> dict:
  """The paper's MPC options for MPCController (Ts, p, m from the controller's
  defaults, the 5 V bound from twsbr_mj.paper.study)."""
  # Imported here, not at module level, so that benchmarks which never touch
  # the MPC do not pay for importing it (and OSQP).
  from twsbr_mj.controllers import mpc
  from twsbr_mj.paper.study import U_LIMIT

  return {"Ts": mpc.DEFAULT_TS, "p": mpc.DEFAULT_P, "m": mpc.DEFAULT_M, "u_limit": U_LIMIT}


def optional_import(module: str):
  """The module, or None if it is not installed.

  Only for genuinely optional dependencies (the peers in the ``bench`` extra,
  clarabel): required parts of twsbr_mj are imported directly so that a broken
  install fails loudly instead of being reported as "not available".
  """
  import importlib

  try:
    return importlib.import_module(module)
  except ImportError:
    return None


def parser(name: str) -> argparse.ArgumentParser:
  p = argparse.ArgumentParser(prog=f"python -m benchmarks.{name}")
  p.add_argument("--smoke", action="store_true", help="a few seconds: proves the benchmark works")
  p.add_argument("--out", default="out/bench", help="folder for NAME.json (default out/bench)")
  return p


def execute(name: str, run: Callable[..., dict], *, smoke: bool, out: Path) -> dict:
  t0 = time.perf_counter()
  load_before = loadavg()
  result = run(smoke=smoke)
  result = {
    "benchmark": name,
    "smoke": smoke,
    "wall_s": time.perf_counter() - t0,
    "machine": machine_info(),
    "loadavg_before": load_before,
    "loadavg_after": loadavg(),
    **result,
  }
  table = result.pop("table", "")
  print(f"== {name}{' (smoke)' if smoke else ''} ==")
  if table:
    print(table)
  path = Path(out) / f"{name}.json"
  write_json(path, result)
  print(f"-> {path}\n")
  return result


def main(name: str, run: Callable[..., dict], argv=None) -> int:
  args = parser(name).parse_args(argv)
  execute(name, run, smoke=args.smoke, out=Path(args.out))
  return 0
