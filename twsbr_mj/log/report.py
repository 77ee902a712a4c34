"""``twsbr report``: metrics recomputed from a log alone, and the standard plots.

The metrics are the record's own (:meth:`twsbr_mj.sim.record.RunRecord.metrics`):
the log stores the run record exactly, with its settings and metric options,
so they are the run's metrics, computed the same way as in ``twsbr run`` and
``twsbr bench``. They are compared with the values the writer stored at the
end of the run.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from twsbr_mj.core.jsonio import write_json
from twsbr_mj.log.reader import LogData

TOLERANCE = 1e-12


def recompute(data: LogData) -> dict:
  """The metrics of the record read back (its settings' metric options)."""
  return data.record.metrics()


def compare(recomputed: dict, stored: dict | None) -> tuple[bool, float, list[str]]:
  """(equal within TOLERANCE, largest |difference|, keys that differ).

  Non-finite values must match exactly (inf == inf, nan == nan); strings and
  ints exactly; floats to TOLERANCE relative to max(1, |value|).
  """
  if stored is None:
    return False, float("nan"), ["no stored metrics (the run did not finish)"]
  worst, bad = 0.0, []
  for key in sorted(set(recomputed) | set(stored)):
    a, b = recomputed.get(key), stored.get(key)
    if isinstance(a, float) or isinstance(b, float):
      try:
        a, b = float(a), float(b)
      except (TypeError, ValueError):
        bad.append(key)
        continue
      if math.isnan(a) or math.isnan(b) or math.isinf(a) or math.isinf(b):
        if not (a == b or (math.isnan(a) and math.isnan(b))):
          bad.append(key)
        continue
      d = abs(a - b)
      worst = max(worst, d)
      if d > TOLERANCE * max(1.0, abs(a), abs(b)):
        bad.append(key)
    elif a != b:
      bad.append(key)
  return not bad, worst, bad


def _spans(spans) -> str:
  return ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in spans)


def damage(data: LogData) -> list[str]:
  """What is missing or corrupt in the log, one phrase each ([]: none):
  the bytes its end lacks, rows of the run record lost (with the time they
  span), corrupt chunks of viewer messages (with their span) and corrupt
  attachments. The metrics are still recomputed from what is left."""
  out = []
  if data.cut_short:
    out.append(data.cut_short)
  if data.gaps:
    lost = sum(b - a for a, b in data.gaps)
    out.append(f"run record rows lost at t = {_spans(data.gaps)} ({lost:.3f} s, NaN in the record)")
  n = max(data.bad_chunks, len(data.damaged_viewer))
  if n:
    what = f"{n} corrupt chunk{'s' if n != 1 else ''}"
    if data.damaged_viewer:
      what += f" (viewer messages at t = {_spans(data.damaged_viewer)})"
    out.append(what)
  n = data.bad_attachments
  if n:
    out.append(f"{n} corrupt attachment{'s' if n != 1 else ''}")
  return out


def write_plots(data: LogData, out: Path, *, stem: str) -> list[Path]:
  """PNG plots of the episode into ``out``; returns the files written.

  ``STEM_response.png``: the figure ``twsbr bench paper`` draws
  (:func:`twsbr_mj.sim.plots.paper_figure`: pitch, position, yaw, both voltages
  with the limits); ``STEM_path_timing.png``: the axle's path on the floor
  and the controller's compute time per call.
  """
  from matplotlib.figure import Figure  # Agg canvas, no display needed

  from twsbr_mj.sim.plots import drawable, paper_figure, save_figure

  ep = data.record
  s = ep.settings
  out.mkdir(parents=True, exist_ok=True)
  files = []
  title = drawable(f"{stem}: {s.controller_name} on {s.scenario_name} ({s.plant}, {ep.status.value})")
  path = out / f"{stem}_response.png"
  u_limit = s.u_limit if s.u_limit is not None else s.metrics.u_limit
  paper_figure(
    {drawable(s.controller_name or stem): ep},
    path,
    title=title,
    u_limit=u_limit,
    v_supply=s.v_supply,
    wheel_radius=s.wheel_radius,
  )
  files.append(path)

  fig = Figure(figsize=(10, 4), layout="constrained")
  a1, a2 = fig.subplots(1, 2)
  a1.plot(ep.pos[:, 0], ep.pos[:, 1])
  a1.plot(ep.pos[:1, 0], ep.pos[:1, 1], "o", label="start")
  a1.set_xlabel("x [m]")
  a1.set_ylabel("y [m]")
  a1.set_aspect("equal", adjustable="datalim")
  a1.set_title("axle path on the floor")
  a1.grid(True, alpha=0.3)
  a1.legend(fontsize=8)
  if ep.tc.size:
    a2.plot(ep.tc, ep.compute_time * 1e6, ".", ms=3, label="controller call")
    if np.any(ep.solve_time > 0):
      a2.plot(ep.tc, ep.solve_time * 1e6, ".", ms=3, label="solver")
    bad = ep.ctrl_status != 0
    if bad.any():
      a2.plot(ep.tc[bad], ep.compute_time[bad] * 1e6, "rx", label="solver not OK")
  a2.set_xlabel("time [s]")
  a2.set_ylabel("compute time [us]")
  a2.set_title("controller timing")
  a2.grid(True, alpha=0.3)
  a2.legend(fontsize=8)
  path = out / f"{stem}_path_timing.png"
  save_figure(fig, path)
  files.append(path)
  return files


def write_metrics(recomputed: dict, stored: dict | None, out: Path, *, stem: str) -> Path:
  """``STEM_metrics.json``: recomputed and stored metrics (non-finite as null)."""
  return write_json(out / f"{stem}_metrics.json", {"recomputed": recomputed, "stored": stored})
