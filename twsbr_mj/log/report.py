"""``twsbr report``: metrics recomputed from a log alone, and the standard plots.

The metrics come from :func:`twsbr_mj.metrics.metrics_of` applied to the
episode read back from the file, so they are the run's own metrics if the log
holds every physics step (the writer stores doubles losslessly). They are
compared with the values the writer stored at the end of the run.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from twsbr_mj import metrics as metrics_mod
from twsbr_mj.log.reader import LogData

TOLERANCE = 1e-12


def recompute(data: LogData) -> dict:
  return metrics_mod.metrics_of(data.episode, u_limit=data.u_limit, lead=data.lead)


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


def _json_safe(o):
  if isinstance(o, float) and not math.isfinite(o):
    return None if math.isnan(o) else ("inf" if o > 0 else "-inf")
  return o


def write_plots(data: LogData, out: Path, *, stem: str) -> list[Path]:
  """PNG plots of the episode into ``out``; returns the files written.

  ``STEM_response.png``: the figure ``twsbr bench paper`` draws
  (:func:`twsbr_mj.plots.paper_figure`: pitch, position, yaw, both voltages
  with the limits); ``STEM_path_timing.png``: the axle's path on the floor
  and the controller's compute time per call.
  """
  from matplotlib.figure import Figure   # Agg canvas, no display needed

  ep = data.episode
  out.mkdir(parents=True, exist_ok=True)
  v_supply = data.metadata.get("log", {}).get("v_supply")
  R = data.metadata.get("params", {}).get("R")
  files = []
  title = (f"{stem}: {ep.meta.get('controller', '')} on {ep.meta.get('scenario', '')} "
           f"({ep.meta.get('plant', '')}, {ep.status.value})")
  path = out / f"{stem}_response.png"
  try:
    from twsbr_mj.plots import paper_figure
  except ImportError:
    paper_figure = None
  if paper_figure is not None and R is not None:
    paper_figure({str(ep.meta.get("controller", stem)): ep}, path, title=title,
                 u_limit=data.u_limit, v_supply=v_supply, wheel_radius=float(R))
  else:
    _response_figure(ep, path, title=title, u_limit=data.u_limit, v_supply=v_supply)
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
  fig.savefig(path, dpi=110)
  files.append(path)
  return files


def _response_figure(ep, path: Path, *, title: str, u_limit, v_supply) -> None:
  from matplotlib.figure import Figure

  fig = Figure(figsize=(10, 9), layout="constrained")
  ax = fig.subplots(4, 1, sharex=True)
  ax[0].plot(ep.t, ep.x[:, 1], label="psi")
  ax[0].set_ylabel("pitch psi [rad]")
  ax[1].plot(ep.t, ep.x[:, 0], label="theta")
  ax[1].plot(ep.t, ep.r[:, 0], "--", label="theta_ref")
  ax[1].set_ylabel("wheel angle theta [rad]")
  ax[2].plot(ep.t, ep.x[:, 4], label="phi")
  ax[2].plot(ep.t, ep.r[:, 2], "--", label="phi_ref")
  ax[2].set_ylabel("yaw phi [rad]")
  ax[3].step(ep.t, ep.u[:, 0], where="post", label="v_l")
  ax[3].step(ep.t, ep.u[:, 1], where="post", label="v_r")
  for lim, style, label in ((v_supply, ":", "supply limit"), (u_limit, "--", "controller limit")):
    if lim is not None:
      for sgn in (1, -1):
        ax[3].axhline(sgn * lim, color="0.5", lw=0.8, ls=style, label=label if sgn > 0 else None)
  ax[3].set_ylabel("voltage [V]")
  ax[3].set_xlabel("time [s]")
  for a in ax:
    a.grid(True, alpha=0.3)
    a.legend(loc="upper right", fontsize=8)
  fig.suptitle(title)
  fig.savefig(path, dpi=110)


def write_metrics(recomputed: dict, stored: dict | None, out: Path, *, stem: str) -> Path:
  out.mkdir(parents=True, exist_ok=True)
  path = out / f"{stem}_metrics.json"
  path.write_text(json.dumps({"recomputed": {k: _json_safe(v) for k, v in recomputed.items()},
                              "stored": None if stored is None else
                              {k: _json_safe(v) for k, v in stored.items()}}, indent=2) + "\n")
  return path
