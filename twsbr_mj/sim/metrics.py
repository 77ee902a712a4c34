"""Every figure a results table shows, computed in one place from a run record.

:func:`record_metrics` is the one entry point: it reads the record's columns
and its metric options (:class:`twsbr_mj.sim.record.MetricOptions`), so ``twsbr
run``, ``bench``, ``report`` and ``validate`` give the same figures for the
same run. :func:`episode_metrics` is the array-level computation under it.
"""

from __future__ import annotations

import numpy as np

from twsbr_mj.controllers.base import ControlStatus

SETTLING_BAND = 0.05  # settled once |y - r| stays within 5% of the reference change
# the per-edge position figures' band: settled (2 %) once |x - x_r| stays within 2% of the change
EDGE_SETTLING_BAND = 0.02


def _edges(r: np.ndarray) -> np.ndarray:
  return np.flatnonzero(np.abs(np.diff(r)) > 1e-12) + 1


def _windows(t: np.ndarray, r: np.ndarray, lead: float):
  """(a, b) row ranges [a, b): from each change of r to the next (or the end),
  ending ``lead`` [s] before the next change (see :func:`step_response`)."""
  edges = _edges(r)
  bounds = np.concatenate([edges, [t.size]])
  for a, b in zip(bounds[:-1], bounds[1:]):
    if lead > 0 and b < t.size:
      b = max(a + 1, int(np.searchsorted(t, t[b] - lead - 1e-12)))
    yield int(a), int(b)


def _overshoot_settling(t, y, r, a: int, b: int, band: float) -> tuple[float, float]:
  """Overshoot [% of the change] and settling time [s] of one window [a, b)."""
  step = r[a] - r[a - 1]
  e = (y[a:b] - r[a]) * np.sign(step)
  over = 100.0 * max(0.0, float(e.max())) / float(abs(step))
  outside = np.flatnonzero(np.abs(y[a:b] - r[a]) > band * abs(step))
  if outside.size == 0:
    ts = 0.0
  elif outside[-1] == b - a - 1:
    ts = float("inf")
  else:
    ts = float(t[a + outside[-1] + 1] - t[a])
  return over, ts


def step_response(t: np.ndarray, y: np.ndarray, r: np.ndarray, *, lead: float = 0.0) -> tuple[float, float]:
  """(overshoot %, settling time s) over all reference changes of one output.

  For each change of r, from its instant to the next change: overshoot is the
  largest excursion beyond the new reference in the direction of the change,
  in % of the change; settling time the time until |y - r| stays within
  SETTLING_BAND of the change. The worst over all changes is returned;
  (nan, nan) if r never changes; settling is inf if it never settles.
  ``lead`` [s]: a controller that previews the reference reacts to the next
  change that long before it; each window then ends ``lead`` before the next
  change (not before the end of the run).
  """
  if _edges(r).size == 0:
    return float("nan"), float("nan")
  over, settle = 0.0, 0.0
  for a, b in _windows(t, r, lead):
    ov, ts = _overshoot_settling(t, y, r, a, b, SETTLING_BAND)
    over, settle = max(over, ov), max(settle, ts)
  return over, settle


def edge_responses(
  t: np.ndarray, y: np.ndarray, r: np.ndarray, *, lead: float = 0.0, band: float = EDGE_SETTLING_BAND
) -> list[dict]:
  """Overshoot and settling of one output after *each* change of its reference.

  Windows as in :func:`step_response` (from the change to ``lead`` [s] before
  the next one, or to the end of the data). Per change, in time order:
  {"t": instant [s], "step": r after - r before, "overshoot_pct": largest
  excursion beyond the new reference in the direction of the change [% of
  |step|], "settling_s": time from the change until |y - r| stays within
  ``band`` * |step| [s] (0 if always inside, inf if not inside at the end of
  the window)}. Empty if r never changes.
  """
  out = []
  for a, b in _windows(t, r, lead):
    ov, ts = _overshoot_settling(t, y, r, a, b, band)
    out.append({"t": float(t[a]), "step": float(r[a] - r[a - 1]), "overshoot_pct": ov, "settling_s": ts})
  return out


def band_entries(
  t: np.ndarray, y: np.ndarray, r: np.ndarray, *, band: float = EDGE_SETTLING_BAND
) -> list[dict]:
  """Every controller on one common window per change of r: from the change to the next
  change (or the end of the data), whatever the controller's preview.

  Per change, in time order: {"t": instant [s], "entry_s": time from the change until
  |y - r| first comes within ``band`` * |step| [s] (inf if never), "leaves": True if it is
  outside the band again at some row after that entry and before the next change}.
  Empty if r never changes. Unlike :func:`edge_responses` (whose windows end a preview
  lead early, so controllers of different previews get different windows) the windows
  are the same for every controller.
  """
  out = []
  for a, b in _windows(t, r, 0.0):
    step = r[a] - r[a - 1]
    inside = np.abs(y[a:b] - r[a]) <= band * abs(step)
    first = int(np.argmax(inside)) if inside.any() else -1
    if first < 0:
      out.append({"t": float(t[a]), "entry_s": float("inf"), "leaves": False})
      continue
    out.append(
      {"t": float(t[a]), "entry_s": float(t[a + first] - t[a]), "leaves": bool(not inside[first:].all())}
    )
  return out


def episode_metrics(
  *,
  status: str,
  end_time: float,
  t: np.ndarray,
  x: np.ndarray,
  u: np.ndarray,
  r: np.ndarray,
  ctrl_status: np.ndarray,
  compute_time: np.ndarray,
  u_limit: float | None = None,
  xc: np.ndarray | None = None,
  u_cmd: np.ndarray | None = None,
  lead: float = 0.0,
  wheel_radius: float | None = None,
) -> dict:
  """The metrics of one episode as a flat dict of floats/ints/str.

  Args: physics-rate t (n,), x (n, 6), u (n, 2), r (n, 3); control-rate
  ctrl_status (k,), compute_time (k,) [s]; u_limit [V] for the fraction of
  time at the limit (None: not reported); optional control-rate xc (k, 6)
  for max |psi| at the control instants and u_cmd (k, 2) for the largest
  commanded input (before offsets and the supply limit); lead [s] see
  :func:`step_response`; wheel_radius R [m] adds the position figures
  (position = R theta): the final error ``final_pos_error_m`` = R (theta -
  theta_r) at the last row [m], and for the i-th change of the position
  reference (i = 1, 2, ...; ``pos_edges`` of them, :func:`edge_responses`)
  ``overshoot_pos_edge{i}_pct`` and ``settling2_pos_edge{i}_s`` (2 % band),
  with the worst settling over the changes as ``settling2_pos_s`` (nan if
  the reference never changes); and on the window common to every controller
  (:func:`band_entries`, from each change to the next) ``entry2_edge{i}_s``, the
  first entry into the 2 % band [s], and ``left_band_edge{i}``, whether it leaves
  the band again before the next change.
  """
  out: dict = {"status": status, "end_time": float(end_time)}
  out["max_abs_psi"] = float(np.max(np.abs(x[:, 1]))) if x.size else float("nan")
  out["max_abs_u"] = float(np.max(np.abs(u))) if u.size else float("nan")
  if xc is not None:
    out["max_abs_psi_ctrl"] = float(np.max(np.abs(xc[:, 1]))) if xc.size else float("nan")
  if u_cmd is not None:
    out["max_abs_u_cmd"] = float(np.max(np.abs(u_cmd))) if u_cmd.size else float("nan")
  if u_limit is not None and u.size:
    out["frac_at_limit"] = float(np.mean(np.any(np.abs(u) >= u_limit * (1 - 1e-6), axis=1)))
  for name, col, rcol in (("theta", 0, 0), ("phi", 4, 2)):
    e = x[:, col] - r[:, rcol]
    with np.errstate(over="ignore"):  # an error past 1e154 squares to inf: rms inf, no warning
      out[f"rms_{name}"] = float(np.sqrt(np.mean(e**2))) if e.size else float("nan")
    ov, ts = step_response(t, x[:, col], r[:, rcol], lead=lead)
    out[f"overshoot_{name}_pct"] = ov
    out[f"settling_{name}_s"] = ts
  if wheel_radius is not None:
    out.update(position_figures(t, x[:, 0], r[:, 0], wheel_radius=wheel_radius, lead=lead))
  out["solver_failures"] = int(np.sum(ctrl_status == int(ControlStatus.FAILED)))
  out["solver_inaccurate"] = int(np.sum(ctrl_status == int(ControlStatus.INACCURATE)))
  if compute_time.size:
    out["compute_median_us"] = float(np.median(compute_time) * 1e6)
    out["compute_p99_us"] = float(np.percentile(compute_time, 99) * 1e6)
  else:
    out["compute_median_us"] = out["compute_p99_us"] = float("nan")
  return out


def position_figures(
  t: np.ndarray, theta: np.ndarray, theta_r: np.ndarray, *, wheel_radius: float, lead: float = 0.0
) -> dict:
  """The position figures of :func:`episode_metrics` from theta (n,) and its
  reference (n,) [rad] at times t (n,) [s]; wheel_radius [m]."""
  out: dict = {
    "final_pos_error_m": (float(wheel_radius * (theta[-1] - theta_r[-1])) if theta.size else float("nan"))
  }
  edges = edge_responses(t, theta, theta_r, lead=lead) if theta.size else []
  out["pos_edges"] = len(edges)
  for i, e in enumerate(edges, start=1):
    out[f"overshoot_pos_edge{i}_pct"] = e["overshoot_pct"]
    out[f"settling2_pos_edge{i}_s"] = e["settling_s"]
  out["settling2_pos_s"] = max((e["settling_s"] for e in edges), default=float("nan"))
  # the common window (band_entries): first entry into the 2 % band, and whether it leaves it
  for i, e in enumerate(band_entries(t, theta, theta_r) if theta.size else [], start=1):
    out[f"entry2_edge{i}_s"] = e["entry_s"]
    out[f"left_band_edge{i}"] = e["leaves"]
  return out


def record_metrics(rec) -> dict:
  """The metrics of a :class:`twsbr_mj.sim.record.RunRecord`, with its settings'
  metric options; adds what describes the run as a whole: the message, the
  preview lead used [s], when it fell (None if it did not), whether the
  controller asked for more than the supply, and the number of periods."""
  s = rec.settings
  m = episode_metrics(
    status=rec.status.value,
    end_time=rec.end_time,
    t=rec.t,
    x=rec.x,
    u=rec.u,
    r=rec.r,
    ctrl_status=rec.ctrl_status,
    compute_time=rec.compute_time,
    u_limit=s.metrics.u_limit,
    xc=rec.xc,
    u_cmd=rec.u_cmd,
    lead=s.metrics.lead,
    wheel_radius=s.wheel_radius,
  )
  m["message"] = rec.message
  m["preview_s"] = s.metrics.lead
  m["fell_at"] = rec.end_time if rec.fell else None
  cmd = m.get("max_abs_u_cmd", float("nan"))
  m["supply_saturated"] = bool(np.isfinite(cmd) and cmd > s.v_supply)
  m["periods"] = int(rec.n_ctrl)
  return m
