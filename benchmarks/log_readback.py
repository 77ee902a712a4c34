"""Reading a log back: the whole run record of a 120 s log, side by side with
decoding its viewer messages one by one.

One 120 s LQR run (the "pulse" references repeated, 240 000 physics steps at
0.5 ms) is logged at every physics step. Cases, interleaved:

* ``read_log`` (what ``twsbr report`` does): summary, metadata and the exact
  Arrow record blocks, every chunk CRC-checked;
* the same without the chunk check (``check_chunks=False``);
* per message: every ``/state`` and ``/control`` message decoded with mcap's
  reader and its protobuf decoder into Python objects, the way the first
  version's reader rebuilt the record (a Python loop per message); this is
  the reference the ratio is taken against.

Target: ``read_log`` of the 120 s log <= 1 s (median).

``python -m benchmarks.log_readback [--smoke]`` (smoke: a 20 s log, 1 repeat)
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import _harness
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.core.tables import format_table
from twsbr_mj.log.reader import read_log
from twsbr_mj.log.writer import McapLogger
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

NAME = "log_readback"
TARGET_S = 1.0


def _per_message(path: Path) -> int:
  from mcap.reader import make_reader
  from mcap_protobuf.decoder import DecoderFactory

  n = 0
  with open(path, "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    rows = [
      (m.log_time, d.psi) for _, _, m, d in r.iter_decoded_messages(topics=["/state"], log_time_order=False)
    ]
    n += len(rows)
    n += sum(1 for _ in r.iter_decoded_messages(topics=["/control"], log_time_order=False))
  return n


def run(*, smoke: bool) -> dict:
  duration = 20.0 if smoke else 120.0
  repeats = 1 if smoke else 5
  robot = RobotModel()
  base = scenarios.BUILTIN["pulse"]
  sc = base.with_changes(name="pulse_long", duration=duration)
  tmp = Path(tempfile.mkdtemp(prefix="twsbr-readback-"))
  path = tmp / "long.mcap"
  with McapLogger(path, robot=robot) as lg:
    rec = sim.run(robot, LQRController(robot.params), sc, observers=[lg])
  size = path.stat().st_size

  cases = {
    "read_log": lambda: read_log(path),
    "read_log, chunks unchecked": lambda: read_log(path, check_chunks=False),
    "per-message decoding": lambda: _per_message(path),
  }
  for f in cases.values():  # warm-up (imports, page cache)
    f()
  samples: dict[str, list[float]] = {n: [] for n in cases}
  names = list(cases)
  for i in range(repeats):
    for n in names if i % 2 == 0 else names[::-1]:
      t0 = time.perf_counter()
      cases[n]()
      samples[n].append(time.perf_counter() - t0)
  back = read_log(path).record
  exact = all(np.array_equal(a, back.column(c.name), equal_nan=True) for c, a in rec.columns())
  path.unlink()
  tmp.rmdir()
  ref = float(np.median(samples["per-message decoding"]))
  rows = [
    {
      "case": n,
      "median_s": float(np.median(v)),
      "min_s": float(np.min(v)),
      "vs_per_message": float(np.median(v)) / ref,
      "samples_s": v,
    }
    for n, v in samples.items()
  ]
  main = rows[0]["median_s"]
  table = format_table(
    rows,
    [
      ("case", "case", "s"),
      ("median_s", "median [s]", ".3f"),
      ("min_s", "min [s]", ".3f"),
      ("vs_per_message", "× per-message", ".3f"),
    ],
  )
  table += (
    f"\n{duration:g} s log ({rec.n_phys} physics rows, {size / 2**20:.1f} MiB); medians of "
    f"{repeats} interleaved repeats; record read back bit-exact: {exact}; target "
    f"read_log <= {TARGET_S:g} s: {'met' if main <= TARGET_S else 'NOT met'}"
  )
  return {
    "duration_s": duration,
    "rows_physics": rec.n_phys,
    "file_mib": size / 2**20,
    "repeats": repeats,
    "rows": rows,
    "read_log_s": main,
    "exact": exact,
    "meets_target": bool(main <= TARGET_S),
    "table": table,
  }


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
