"""The integrators' form of the analytic model (robot.analytic_rhs) equals its
reference form (robot.analytic.dynamics_with_position, itself checked against
an independent sympy derivation in test_analytic.py) to rounding, on random
states, inputs and pushes of several robots, and is what the analytic plant
integrates."""

from __future__ import annotations

import numpy as np
import pytest

from twsbr_mj.robot import analytic, analytic_rhs
from twsbr_mj.robot.params import RobotParams

ROBOTS = [
  RobotParams(),
  RobotParams().replace(M=0.9, H=0.2, R_m=5.0),
  RobotParams().replace(J_m=1e-3, n=3.0),  # rotors much heavier than the body
]


@pytest.mark.parametrize("params", ROBOTS)
def test_equals_the_reference_form_to_rounding(params):
  f = analytic_rhs.extended_rhs(params)
  rng = np.random.default_rng(5)
  for i in range(500):
    z = rng.normal(size=8) * np.array([3, 1.5, 10, 10, 3, 10, 1, 1])
    u = rng.normal(size=2) * 6
    q_ext = rng.normal(size=3) if i % 2 else None
    ref = analytic.dynamics_with_position(params, z, u, q_ext)
    got = f(z, u, q_ext)
    scale = np.abs(ref) + np.max(np.abs(ref)) * 1e-3
    assert np.all(np.abs(got - ref) <= 1e-12 * scale), (i, got - ref)


def test_a_non_finite_state_gives_the_reference_forms_nan():
  p = RobotParams()
  f = analytic_rhs.extended_rhs(p)
  for bad in (np.nan, np.inf):
    z = np.zeros(8)
    z[1] = bad
    with np.errstate(invalid="ignore"):  # the reference's np.cos(inf)
      ref = analytic.dynamics_with_position(p, z, np.zeros(2))
      got = f(z, np.zeros(2))
    assert np.array_equal(got, ref, equal_nan=True)


def test_the_analytic_plant_integrates_it(monkeypatch):
  from twsbr_mj.sim.plants import AnalyticPlant

  calls = []
  real = analytic_rhs.extended_rhs

  def counting(p):
    g = real(p)

    def h(*a):
      calls.append(1)
      return g(*a)

    return h

  monkeypatch.setattr(analytic_rhs, "extended_rhs", counting)
  plant = AnalyticPlant(RobotParams(), 0.002)
  plant.reset(np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0]))
  plant.advance(np.zeros((10, 2)), None)
  assert len(calls) > 10
