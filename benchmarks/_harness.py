"""Shared plumbing for the benchmark scripts: arguments, machine info, JSON.

A benchmark module defines ``NAME`` and ``run(*, smoke: bool) -> dict`` (its
figures, JSON-serialisable, including a ``"table"`` string to print) and ends
with ``if __name__ == "__main__": sys.exit(harness.main(NAME, run))``.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

PACKAGES = ("twsbr-mj", "mujoco", "numpy", "scipy", "osqp", "control", "mcap", "foxglove-sdk",
            "cvxpy", "do-mpc", "casadi")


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
    rev = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True,
                         text=True, timeout=5, cwd=Path(__file__).parent).stdout.strip()
  except (OSError, subprocess.SubprocessError):
    rev = ""
  return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
          "platform": platform.platform(), "versions": versions, "git": rev,
          "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def _clean(o):
  """JSON without NaN/inf (they become null)."""
  if isinstance(o, float) and not math.isfinite(o):
    return None
  if isinstance(o, dict):
    return {str(k): _clean(v) for k, v in o.items()}
  if isinstance(o, (list, tuple)):
    return [_clean(v) for v in o]
  if hasattr(o, "tolist"):
    return _clean(o.tolist())
  return o


def write_json(path: Path, data: dict) -> None:
  path.parent.mkdir(parents=True, exist_ok=True)
  path.write_text(json.dumps(_clean(data), indent=2) + "\n")


def parser(name: str) -> argparse.ArgumentParser:
  p = argparse.ArgumentParser(prog=f"python -m benchmarks.{name}")
  p.add_argument("--smoke", action="store_true", help="a few seconds: proves the benchmark works")
  p.add_argument("--out", default="out/bench", help="folder for NAME.json (default out/bench)")
  return p


def execute(name: str, run: Callable[..., dict], *, smoke: bool, out: Path) -> dict:
  t0 = time.perf_counter()
  result = run(smoke=smoke)
  result = {"benchmark": name, "smoke": smoke, "wall_s": time.perf_counter() - t0,
            "machine": machine_info(), **result}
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
