"""PNG figures of a campaign report (Agg: files only, no display needed).

* ``survival_<factor>.png`` - fall probability (95 % Wilson band) against a
  swept factor, one line per controller, one panel per scenario x sensing
  (x the other swept factors' values);
* ``sensitivity_cell<k>.png`` - per sampled factor, the fall rate (with
  Wilson bars) by equal-count bin when the cell has falls, else the median
  max|psi|, one line per controller;
* ``max_abs_psi.png`` - the distribution of max|psi| per controller (box
  plot of the outcomes, points overlaid), one panel per cell, the
  controller's pitch bound drawn where it has one.

Each figure is its own :class:`matplotlib.figure.Figure` (no pyplot state).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from twsbr_mj.sim.plots import save_figure

_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
MAX_PANELS = 24  # max|psi| panels per figure (cells beyond are left out, said in the title)


def _figure(w: float, h: float, layout: str | None = "constrained"):
  from matplotlib.backends.backend_agg import FigureCanvasAgg
  from matplotlib.figure import Figure

  fig = Figure(figsize=(w, h), layout=layout)
  FigureCanvasAgg(fig)
  return fig


def _grid(fig, n: int, ncols: int):
  ncols = max(1, min(ncols, n))
  nrows = int(math.ceil(n / ncols))
  axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
  for ax in axes[n:]:
    ax.set_visible(False)
  return axes[:n]


def _slug(s: str) -> str:
  return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_")


def _colors(keys: list[str]) -> dict[str, Any]:
  import matplotlib

  cmap = matplotlib.colormaps["tab10"]
  return {k: cmap(i % 10) for i, k in enumerate(keys)}


def _nan(v) -> float:
  return math.nan if v is None else float(v)


def survival_figures(summary: dict[str, Any], rdir: Path) -> list[Path]:
  """One PNG per swept factor (module docstring); [] without a sweep."""
  keys = [c["key"] for c in summary["controllers"]]
  labels = {c["key"]: c["label"] for c in summary["controllers"]}
  color = _colors(keys)
  paths = []
  for f in dict.fromkeys(s["factor"] for s in summary["survival"]):
    series = [s for s in summary["survival"] if s["factor"] == f]
    groups: dict[str, list] = {}
    for s in series:
      fixed = "" if not s["fixed"] else " " + json.dumps(s["fixed"], sort_keys=True)
      groups.setdefault(f"{s['scenario']} {s['sensing']}{fixed}", []).append(s)
    fig = _figure(min(16, 6.5 * min(2, len(groups))), 4.2 * math.ceil(len(groups) / 2))
    axes = _grid(fig, len(groups), 2)
    for ax, (title, members) in zip(axes, groups.items()):
      for i, s in enumerate(members):
        v = np.array([_nan(p["value"]) for p in s["points"]])
        p = np.array([_nan(p["p"]) for p in s["points"]])
        lo = np.array([_nan(p["lo"]) for p in s["points"]])
        hi = np.array([_nan(p["hi"]) for p in s["points"]])
        n = [p["n"] for p in s["points"]]
        c = color[s["controller"]]
        # each its marker, the first drawn widest: equal curves stay visible
        ax.plot(
          v,
          p,
          ls="-",
          marker=_MARKERS[i % len(_MARKERS)],
          color=c,
          lw=max(1.0, 3.2 - 0.6 * i),
          ms=max(3.0, 8.0 - 1.5 * i),
          label=f"{labels.get(s['controller'], s['controller'])} (n={min(n)}..{max(n)})",
        )
        ax.fill_between(v, lo, hi, color=c, alpha=0.15, lw=0)
      ax.set_ylim(-0.03, 1.03)
      ax.set_xlabel(_axis_label(f))
      ax.set_ylabel("fall probability (95 % Wilson)")
      ax.set_title(title, fontsize=9)
      ax.grid(True, lw=0.3)
      ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"{summary['campaign']['name']}: falls vs {f}", fontsize=10)
    path = rdir / f"survival_{_slug(f)}.png"
    save_figure(fig, path)
    paths.append(path)
  return paths


_STATE_UNITS = {
  "theta": "rad",
  "psi": "rad",
  "dtheta": "rad/s",
  "dpsi": "rad/s",
  "phi": "rad",
  "dphi": "rad/s",
}
_SIGNAL_UNITS = {"theta": "rad", "position": "m", "phi": "rad"}
_EVENT_UNITS = {"push.force": "N", "voltage.offset": "V"}


def factor_unit(factor: str) -> str:
  """The unit of a factor (:mod:`.factors` targets); robot fields from
  :class:`~twsbr_mj.robot.params.RobotParams`' own declarations; "" if unknown."""
  import dataclasses

  from twsbr_mj.robot.params import RobotParams

  parts = factor.split(".")
  if parts[0] == "robot" and len(parts) == 2:
    units = {f.name: f.metadata.get("unit", "") for f in dataclasses.fields(RobotParams)}
    return units.get(parts[1], "")
  if parts[0] == "initial" and len(parts) == 2:
    return _STATE_UNITS.get(parts[1], "")
  if parts[0] == "reference" and len(parts) == 3:
    return _SIGNAL_UNITS.get(parts[1], "") if parts[2] == "amplitude" else "s"
  if len(parts) == 2 and parts[1] in ("start", "duration"):
    return "s"
  return _EVENT_UNITS.get(factor, "")


def _axis_label(factor: str) -> str:
  unit = factor_unit(factor)
  return f"{factor} [{unit}]" if unit and unit != "-" else factor


def sensitivity_figures(summary: dict[str, Any], rdir: Path) -> list[Path]:
  """One PNG per cell with sampled factors (module docstring): one panel per
  factor, the fall rate by bin (95 % Wilson bars) when the cell has falls,
  else the median max|psi| by bin."""
  from matplotlib.ticker import MaxNLocator

  keys = [c["key"] for c in summary["controllers"]]
  labels = {c["key"]: c["label"] for c in summary["controllers"]}
  color = _colors(keys)
  paths = []
  cells = list(dict.fromkeys(s["cell"] for s in summary["sensitivity"]))
  for cell in cells:
    items = [s for s in summary["sensitivity"] if s["cell"] == cell]
    factors = list(dict.fromkeys(s["factor"] for s in items))
    falls = any(b["falls"] for s in items for b in s["bins"])
    # a plain layout (constrained layout costs more than the drawing here)
    fig = _figure(max(5.0, 2.7 * len(factors)), 3.4, layout=None)
    axes = fig.subplots(1, len(factors), squeeze=False, sharey=True)[0]
    fig.subplots_adjust(
      left=0.28 / max(1, len(factors)) + 0.02, right=0.99, bottom=0.3, top=0.84, wspace=0.08
    )
    for j, (ax, f) in enumerate(zip(axes, factors)):
      ks = [s for s in items if s["factor"] == f]
      edges = sorted({x["lo"] for s in ks for x in s["bins"]} | {x["hi"] for s in ks for x in s["bins"]})
      span = max(edges[-1] - edges[0], 1e-12) if edges else 1.0
      for i, s in enumerate(ks):
        b = s["bins"]
        if not b:
          continue
        mid = np.array([(x["lo"] + x["hi"]) / 2 for x in b])
        mid = mid + (i - (len(ks) - 1) / 2) * 0.015 * span  # offset: bars side by side
        c = color[s["controller"]]
        lab = labels.get(s["controller"], s["controller"]) if j == 0 else None
        if falls:
          p = np.array([_nan(x["p"]) for x in b])
          err = np.array(
            [[_nan(x["p"]) - _nan(x["p_lo"]) for x in b], [_nan(x["p_hi"]) - _nan(x["p"]) for x in b]]
          )
          ax.errorbar(mid, p, yerr=err, fmt="o-", color=c, lw=1.0, ms=3, capsize=2, label=lab)
        else:
          ax.plot(mid, [_nan(x["metric_p50"]) for x in b], "o-", color=c, lw=1.0, ms=3, label=lab)
      for e in edges:
        ax.axvline(e, color="0.85", lw=0.6, zorder=0)
      ax.grid(True, lw=0.3, axis="y")
      ax.xaxis.set_major_locator(MaxNLocator(3))
      ax.set_xlabel(_axis_label(f), fontsize=8)
      ax.tick_params(labelsize=7)
    if falls:
      axes[0].set_ylim(-0.03, 1.03)
    axes[0].set_ylabel("fall rate (95 % Wilson)" if falls else "median max|psi| [rad]", fontsize=8)
    fig.legend(loc="lower center", ncol=min(4, len(keys)), fontsize=7, frameon=False)
    fig.suptitle(
      f"{summary['campaign']['name']}: sensitivity, cell {cell}: "
      f"{items[0]['cell_label']} (equal-count bins; outcomes only)",
      fontsize=9,
    )
    path = rdir / f"sensitivity_cell{cell}.png"
    save_figure(fig, path)
    paths.append(path)
  return paths


def psi_distribution_figure(summary: dict[str, Any], table, rdir: Path) -> Path | None:
  """max|psi| per controller and cell (module docstring); None without outcomes."""
  import pyarrow as pa
  import pyarrow.compute as pc

  keys = [c["key"] for c in summary["controllers"]]
  color = _colors(keys)
  outcome = pc.is_in(table.column("status"), value_set=pa.array(["completed", "fell"]))
  t = table.filter(outcome).select(["cell", "controller", "max_abs_psi", "psi_bound"])
  if t.num_rows == 0:
    return None
  cell_a = t.column("cell").to_numpy()
  ctrl_a = np.array(t.column("controller").to_pylist(), dtype=object)
  psi_a = t.column("max_abs_psi").to_numpy(zero_copy_only=False).astype(float)
  bound_a = t.column("psi_bound").to_numpy(zero_copy_only=False).astype(float)
  cells = summary["cells"]
  shown = cells[:MAX_PANELS]
  fig = _figure(min(18, 4.8 * min(3, len(shown))), 3.8 * math.ceil(len(shown) / 3))
  axes = _grid(fig, len(shown), 3)
  for ax, cell in zip(axes, shown):
    data, pos, cols, present = [], [], [], []
    for i, k in enumerate(keys):
      sel = (cell_a == cell["cell"]) & (ctrl_a == k) & np.isfinite(psi_a)
      if not sel.any():
        continue
      data.append(psi_a[sel])
      pos.append(i)
      cols.append(color[k])
      present.append(k)
      b = bound_a[sel]
      if np.isfinite(b).any():
        bb = float(b[np.isfinite(b)][0])
        ax.hlines(
          bb,
          i - 0.4,
          i + 0.4,
          colors="r",
          linestyles=":",
          lw=1.2,
          label="psi bound" if "psi bound" not in ax.get_legend_handles_labels()[1] else None,
        )
    if data:
      bp = ax.boxplot(
        data,
        positions=pos,
        widths=0.6,
        showfliers=False,
        patch_artist=True,
        medianprops={"color": "k", "lw": 1.2},
      )
      for patch, c in zip(bp["boxes"], cols):
        patch.set_facecolor(c)
        patch.set_alpha(0.35)
      rng = np.random.default_rng(0)  # fixed jitter: the same figure every time
      for x, d, c in zip(pos, data, cols):
        ax.plot(x + rng.uniform(-0.15, 0.15, d.size), d, ".", color=c, ms=3, alpha=0.7)
    ax.set_xticks(pos, present, rotation=20, fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("max|psi| [rad]")
    ax.set_title(cell["label"], fontsize=9)
    ax.grid(True, lw=0.3, axis="y")
    if ax.get_legend_handles_labels()[1]:
      ax.legend(fontsize=7, loc="best")
  more = "" if len(shown) == len(cells) else f" (first {len(shown)} of {len(cells)} cells)"
  fig.suptitle(
    f"{summary['campaign']['name']}: max|psi| per episode (completed + fell; 1 rad = fell){more}", fontsize=10
  )
  path = rdir / "max_abs_psi.png"
  save_figure(fig, path)
  return path


def write_figures(summary: dict[str, Any], table, rdir: Path) -> list[Path]:
  """Every figure of the report into ``rdir``; returns the paths written."""
  rdir = Path(rdir)
  rdir.mkdir(parents=True, exist_ok=True)
  paths = survival_figures(summary, rdir) + sensitivity_figures(summary, rdir)
  p = psi_distribution_figure(summary, table, rdir)
  return paths + ([p] if p is not None else [])
