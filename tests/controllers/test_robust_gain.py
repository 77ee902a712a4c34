"""The robust gain and the tube MPC: stable on every corner of the +-20 % box.

The references are independent of the design code: the corners are built
here, each discretised by scipy's matrix exponential of the continuous model
(not analytic.discretize), and the closed loops' eigenvalues computed on the
full six-state model with the full (2, 6) gain.
"""

import itertools

import numpy as np
import pytest
from scipy import linalg

from twsbr_mj.controllers import linear_law, robust_gain
from twsbr_mj.controllers.base import DesignError
from twsbr_mj.controllers.lqr import design_lqr
from twsbr_mj.controllers.tube import TubeController
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

TS = 0.1
NAMES = ("M", "H", "R_m", "K_t", "R", "m")


def corners(spread=0.2):
  base = RobotParams()
  for signs in itertools.product((-1, 1), repeat=len(NAMES)):
    yield base.replace(**{n: getattr(base, n) * (1 + s * spread) for n, s in zip(NAMES, signs)})


def zoh_expm(params, Ts=TS):
  A, B, _ = analytic.linearize(params)
  M = np.zeros((8, 8))
  M[:6, :6], M[:6, 6:] = A, B
  E = linalg.expm(M * Ts)
  return E[:6, :6], E[:6, 6:]


def rho(M):
  return float(np.abs(np.linalg.eigvals(M)).max())


@pytest.fixture(scope="module")
def gain():
  return robust_gain.design_robust_gain(RobotParams())


def test_the_robust_gain_is_stable_on_all_64_corners_and_dlqr_is_not(gain):
  K_dlqr = design_lqr(RobotParams(), Ts=TS).K
  rob, lqr = [], []
  for p in corners():
    Ad, Bd = zoh_expm(p)
    rob.append(rho(Ad - Bd @ gain.K))
    lqr.append(rho(Ad - Bd @ K_dlqr))
  assert len(rob) == 64
  assert max(rob) < 1, max(rob)
  assert max(rob) <= gain.worst_rho + 1e-9  # the corners are part of the design set
  assert max(lqr) > 1  # the box holds robots the nominal design does not stabilise


def test_the_yaw_loop_is_dlqrs_and_both_rows_share_the_sagittal_gain(gain):
  K_dlqr = design_lqr(RobotParams(), Ts=TS).K
  np.testing.assert_array_equal(gain.K[:, 4:], K_dlqr[:, 4:])
  np.testing.assert_array_equal(gain.K[0, :4], gain.K[1, :4])
  assert gain.nominal_rho < gain.worst_rho < 1


def test_the_design_is_seeded_and_cached(gain):
  again = robust_gain.design_robust_gain(RobotParams())
  assert again is gain  # the cache
  s = robust_gain.RobustGainSettings(n_random=5, seed=1, maxiter=50)
  a = robust_gain.box_robots(RobotParams(), s)
  b = robust_gain.box_robots(RobotParams(), s)
  c = robust_gain.box_robots(RobotParams(), robust_gain.RobustGainSettings(n_random=5, seed=2, maxiter=50))
  assert len(a) == 64 + 5 and a == b and a[64:] != c[64:] and a[:64] == c[:64]


@pytest.mark.parametrize(
  "options, field",
  [
    ({"box": {"Q": 0.2}}, "unknown robot parameter 'Q'"),
    ({"box": {"M": 1.5}}, "box['M']"),
    ({"n_random": -1}, "n_random"),
    ({"seed": -3}, "seed"),
  ],
)
def test_bad_design_options_are_one_line_errors_naming_the_field(options, field):
  with pytest.raises(DesignError, match=field.replace("[", r"\[").replace("]", r"\]")):
    robust_gain.RobustGainSettings(**options)


def test_the_tube_law_is_stable_on_all_64_corners(gain):
  tube = TubeController(RobotParams())
  np.testing.assert_array_equal(tube.K, gain.K)
  # the planner runs on the nominal model whatever the robot: its loop alone
  planner_rho = linear_law.spectral_radius(tube.planner, RobotParams())
  assert planner_rho < 1
  for p in corners():
    Ad, Bd = zoh_expm(p)
    r = linear_law.spectral_radius(tube, p)
    # block triangular in (z, x - z): the planner's loop and A - B K_rob (a second formulation)
    assert r == pytest.approx(max(planner_rho, rho(Ad - Bd @ gain.K)), abs=1e-6)
    assert r < 1


def test_the_robust_feedback_controller_applies_the_gain(gain):
  from twsbr_mj.controllers import catalog

  c = catalog.build("robust", RobotParams(), {"u_limit": 5.0})
  x = np.array([0.3, 0.01, -0.2, 0.05, 0.1, 0.0])
  ref = np.array([[0.5, 0.0, 0.2]])
  u, info = c(0.0, x, ref)
  expect = np.clip(-gain.K @ (x - np.array([0.5, 0, 0, 0, 0.2, 0])), -5, 5)
  np.testing.assert_allclose(u, expect, rtol=0, atol=1e-12)
  assert linear_law.spectral_radius(c, RobotParams()) == pytest.approx(gain.nominal_rho, abs=1e-9)
