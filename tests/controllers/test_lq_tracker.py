"""The LQ preview tracker against a brute-force long-horizon LQ solution of the same problem."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from twsbr_mj.controllers.base import DesignError, reference_state
from twsbr_mj.controllers.lq_tracker import LQTracker
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams


def brute_force_first_move(A, B, Q, R, x0, refs, horizon):
  """u_0 of min sum_{j=1}^{T} (x_j - r_j)' Q (x_j - r_j) + sum_{j=0}^{T-1} u_j' R u_j
  subject to x_{j+1} = A x_j + B u_j, by one sparse KKT solve over all states and
  inputs (no Riccati equation); refs (N, 6) = r_1..r_N, then r_N held up to T."""
  nx, nu = B.shape
  T = horizon
  r = np.vstack([refs, np.repeat(refs[-1:], T - len(refs), axis=0)])  # r_1..r_T
  nz = T * nu + T * nx  # [u_0..u_{T-1}, x_1..x_T]
  H = sp.block_diag([sp.kron(sp.eye(T), 2 * R), sp.kron(sp.eye(T), 2 * Q)], format="csc")
  h = np.concatenate([np.zeros(T * nu), (-2 * r @ Q).ravel()])
  # x_{j+1} - A x_j - B u_j = 0 (x_0 known)
  Eu = sp.kron(sp.eye(T), -B)
  Ex = sp.eye(T * nx) - sp.kron(sp.eye(T, k=-1), A)
  E = sp.hstack([Eu, Ex], format="csc")
  e = np.zeros(T * nx)
  e[:nx] = A @ x0
  kkt = sp.bmat([[H, E.T], [E, None]], format="csc")
  sol = spla.spsolve(kkt, np.concatenate([-h, e]))
  assert sol.shape == (nz + T * nx,)
  return sol[:nu]


@pytest.mark.parametrize("preview", [1, 3, 10, 25])
@pytest.mark.parametrize("weights", ["paper", "bryson"])
def test_first_move_equals_brute_force_lq(preview, weights):
  p = RobotParams()
  ctrl = LQTracker(p, preview=preview, weights=weights)
  A, B, _ = analytic.discretize(p, ctrl.Ts)
  rng = np.random.default_rng(preview)
  for _ in range(3):
    x0 = rng.normal(size=6) * [1.0, 0.02, 0.5, 0.2, 0.3, 0.5]
    y_ref = np.zeros((preview + 1, 3))
    y_ref[:, 0] = np.cumsum(rng.normal(size=preview + 1))  # position and yaw references;
    y_ref[:, 2] = np.cumsum(rng.normal(size=preview + 1))  # zero pitch: equilibria
    u, _ = ctrl(0.0, x0, y_ref)
    refs = np.array([reference_state(y) for y in y_ref[1:]])
    u_ref = brute_force_first_move(A, B, ctrl.design.Q, ctrl.design.R, x0, refs, preview + 300)
    np.testing.assert_allclose(u, u_ref, rtol=1e-7, atol=1e-7 * np.abs(u_ref).max())


def test_preview_zero_is_the_lqr_and_a_constant_reference_is_the_lqr():
  p = RobotParams()
  lqr = LQRController(p)
  x0 = np.array([0.3, 0.01, -0.2, 0.1, 0.05, 0.0])
  ref = np.tile([2.0, 0.0, 0.4], (11, 1))
  u_lqr, _ = lqr(0.0, x0, ref[:1])
  for preview in (0, 10):
    u, _ = LQTracker(p, preview=preview)(0.0, x0, ref[: preview + 1])
    np.testing.assert_allclose(u, u_lqr, rtol=1e-9, atol=1e-12)


def test_a_future_step_moves_the_robot_before_it():
  """The reference steps 5 periods ahead: the tracker acts now, the LQR does not."""
  p = RobotParams()
  ref = np.zeros((11, 3))
  ref[5:, 0] = 2.5
  u, _ = LQTracker(p)(0.0, np.zeros(6), ref)
  assert np.abs(u).max() > 1e-3
  u_lqr, _ = LQRController(p)(0.0, np.zeros(6), ref[:1])
  assert np.abs(u_lqr).max() == 0.0


@pytest.mark.parametrize(
  "kw",
  [{"preview": -1}, {"preview": 2.5}, {"preview": "ten"}, {"weights": "si"}, {"u_limit": 0.0}, {"Ts": 0.0}],
)
def test_bad_options_name_the_field(kw):
  with pytest.raises(DesignError, match=next(iter(kw))):
    LQTracker(RobotParams(), **kw)
