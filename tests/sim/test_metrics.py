"""Per-edge position figures (overshoot, 2 % settling, final error) against hand-computed signals."""

from __future__ import annotations

import numpy as np
import pytest

from twsbr_mj.sim import metrics

DT = 0.001


def _signal():
  """r: 0 -> 1 at t = 1, 1 -> 0 at t = 6. y: up to 1.2 at 1.5, linearly back to 1 at 2.5;
  down to -0.1 at 6.5, linearly back to 0 at 7.5, then 0.003 (a final offset)."""
  t = np.round(np.arange(0.0, 10.0, DT), 9)
  r = np.where((t >= 1) & (t < 6), 1.0, 0.0)
  y = np.zeros_like(t)
  y = np.where((t >= 1) & (t < 1.5), 1.2 * (t - 1) / 0.5, y)
  y = np.where((t >= 1.5) & (t < 2.5), 1.2 - 0.2 * (t - 1.5), y)
  y = np.where((t >= 2.5) & (t < 6), 1.0, y)
  y = np.where((t >= 6) & (t < 6.5), 1.0 - 1.1 * (t - 6) / 0.5, y)
  y = np.where((t >= 6.5) & (t < 7.5), -0.1 + 0.1 * (t - 6.5), y)
  y = np.where(t >= 7.5, 0.003, y)
  return t, y, r


def test_edge_responses_by_hand():
  t, y, r = _signal()
  e1, e2 = metrics.edge_responses(t, y, r)
  assert (e1["t"], e1["step"], e2["t"], e2["step"]) == (1.0, 1.0, 6.0, -1.0)
  assert e1["overshoot_pct"] == pytest.approx(20.0, abs=0.01)
  assert e2["overshoot_pct"] == pytest.approx(10.0, abs=0.01)
  # 2 % band: 1.2 - 0.2 (t - 1.5) <= 1.02 from t = 2.4; -0.1 + 0.1 (t - 6.5) >= -0.02 from 7.3
  assert e1["settling_s"] == pytest.approx(1.4, abs=2 * DT)
  assert e2["settling_s"] == pytest.approx(1.3, abs=2 * DT)
  # a wider band settles earlier: 5 % from 2.25 and 7.0
  w1, w2 = metrics.edge_responses(t, y, r, band=0.05)
  assert (w1["settling_s"], w2["settling_s"]) == pytest.approx((1.25, 1.0), abs=2 * DT)


def test_existing_worst_case_figures_are_unchanged():
  """step_response (5 % band, worst over the edges) as before the per-edge figures."""
  t, y, r = _signal()
  ov, ts = metrics.step_response(t, y, r)
  assert ov == pytest.approx(20.0, abs=0.01) and ts == pytest.approx(1.25, abs=2 * DT)


def test_position_figures_in_episode_metrics():
  t, y, r = _signal()
  n = t.size
  x = np.zeros((n, 6))
  x[:, 0] = y / 0.04  # theta of a 4 cm wheel
  rr = np.zeros((n, 3))
  rr[:, 0] = r / 0.04
  common = dict(
    status="completed",
    end_time=float(t[-1]),
    t=t,
    x=x,
    u=np.zeros((n, 2)),
    r=rr,
    ctrl_status=np.zeros(10, dtype=int),
    compute_time=np.zeros(10),
  )
  m = metrics.episode_metrics(**common, wheel_radius=0.04)
  assert m["final_pos_error_m"] == pytest.approx(0.003, abs=1e-12)
  assert m["pos_edges"] == 2
  assert m["overshoot_pos_edge1_pct"] == pytest.approx(20.0, abs=0.01)
  assert m["overshoot_pos_edge2_pct"] == pytest.approx(10.0, abs=0.01)
  assert m["settling2_pos_edge1_s"] == pytest.approx(1.4, abs=2 * DT)
  assert m["settling2_pos_edge2_s"] == pytest.approx(1.3, abs=2 * DT)
  assert m["settling2_pos_s"] == m["settling2_pos_edge1_s"]
  # plain floats and ints, as a log's JSON metrics read back
  assert all(type(v) is float for k, v in m.items() if "pos" in k and k != "pos_edges")
  assert type(m["pos_edges"]) is int
  # without the wheel radius: the figures that were there before, and only those
  old = metrics.episode_metrics(**common)
  assert not any("pos" in k for k in old)
  for k, v in old.items():
    assert m[k] == v or (np.isnan(v) and np.isnan(m[k])), k


def test_never_settled_edge_is_inf_and_lead_ends_the_window_early():
  t, y, r = _signal()
  y = np.where(t >= 7.5, 0.05, y)  # ends outside the 2 % band
  e1, e2 = metrics.edge_responses(t, y, r)
  assert e2["settling_s"] == float("inf") and np.isfinite(e1["settling_s"])
  # a previewing controller leaves 1 early: with lead 1 s the first window ends at 5 s
  y2 = np.where((t >= 5.2) & (t < 6), 0.5, _signal()[1])
  assert metrics.edge_responses(t, y2, r)[0]["settling_s"] == float("inf")
  assert metrics.edge_responses(t, y2, r, lead=1.0)[0]["settling_s"] == pytest.approx(1.4, abs=2 * DT)


def test_no_edge():
  t = np.arange(0, 1, 0.01)
  m = metrics.position_figures(t, np.full(t.size, 0.5), np.zeros(t.size), wheel_radius=0.04)
  assert m["pos_edges"] == 0 and np.isnan(m["settling2_pos_s"])
  assert m["final_pos_error_m"] == pytest.approx(0.02)
