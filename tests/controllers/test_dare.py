"""The Riccati entry points of twsbr_mj.controllers.dare (dlqr, lqr, dlqe) and the
zero-order hold of twsbr_mj.robot.analytic against python-control, the library they
replace: the same floats on the robot's models and on random systems."""

from __future__ import annotations

import dataclasses

import control
import numpy as np
import pytest

from twsbr_mj.controllers import dare, lqr
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams


def _robots():
  p = RobotParams()
  return {"nominal": p, "heavy, tall": dataclasses.replace(p, M=1.3 * p.M, H=1.2 * p.H)}


def _random_system(rng, n, m):
  A = rng.normal(size=(n, n)) / np.sqrt(n)
  B = rng.normal(size=(n, m))
  L = rng.normal(size=(n, n))
  Q = L @ L.T + 1e-3 * np.eye(n)
  Lr = rng.normal(size=(m, m))
  R = Lr @ Lr.T + 0.1 * np.eye(m)
  return A, B, (Q + Q.T) / 2, (R + R.T) / 2


def _same(ours, theirs):
  for a, b in zip(ours, theirs):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("name", ["nominal", "heavy, tall"])
@pytest.mark.parametrize("Ts", [0.1, 0.01, 1e-3])
def test_zoh_is_python_controls_c2d(name, Ts):
  p = _robots()[name]
  A, B, C = analytic.linearize(p)
  sysd = control.c2d(control.ss(A, B, C, np.zeros((3, 2))), Ts, method="zoh")
  Ad, Bd, Cd = analytic.discretize(p, Ts)
  np.testing.assert_array_equal(Ad, sysd.A)
  np.testing.assert_array_equal(Bd, sysd.B)
  np.testing.assert_array_equal(Cd, sysd.C)


@pytest.mark.parametrize("weights", ["paper", "bryson"])
@pytest.mark.parametrize("name", ["nominal", "heavy, tall"])
def test_robot_designs_are_python_controls_dlqr_and_lqr(name, weights):
  p = _robots()[name]
  Q, R = lqr.design_weights(weights)
  Ad, Bd, _ = analytic.discretize(p, 0.1)
  _same(dare.dlqr(Ad, Bd, Q, R), control.dlqr(Ad, Bd, Q, R))
  A, B, _ = analytic.linearize(p)
  _same(dare.lqr(A, B, Q, R), control.lqr(A, B, Q, R))
  d = lqr.design_lqr(p, weights=weights)
  K, S, E = control.dlqr(Ad, Bd, Q, R)
  np.testing.assert_allclose(d.K, K, rtol=1e-13, atol=1e-13)
  np.testing.assert_allclose(np.sort_complex(d.E), np.sort_complex(E), rtol=1e-12, atol=1e-14)


def test_random_systems_match_python_control():
  rng = np.random.default_rng(3)
  for n, m in [(2, 1), (4, 2), (6, 2), (7, 3)]:
    for _ in range(5):
      A, B, Q, R = _random_system(rng, n, m)
      _same(dare.dlqr(A, B, Q, R), control.dlqr(A, B, Q, R))
      _same(dare.lqr(A, B, Q, R), control.lqr(A, B, Q, R))
      # G = I as in the Kalman filter (python-control refuses a G QN G' that
      # rounding left unsymmetric)
      C = rng.normal(size=(m, n))
      _same(dare.dlqe(A, np.eye(n), C, Q, R), control.dlqe(A, np.eye(n), C, Q, R))


def test_the_kalman_filters_covariance_is_python_controls_dlqe():
  from twsbr_mj.estimators.kalman import NZ, KalmanFilter
  from twsbr_mj.sensing import profile

  kf = KalmanFilter(RobotParams(), profile.load("nxt"))
  _, P, _ = control.dlqe(kf.A, np.eye(NZ), kf.C, kf.Q, kf.R)
  np.testing.assert_allclose(kf.P_prior, P, rtol=1e-12, atol=1e-15)


def test_failures_are_scipys_errors():
  # an unstabilisable pair: an unstable mode no input reaches
  A = np.diag([2.0, 0.5])
  B = np.array([[0.0], [1.0]])
  with pytest.raises((ValueError, np.linalg.LinAlgError)):
    dare.dlqr(A, B, np.eye(2), np.eye(1))
  with pytest.raises((ValueError, np.linalg.LinAlgError)):
    control.dlqr(A, B, np.eye(2), np.eye(1))
