"""Run every benchmark: ``python -m benchmarks [--smoke] [--out DIR] [--only NAME ...]``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import time
import traceback
from pathlib import Path

import benchmarks
from benchmarks import _harness


def discover() -> list[str]:
  return sorted(m.name for m in pkgutil.iter_modules(benchmarks.__path__) if not m.name.startswith("_"))


def main(argv=None) -> int:
  p = argparse.ArgumentParser(prog="python -m benchmarks")
  p.add_argument("--smoke", action="store_true", help="short mode (CI)")
  p.add_argument("--out", default="out/bench")
  p.add_argument("--only", nargs="*", help="run only these benchmarks")
  args = p.parse_args(argv)
  names = discover()
  if args.only:
    unknown = sorted(set(args.only) - set(names))
    if unknown:
      print(
        f"python -m benchmarks: unknown benchmark(s) {', '.join(unknown)}; available: {', '.join(names)}",
        file=sys.stderr,
      )
      return 2
    names = [n for n in names if n in args.only]
  t0 = time.perf_counter()
  failed = []
  walls = []
  for name in names:
    t1 = time.perf_counter()
    try:
      mod = importlib.import_module(f"benchmarks.{name}")
      _harness.execute(mod.NAME, mod.run, smoke=args.smoke, out=Path(args.out))
    except Exception as e:  # report every benchmark, then fail
      traceback.print_exc()
      print(f"benchmark {name} failed: {e!r}", file=sys.stderr)
      failed.append(name)
    walls.append(f"{name} {time.perf_counter() - t1:.1f} s")
  print(
    f"{len(names) - len(failed)} benchmarks ran in {time.perf_counter() - t0:.1f} s "
    f"({', '.join(walls)}); load {_harness.loadavg()}" + (f"; failed: {', '.join(failed)}" if failed else "")
  )
  return 1 if failed else 0


if __name__ == "__main__":
  sys.exit(main())
