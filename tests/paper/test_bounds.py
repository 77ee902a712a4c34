"""The minimum-time bound under the pitch limit, against the non-linear model
and against a direct LP on the discretised linear model."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog

from twsbr_mj.core.errors import InputError
from twsbr_mj.paper import bounds
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams


@pytest.mark.parametrize("psi", [1e-4, 0.01])
def test_steady_acceleration_matches_the_nonlinear_model(psi):
  """Hold psi'' = 0 at lean psi from rest in analytic.dynamics (the non-linear
  model, not its linearisation): the forward acceleration R theta''."""
  p = RobotParams()
  x = np.array([0.0, psi, 0.0, 0.0, 0.0, 0.0])
  f0 = analytic.dynamics(p, x, np.zeros(2))
  f1 = analytic.dynamics(p, x, np.ones(2))
  v = -f0[3] / (f1[3] - f0[3])  # dynamics is affine in u
  a = p.R * analytic.dynamics(p, x, np.array([v, v]))[2]
  # the linear model drops sin(psi) - psi and cos(psi) - 1: relative 2e-5 at 0.01 rad
  assert bounds.steady_acceleration(p, psi) == pytest.approx(a, rel=1e-6 + psi**2)
  b = bounds.min_time_rest_to_rest(p, 0.5, 0.01)
  assert b.exact and b.accel == pytest.approx(p.R * 0.01 * a / (p.R * psi), rel=1e-4)


def lp_max_distance(p: RobotParams, T: float, psi_max: float, dt: float, u_max: float | None = None) -> float:
  """Largest forward travel [m] in time T from rest to rest (theta' = psi = psi' = 0
  at the end) with |psi(k dt)| <= psi_max, equal ZOH voltages on both wheels held
  for dt (|u| <= u_max if given): one LP over all states and inputs (HiGHS)."""
  Ad, Bd, _ = analytic.discretize(p, dt)
  A, b = Ad[:4, :4], Bd[:4].sum(axis=1)  # sagittal, common-mode voltage
  n = int(round(T / dt))
  nv = n + 4 * n  # [v_0..v_{n-1}, x_1..x_n]
  # x_{k+1} - A x_k - b v_k = 0, x_0 = 0
  Eq = sp.hstack(
    [sp.kron(sp.eye(n), -b.reshape(4, 1)), sp.eye(4 * n) - sp.kron(sp.eye(n, k=-1), A)], format="csr"
  )
  end = sp.lil_matrix((3, nv))
  for i, s in enumerate((1, 2, 3)):  # psi, theta', psi' = 0 at the end
    end[i, n + 4 * (n - 1) + s] = 1.0
  A_eq = sp.vstack([Eq, end.tocsr()], format="csr")
  b_eq = np.zeros(A_eq.shape[0])
  lo = np.full(nv, -np.inf)
  hi = np.full(nv, np.inf)
  if u_max is not None:
    lo[:n], hi[:n] = -u_max, u_max
  lo[n + 1 :: 4], hi[n + 1 :: 4] = -psi_max, psi_max
  c = np.zeros(nv)
  c[n + 4 * (n - 1)] = -1.0  # maximise theta_n
  res = linprog(c, A_eq=A_eq, b_eq=b_eq, bounds=np.stack([lo, hi], axis=1), method="highs")
  assert res.status == 0, res.message
  return float(-res.fun * p.R)


def test_min_time_matches_an_lp_on_the_discretised_model():
  p = RobotParams()
  b = bounds.min_time_rest_to_rest(p, 0.5, 0.01)
  assert b.time == pytest.approx(2 * np.sqrt(0.5 / b.accel))
  # in exactly T_min the LP travels the distance (finer steps: closer); 3 % shorter, not
  for dt, rel in ((0.02, 0.02), (0.005, 0.005)):
    assert lp_max_distance(p, b.time, 0.01, dt) == pytest.approx(0.5, rel=rel)
  assert lp_max_distance(p, 0.97 * b.time, 0.01, 0.005) < 0.5
  # the controllers' own setting (inputs held for Ts = 0.1 s, |u| <= 5 V, the bound at the
  # instants only) is slower: 6.0 s is too short, 6.1 s enough (README, case 2)
  assert lp_max_distance(p, 6.0, 0.01, 0.1, u_max=5.0) < 0.5 < lp_max_distance(p, 6.1, 0.01, 0.1, u_max=5.0)
  # an input limit only slows the move: the bound stays a bound
  assert lp_max_distance(p, b.time, 0.01, 0.01, u_max=5.0) <= lp_max_distance(p, b.time, 0.01, 0.01)


def test_wheel_friction_makes_the_bound_inexact_and_bad_input_is_named():
  p = RobotParams()
  assert not bounds.min_time_rest_to_rest(p.replace(f_w=0.01), 0.5, 0.01).exact
  for kw, name in (
    ({"distance": 0.0}, "distance"),
    ({"psi_max": -1.0}, "psi_max"),
    ({"distance": float("nan")}, "distance"),
  ):
    args = {"distance": 0.5, "psi_max": 0.01, **kw}
    with pytest.raises(InputError, match=name):
      bounds.min_time_rest_to_rest(p, **args)
