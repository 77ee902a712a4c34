"""The common settling window: first entry into the 2 % band on the same window for every controller.

Reference: a first-order response y = r (1 - exp(-t / tau)) enters the 2 %
band at tau ln 50 (closed form), whatever a controller's preview lead.
"""

import math

import numpy as np
import pytest

from twsbr_mj.sim import metrics

DT = 0.001


def _first_order(tau=0.5, leave_at=None):
  t = np.arange(0.0, 10.0, DT)
  r = np.where((t >= 1.0) & (t < 6.0), 1.0, 0.0)
  y = np.zeros_like(t)
  up = (t >= 1.0) & (t < 6.0)
  y[up] = 1.0 - np.exp(-(t[up] - 1.0) / tau)
  down = t >= 6.0
  y[down] = np.exp(-(t[down] - 6.0) / tau) * (1.0 - math.exp(-5.0 / tau))
  if leave_at is not None:
    y = np.where((t >= leave_at) & (t < leave_at + 0.2), y - 0.1, y)
  return t, y, r


def test_the_entry_time_is_the_closed_form_on_every_edge():
  tau = 0.5
  t, y, r = _first_order(tau)
  e1, e2 = metrics.band_entries(t, y, r)
  assert e1["entry_s"] == pytest.approx(tau * math.log(50), abs=2 * DT)
  assert e2["entry_s"] == pytest.approx(tau * math.log(50), abs=2 * DT)
  assert not e1["leaves"] and not e2["leaves"]
  # the lead-shortened window of edge_responses reads "never" if the lead cuts the approach
  # short; the common window does not depend on any lead
  lead = 5.0 - tau * math.log(50) + 0.5
  assert metrics.edge_responses(t, y, r, lead=lead)[0]["settling_s"] == float("inf")


def test_leaving_the_band_before_the_next_edge_is_reported():
  t, y, r = _first_order(leave_at=4.0)
  e1, e2 = metrics.band_entries(t, y, r)
  assert e1["leaves"] and not e2["leaves"]
  assert e1["entry_s"] == pytest.approx(0.5 * math.log(50), abs=2 * DT)


def test_the_position_figures_carry_the_common_window():
  t, y, r = _first_order()
  m = metrics.position_figures(t, y, r, wheel_radius=0.04)
  assert m["entry2_edge1_s"] == pytest.approx(0.5 * math.log(50), abs=2 * DT)
  assert m["left_band_edge1"] is False and m["left_band_edge2"] is False
  never = metrics.band_entries(t, np.zeros_like(t), r)
  assert never[0]["entry_s"] == float("inf")
