"""The paper's MPC: Wang's velocity form, condensed, solved with OSQP.

Model (paper eqs. 9-12; L. Wang, "Model Predictive Control System Design and
Implementation Using MATLAB", ch. 1-3; the MATLAB MPC Toolbox's form): the
ZOH-discretised linear model x_m(k+1) = A x_m(k) + B u(k), y = C x_m, is
augmented with its outputs,

    x_a(k) = [dx_m(k); y(k)],   dx_m(k) = x_m(k) - x_m(k-1),
    x_a(k+1) = [[A, 0], [C A, I]] x_a(k) + [[B], [C B]] du(k),   y = [0, I] x_a,

and the decision variables are the moves du(k), ..., du(k+m-1) over the
control horizon m (du = 0 beyond it). Predicting p steps ahead,
Y = F x_a(k) + Phi dU, the cost is

    J = sum_{i=1..p} |y(k+i) - r(k+i)|^2_Qy + sum_{i=0..m-1} |du(k+i)|^2_Rdu
        + sum_{i=0..p-1} |u(k+i) - u_target|^2_Ru + rho_lin eps + rho_quad eps^2

subject to the optional constraints

* hard |u(k+i)| <= u_limit for i = 0..m-1 (u is constant after the control
  horizon, so these bound every predicted input);
* hard |du(k+i)| <= du_limit;
* soft |psi(k+i)| <= psi_limit + eps for i = 1..p, eps >= 0: one slack shared
  by all pitch rows (MATLAB's ECR), penalised linearly and quadratically. The
  linear term makes the penalty exact: with rho_lin above the constraint's
  multipliers the soft bound is met whenever it can be, and the QP is always
  feasible.

Integral action comes from the velocity form: the prediction equals the plant
model driven by the constant disturbance d = x(k) - A x(k-1) - B u(k-1), so a
constant input disturbance leaves no steady-state error on the tracked outputs.

The QP is condensed and built once: its Hessian and constraint matrix are
constant, and its gradient and bounds are one matrix-vector product with
w = [x, x_prev, r(k+1..k+p), u_prev, 1]. Each period only those vectors go to
OSQP (warm-started), in preconditioned variables (:class:`QPStage`). Without
any constraint the QP's minimiser is linear in w and is applied in closed form
(``solver="auto"``), which is the same problem solved exactly;
``solver="osqp"`` forces OSQP anyway. With a pitch bound, OSQP solves the
hard-bounded QP and a certificate (multipliers, predicted pitch) shows when its
answer is the soft QP's; otherwise the soft QP is solved exactly by
:class:`ActiveSetStage` (:class:`MPCController` explains why).

The controller remembers the state and input of its previous call (the
velocity form needs x(k-1) and u(k-1)); on its first call after ``reset()``
it takes dx_m = 0 and u(k-1) = 0.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np
import osqp
import scipy.sparse as sp

from twsbr_mj import analytic
from twsbr_mj.controllers.base import (DEFAULT_TS, ControlInfo, ControlStatus, check_positive,
                                       check_weight)
from twsbr_mj.params import RobotParams

# The paper's settings (SEED_NOTES.md; also the MATLAB MPC Toolbox defaults);
# DEFAULT_TS, the paper's control period, comes from controllers.base.
DEFAULT_P = 10
DEFAULT_M = 2
DEFAULT_QY = 1.0
DEFAULT_R_DU = 0.1
# Exact penalty of the pitch slack: linear and quadratic weight. The linear
# weight must exceed the sum of the pitch rows' multipliers for the bound to
# hold whenever it can (measured: up to 7e3 on a 20 rad pulse); the quadratic
# one is MATLAB's default ECR weight, 1e5 x the largest weight.
DEFAULT_SOFT_WEIGHTS = (1e5, 1e5)
PSI_ROW = 1  # index of psi in y = [theta, psi, phi]

# OSQP settings chosen by measurement (benchmarks/mpc_speed.py): accuracy of
# the applied input against a tight reference vs time per solve.
DEFAULT_OSQP_SETTINGS = {
    "eps_abs": 1e-7, "eps_rel": 1e-7, "rho": 3.0, "polishing": False, "scaling": 10,
    "adaptive_rho": True, "max_iter": 4000, "warm_starting": True, "verbose": False,
}
# The soft QP (reached only when the hard-bounded one is infeasible or its
# multipliers exceed the linear weight) has multipliers of the size of the
# linear weight whenever eps > 0: ADMM needs 1e3-1e5 iterations on it and
# OSQP sometimes declares it (always feasible) infeasible (measured, README
# "MPC settings"). It is solved exactly by a dense active-set method instead.
ACTIVE_SET_MAX_ITER = 200
# a hard-stage solution is accepted if its predicted pitch exceeds the bound
# by at most this fraction of the bound (else the exact stage solves)
PSI_TOL = 1e-3
# a "solved inaccurate" result is used (status INACCURATE) if its primal and
# dual residuals are below this; beyond it the period counts as FAILED.
DEFAULT_INACCURATE_TOL = 1e-3

_INF = 1e30  # OSQP_INFTY
_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
_SOLVED_INACCURATE = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)


@dataclasses.dataclass(frozen=True)
class CondensedQP:
  """The condensed QP, min_z z'Pz/2 + q'z s.t. l <= A z <= u, with
  q = Gq w, l = Gl w, u = Gu w and w = [x (6), x_prev (6), r (3p), u_prev (2), 1].

  z = [du(k) .. du(k+m-1) (2m), eps (1, if soft)]. P (nz, nz) dense,
  A (nc, nz) dense, Gq (nz, nw), Gl and Gu (nc, nw). Infinite bounds are
  +-1e30 in the constant column. Also kept: the prediction Y = Y0 w + Phi dU
  (Y0 (3p, nw), Phi (3p, 2m)) and the row ranges of each constraint group.
  """

  P: np.ndarray
  A: np.ndarray
  Gq: np.ndarray
  Gl: np.ndarray
  Gu: np.ndarray
  Y0: np.ndarray
  Phi: np.ndarray
  rows: dict

  @property
  def nz(self) -> int:
    return self.P.shape[0]

  @property
  def nw(self) -> int:
    return self.Gq.shape[1]


def augmented_model(Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray):
  """Velocity-form model: Ae (n+ny, n+ny), Be (n+ny, nu), Ce (ny, n+ny)."""
  n, nu = Bd.shape
  ny = C.shape[0]
  Ae = np.zeros((n + ny, n + ny))
  Ae[:n, :n] = Ad
  Ae[n:, :n] = C @ Ad
  Ae[n:, n:] = np.eye(ny)
  Be = np.vstack([Bd, C @ Bd])
  Ce = np.hstack([np.zeros((ny, n)), np.eye(ny)])
  return Ae, Be, Ce


def prediction_matrices(Ae: np.ndarray, Be: np.ndarray, Ce: np.ndarray, p: int, m: int):
  """Y = F x_a + Phi dU over i = 1..p: F (p*ny, na), Phi (p*ny, m*nu)."""
  ny, na = Ce.shape
  nu = Be.shape[1]
  F = np.zeros((p * ny, na))
  Phi = np.zeros((p * ny, m * nu))
  CA = [Ce]  # Ce Ae^i
  for _ in range(p):
    CA.append(CA[-1] @ Ae)
  for i in range(1, p + 1):
    F[(i - 1) * ny:i * ny] = CA[i]
    for j in range(min(i, m)):
      Phi[(i - 1) * ny:i * ny, j * nu:(j + 1) * nu] = CA[i - 1 - j] @ Be
  return F, Phi


def build_condensed_qp(Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, *, p: int, m: int,
                       Qy: np.ndarray, R_du: np.ndarray, R_u: np.ndarray, u_target: np.ndarray,
                       u_limit: float | None, du_limit: float | None, psi_limit: float | None,
                       soft_weights: tuple[float, float] = DEFAULT_SOFT_WEIGHTS,
                       soft: bool = True) -> CondensedQP:
  """Build the condensed QP of the module docstring (shapes in :class:`CondensedQP`).

  With ``psi_limit`` and ``soft=True`` the pitch bound is soft (slack eps,
  row groups "psi_upper", "psi_lower", "slack"); with ``soft=False`` it is a
  hard two-sided row per predicted step (group "psi") and there is no slack.
  Other row groups: "u", "du".
  """
  n, nu = Bd.shape
  ny = C.shape[0]
  Ae, Be, Ce = augmented_model(Ad, Bd, C)
  F, Phi = prediction_matrices(Ae, Be, Ce, p, m)
  soft = soft and psi_limit is not None
  ndu = m * nu
  nz = ndu + (1 if soft else 0)
  # w layout
  ix, ixp, ir, iup, i1 = 0, n, 2 * n, 2 * n + p * ny, 2 * n + p * ny + nu
  nw = i1 + 1
  # x_a = [x - x_prev; C x]
  Tx = np.zeros((n + ny, nw))
  Tx[:n, ix:ix + n] = np.eye(n)
  Tx[:n, ixp:ixp + n] = -np.eye(n)
  Tx[n:, ix:ix + n] = C
  Y0 = F @ Tx
  E0 = Y0.copy()
  E0[:, ir:ir + p * ny] -= np.eye(p * ny)
  # u(k+i) - u_target = Su dU + U0 w, i = 0..p-1
  Su = np.kron(np.tril(np.ones((p, m))), np.eye(nu))
  U0 = np.zeros((p * nu, nw))
  U0[:, iup:iup + nu] = np.tile(np.eye(nu), (p, 1))
  U0[:, i1] = -np.tile(u_target, p)
  Qbar = np.kron(np.eye(p), Qy)
  Rbar = np.kron(np.eye(m), R_du)
  Rubar = np.kron(np.eye(p), R_u)
  H = Phi.T @ Qbar @ Phi + Rbar + Su.T @ Rubar @ Su
  g = Phi.T @ Qbar @ E0 + Su.T @ Rubar @ U0
  P = np.zeros((nz, nz))
  P[:ndu, :ndu] = 2 * (H + H.T) / 2
  Gq = np.zeros((nz, nw))
  Gq[:ndu] = 2 * g
  if soft:
    P[ndu, ndu] = 2 * soft_weights[1]
    Gq[ndu, i1] = soft_weights[0]

  A_rows, Gl_rows, Gu_rows = [], [], []
  rows = {}

  def add(name, A_blk, Gl_blk, Gu_blk):
    start = sum(a.shape[0] for a in A_rows)
    A_rows.append(A_blk)
    Gl_rows.append(Gl_blk)
    Gu_rows.append(Gu_blk)
    rows[name] = (start, start + A_blk.shape[0])

  if u_limit is not None:
    # u(k+i) = u_prev + sum_{j<=i} du_j, i = 0..m-1
    A_blk = np.zeros((ndu, nz))
    A_blk[:, :ndu] = np.kron(np.tril(np.ones((m, m))), np.eye(nu))
    rep = np.zeros((ndu, nw))
    rep[:, iup:iup + nu] = np.tile(np.eye(nu), (m, 1))
    lo = -rep
    lo[:, i1] = -u_limit
    hi = -rep
    hi[:, i1] = u_limit
    add("u", A_blk, lo, hi)
  if du_limit is not None:
    A_blk = np.zeros((ndu, nz))
    A_blk[:, :ndu] = np.eye(ndu)
    lo = np.zeros((ndu, nw))
    lo[:, i1] = -du_limit
    hi = np.zeros((ndu, nw))
    hi[:, i1] = du_limit
    add("du", A_blk, lo, hi)
  if psi_limit is not None:
    idx = np.arange(p) * ny + PSI_ROW
    Phi_psi, Y0_psi = Phi[idx], Y0[idx]
    if soft:
      inf_col = np.zeros((p, nw))
      inf_col[:, i1] = _INF
      # upper: Phi_psi dU - eps <= psi_limit - Y0_psi w
      A_blk = np.hstack([Phi_psi, -np.ones((p, 1))])
      hi = -Y0_psi.copy()
      hi[:, i1] += psi_limit
      add("psi_upper", A_blk, -inf_col, hi)
      # lower: Phi_psi dU + eps >= -psi_limit - Y0_psi w
      A_blk = np.hstack([Phi_psi, np.ones((p, 1))])
      lo = -Y0_psi.copy()
      lo[:, i1] -= psi_limit
      add("psi_lower", A_blk, lo, inf_col.copy())
      A_blk = np.zeros((1, nz))
      A_blk[0, ndu] = 1.0
      hi = np.zeros((1, nw))
      hi[0, i1] = _INF
      add("slack", A_blk, np.zeros((1, nw)), hi)
    else:
      # hard: -psi_limit <= Phi_psi dU + Y0_psi w <= psi_limit
      lo, hi = -Y0_psi.copy(), -Y0_psi.copy()
      lo[:, i1] -= psi_limit
      hi[:, i1] += psi_limit
      add("psi", Phi_psi.copy(), lo, hi)
  if A_rows:
    A = np.vstack(A_rows)
    Gl, Gu = np.vstack(Gl_rows), np.vstack(Gu_rows)
  else:
    A, Gl, Gu = np.zeros((0, nz)), np.zeros((0, nw)), np.zeros((0, nw))
  return CondensedQP(P=P, A=A, Gq=Gq, Gl=Gl, Gu=Gu, Y0=Y0, Phi=Phi, rows=rows)


class QPStage:
  """One condensed QP on one OSQP instance, in preconditioned variables.

  OSQP (ADMM) converges slowly on the condensed problem as it stands: the
  Hessian's condition number is about 5e4 at p = 10, m = 2 (the unstable
  pitch mode grows 2.1x per period over the horizon). With P = L L' the
  stage solves for v = L' z, whose Hessian is the identity; the minimiser is
  the same (z = L'^-1 v) and the answers are more accurate for the same
  iterations (README "MPC settings"). The constraint rows keep their units
  (rad, V), so OSQP's absolute tolerance is in those units; rows scaled to
  unit norm would loosen it by the row norm, up to 1e6 for the last pitch
  rows of a 20-step horizon (measured: predicted pitch 0.2 rad against a
  0.01 rad bound, "solved").

  ``solve(w)`` returns the OSQP status code; afterwards ``z`` (nz,) holds the
  minimiser and ``multipliers(rows)`` the multipliers of the original rows.
  """

  def __init__(self, qp: CondensedQP, settings: dict, *, precondition: bool = True):
    self.qp = qp
    nz, nc = qp.nz, qp.A.shape[0]
    self.preconditioned = precondition
    if precondition:
      L = np.linalg.cholesky(qp.P)
      self.T = np.ascontiguousarray(np.linalg.inv(L.T))  # z = T v
    else:  # the condensed QP as it stands (for measurements)
      self.T = np.eye(nz)
    Av = qp.A @ self.T  # rows keep their units (class docstring): no row scaling
    Gl, Gu = qp.Gl.copy(), qp.Gu.copy()
    # keep infinite bounds exactly +-OSQP_INFTY
    Gl[qp.Gl[:, -1] <= -_INF] = 0.0
    Gl[qp.Gl[:, -1] <= -_INF, -1] = -_INF
    Gu[qp.Gu[:, -1] >= _INF] = 0.0
    Gu[qp.Gu[:, -1] >= _INF, -1] = _INF
    self.G = np.ascontiguousarray(np.vstack([self.T.T @ qp.Gq, Gl, Gu]))
    self.vec = np.zeros(self.G.shape[0])
    self.q, self.l, self.u = self.vec[:nz], self.vec[nz:nz + nc], self.vec[nz + nc:]
    self.z = np.zeros(nz)
    self.Pv = sp.csc_matrix(np.eye(nz) if precondition else np.triu(qp.P))
    self.Av = sp.csc_matrix(Av)
    self.settings = settings
    self.setup()

  def setup(self) -> None:
    """(Re)create the OSQP instance: forgets warm starts and adapted rho."""
    self.osqp = osqp.OSQP()
    self.osqp.setup(self.Pv, np.zeros(self.qp.nz), self.Av, np.full(self.l.size, -_INF),
                    np.full(self.u.size, _INF), **self.settings)
    # The wrapper's update()/solve() cost more than the solve itself on this
    # tiny QP (they copy, clamp and build a namespace); its extension object
    # takes the same vectors directly. The public API stays the fallback.
    ext = getattr(self.osqp, "_solver", None)
    self.ext = ext if _fast_api_ok(ext) else None
    self.info = None

  def solve(self, w: np.ndarray) -> int:
    np.dot(self.G, w, out=self.vec)
    ext = self.ext
    if ext is not None:
      ext.update_data_vec(q=self.q, l=self.l, u=self.u)
      ext.solve()
      self.info = info = ext.info
      self._sol = ext.solution
      v = self._sol.x
    else:
      self.osqp.update(q=self.q, l=self.l, u=self.u)
      res = self.osqp.solve(raise_error=False)
      self.info = info = res.info
      self._sol = res
      v = res.x
    np.dot(self.T, v, out=self.z)
    return int(info.status_val)

  def multipliers(self, rows: tuple[int, int]) -> np.ndarray:
    """Multipliers of rows [a, b) of the original constraints (last solve)."""
    a, b = rows
    return np.asarray(self._sol.y)[a:b]


class _Info:
  """The few solver-report fields the controller reads (like OSQP's info)."""

  __slots__ = ("status_val", "iter", "run_time", "prim_res", "dual_res")

  def __init__(self):
    self.status_val, self.iter, self.run_time, self.prim_res, self.dual_res = 0, 0, 0.0, 0.0, 0.0


class ActiveSetStage:
  """A condensed QP solved exactly by a dense primal active-set method.

  For the soft QP only: it is always feasible and a feasible start is known
  (``start(w) -> z0``). Works in the preconditioned variables of
  :class:`QPStage` (identity Hessian, unit constraint rows), where each
  iteration is one small least-squares solve; Nocedal & Wright, "Numerical
  Optimization", algorithm 16.3. The result satisfies the KKT conditions to
  rounding, or the status is a failure (iteration cap).
  """

  def __init__(self, qp: CondensedQP, start: Callable[[np.ndarray], np.ndarray]):
    self.qp = qp
    self.start = start
    L = np.linalg.cholesky(qp.P)
    self.T = np.linalg.inv(L.T)        # z = T v
    self.Tinv = L.T.copy()             # v = L' z
    Av = qp.A @ self.T
    nrm = np.linalg.norm(Av, axis=1)
    nrm[nrm == 0] = 1.0
    # one-sided rows C v <= d: upper bounds, then negated lower bounds
    fin_u = qp.Gu[:, -1] < _INF
    fin_l = qp.Gl[:, -1] > -_INF
    self.C = np.vstack([(Av / nrm[:, None])[fin_u], -(Av / nrm[:, None])[fin_l]])
    self.Gd = np.vstack([(qp.Gu / nrm[:, None])[fin_u], -(qp.Gl / nrm[:, None])[fin_l]])
    self.Gg = self.T.T @ qp.Gq
    self.z = np.zeros(qp.nz)
    self.info = _Info()

  def setup(self) -> None:
    pass  # no state between solves

  def solve(self, w: np.ndarray) -> int:
    t0 = time.perf_counter()
    C, d, g = self.C, self.Gd @ w, self.Gg @ w
    v = self.Tinv @ self.start(w)
    tol = 1e-10 * (1.0 + np.abs(d).max())
    work: list[int] = [int(i) for i in np.flatnonzero(C @ v >= d - tol)]
    work = _independent_rows(C, work)
    info = self.info
    info.status_val = int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED)
    it = 0
    n = v.size
    for it in range(1, ACTIVE_SET_MAX_ITER + 1):
      grad = v + g
      # null-space step: with an identity Hessian the step is minus the
      # gradient projected onto the working set's null space (orthonormal
      # basis from a QR factorisation, robust to nearly dependent rows)
      k = len(work)
      if k:
        Q, R = np.linalg.qr(C[work].T, mode="complete")
        Z = Q[:, k:]
        step = -Z @ (Z.T @ grad)
        lam = -np.linalg.lstsq(R[:k], Q[:, :k].T @ grad, rcond=None)[0]
      else:
        Q = None
        step = -grad
        lam = np.zeros(0)
      scale = 1.0 + np.abs(v).max() + np.abs(grad).max()
      if np.abs(step).max() <= 1e-11 * scale:
        if lam.size == 0 or lam.min() >= -1e-10 * (1.0 + np.abs(lam).max()):
          info.status_val = _SOLVED
          break
        work.pop(int(np.argmin(lam)))
        continue
      Cs = C @ step
      slack = d - C @ v
      alpha, block = 1.0, -1
      cand = np.flatnonzero(Cs > 1e-12 * np.abs(step).max())
      if cand.size:
        cand = cand[~np.isin(cand, work)]
        if cand.size:
          ratios = np.maximum(slack[cand], 0.0) / Cs[cand]
          j = int(np.argmin(ratios))
          if ratios[j] < 1.0:
            alpha, block = float(ratios[j]), int(cand[j])
      v = v + alpha * step
      if block >= 0 and k < n:
        work.append(block)
    np.dot(self.T, v, out=self.z)
    viol = C @ v - d
    info.iter = it
    info.prim_res = float(max(0.0, viol.max())) if viol.size else 0.0
    if info.prim_res > 1e-8 * (1.0 + np.abs(d).max()):  # an infeasible start (hard rows)
      info.status_val = int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE)
    info.dual_res = 0.0
    info.run_time = time.perf_counter() - t0
    return info.status_val


def _independent_rows(C: np.ndarray, rows: list[int]) -> list[int]:
  """A linearly independent subset of ``rows`` of C (greedy, in order)."""
  keep: list[int] = []
  for i in rows:
    trial = keep + [i]
    if np.linalg.matrix_rank(C[trial], tol=1e-9) == len(trial):
      keep = trial
  return keep



class MPCController:
  """The paper's MPC (module docstring), called once per control period.

  Args:
    params: robot parameters the prediction model is built from.
    Ts: control period [s] (paper 0.1).
    p: prediction horizon [periods] (paper 10); also ``preview``.
    m: control horizon [periods] (paper 2), 1 <= m <= p.
    Qy: output weight on y = [theta, psi, phi]: scalar, (3,) or (3, 3).
    R_du: input-move weight: scalar, (2,) or (2, 2); positive definite.
    R_u: input weight towards ``u_target``: scalar, (2,) or (2, 2).
    u_target: (2,) input target [V] (default 0).
    u_limit: hard bound |u| <= u_limit [V] (None: none).
    du_limit: hard bound |du| <= du_limit [V per period] (None: none).
    psi_limit: soft bound |psi| <= psi_limit [rad] at the predicted
      instants (None: none).
    soft_weights: (linear, quadratic) penalty of the pitch slack.
    solver: "auto" (closed form when there is no constraint, else OSQP) or
      "osqp" (always OSQP).
    osqp_settings: overrides of :data:`DEFAULT_OSQP_SETTINGS`.
    inaccurate_tol: largest primal/dual residual of a "solved inaccurate"
      result that is still applied (status INACCURATE).
    model: (Ad (6, 6), Bd (6, 2)) prediction model instead of the one
      discretised from ``params`` (e.g. a deliberately mismatched model).

  Solving with a pitch bound: the soft QP's minimiser has eps = 0 exactly
  when the hard-bounded QP (eps fixed at 0) is feasible and the sum of its
  pitch multipliers is at most the linear weight (then eps's own multiplier
  is non-negative and the KKT conditions of the soft QP hold). So each period
  first solves the hard QP, which OSQP handles well, and only if that fails or
  the multiplier test fails solves the soft QP (whose large linear weight
  slows ADMM down). Either way the result is the soft QP's minimiser.
  """

  def __init__(self, params: RobotParams | None = None, *, Ts: float = DEFAULT_TS,
               p: int = DEFAULT_P, m: int = DEFAULT_M, Qy=DEFAULT_QY, R_du=DEFAULT_R_DU,
               R_u=0.0, u_target=None, u_limit: float | None = None,
               du_limit: float | None = None, psi_limit: float | None = None,
               soft_weights: tuple[float, float] = DEFAULT_SOFT_WEIGHTS, solver: str = "auto",
               osqp_settings: dict | None = None, inaccurate_tol: float = DEFAULT_INACCURATE_TOL,
               model: tuple[np.ndarray, np.ndarray] | None = None):
    self.params = params if params is not None else RobotParams()
    self.Ts = check_positive("Ts", Ts)
    for name, v in (("p", p), ("m", m)):
      if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise ValueError(f"{name} must be a positive integer number of periods, got {v!r}")
    if m > p:
      raise ValueError(f"control horizon m = {m!r} must not exceed the prediction horizon p = {p!r}")
    self.p, self.m = int(p), int(m)
    self.preview = self.p
    self.Qy = check_weight("Qy", Qy, analytic.NY)
    self.R_du = check_weight("R_du", R_du, analytic.NU)
    if np.min(np.linalg.eigvalsh(self.R_du)) <= 0:
      raise ValueError(f"R_du must be positive definite, got {R_du!r}")
    self.R_u = check_weight("R_u", R_u, analytic.NU)
    ut = np.zeros(analytic.NU) if u_target is None else np.asarray(u_target, dtype=float)
    if ut.shape != (analytic.NU,) or not np.all(np.isfinite(ut)):
      raise ValueError(f"u_target must be 2 finite volts [v_l, v_r], got {u_target!r}")
    self.u_target = ut
    self.u_limit = check_positive("u_limit", u_limit, allow_none=True)
    self.du_limit = check_positive("du_limit", du_limit, allow_none=True)
    self.psi_limit = check_positive("psi_limit", psi_limit, allow_none=True)
    if (not isinstance(soft_weights, (tuple, list)) or len(soft_weights) != 2
        or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)
               or v < 0 for v in soft_weights) or soft_weights[1] <= 0):
      raise ValueError(f"soft_weights must be (linear >= 0, quadratic > 0), got {soft_weights!r}")
    self.soft_weights = (float(soft_weights[0]), float(soft_weights[1]))
    if solver not in ("auto", "osqp"):
      raise ValueError(f"solver must be 'auto' or 'osqp', got {solver!r}")
    self.inaccurate_tol = check_positive("inaccurate_tol", inaccurate_tol)
    settings = dict(DEFAULT_OSQP_SETTINGS)
    if osqp_settings:
      unknown = set(osqp_settings) - set(_osqp_setting_names())
      if unknown:
        raise ValueError(f"osqp_settings: unknown OSQP setting(s) {', '.join(sorted(unknown))}")
      settings.update(osqp_settings)
    self.osqp_settings = settings

    if model is None:
      Ad, Bd, C = analytic.discretize(self.params, self.Ts)
    else:
      Ad, Bd = (np.asarray(a, dtype=float) for a in model)
      if Ad.shape != (analytic.NX, analytic.NX) or Bd.shape != (analytic.NX, analytic.NU):
        raise ValueError(f"model must be (Ad (6, 6), Bd (6, 2)), got shapes {Ad.shape}, {Bd.shape}")
      C = analytic.output_matrix()
    self.Ad, self.Bd, self.C = Ad, Bd, C
    opts = dict(p=self.p, m=self.m, Qy=self.Qy, R_du=self.R_du, R_u=self.R_u,
                u_target=self.u_target, u_limit=self.u_limit, du_limit=self.du_limit,
                psi_limit=self.psi_limit, soft_weights=self.soft_weights)
    # the problem the controller solves (soft pitch bound if any)
    self.qp = build_condensed_qp(Ad, Bd, C, soft=True, **opts)
    # The unstable pitch mode grows ~2.1x per period over the horizon, so the
    # condensed Hessian's condition number grows geometrically with p (5.5e4
    # at p = 10, 2.5e14 at 25): past double precision it is not numerically
    # positive definite, and no solver can honour the QP. Say so up front.
    try:
      np.linalg.cholesky(self.qp.P)
    except np.linalg.LinAlgError:
      raise ValueError(
          f"p = {self.p}: the condensed QP's Hessian (condition number "
          f"{np.linalg.cond(self.qp.P):.1e}) is not numerically positive definite for this "
          f"open-loop unstable model at Ts = {self.Ts:g} s; use a shorter prediction horizon") from None
    nw = self.qp.nw
    self._ndu = self.m * analytic.NU
    self.closed_form = solver == "auto" and self.qp.A.shape[0] == 0
    self._stages: list[QPStage] = []
    self._psi_rows = None
    if self.closed_form:
      # the unconstrained minimiser: dU* = -P^-1 q = -P^-1 Gq w
      self._K = np.ascontiguousarray(-np.linalg.solve(self.qp.P, self.qp.Gq)[:self._ndu])
    else:
      self._K = None
      if self.psi_limit is not None:
        # the hard-bounded QP first, the exact soft stage if its answer is not the soft QP's
        hard = build_condensed_qp(Ad, Bd, C, soft=False, **opts)
        self._stages.append(QPStage(hard, settings))
        self._psi_rows = hard.rows["psi"]
        self._A_psi = np.ascontiguousarray(hard.A[slice(*self._psi_rows)])
        self._psi_tol = PSI_TOL * self.psi_limit
        self._stages.append(ActiveSetStage(self.qp, self._soft_start))
      else:
        self._stages.append(QPStage(self.qp, settings))
    self._w = np.zeros(nw)
    self._w[-1] = 1.0
    n, ir = analytic.NX, 2 * analytic.NX
    iup = ir + self.p * analytic.NY
    self._iup = iup
    self._x, self._xp = self._w[0:n], self._w[n:2 * n]
    self._rvec = self._w[ir:iup]
    self._up = self._w[iup:iup + analytic.NU]
    self._ref_shape = (self.p + 1, analytic.NY)
    self._plan = np.zeros(self._ndu)  # the last accepted dU
    self._last_z = np.zeros(self.qp.nz)
    self._zero2 = np.zeros(analytic.NU)
    self.stage_counts = [0] * len(self._stages)  # how often each stage gave the result
    self.reset()

  def _soft_start(self, w: np.ndarray) -> np.ndarray:
    """A feasible point of the soft QP at w: the first move brings u(k-1)
    within the input bound, no later move, eps just large enough."""
    z = np.zeros(self.qp.nz)
    up = w[self._iup:self._iup + analytic.NU]
    if self.u_limit is not None:
      z[:analytic.NU] = np.clip(up, -self.u_limit, self.u_limit) - up
    idx = np.arange(self.p) * analytic.NY + PSI_ROW
    psi = self.qp.Y0[idx] @ w + self.qp.Phi[idx] @ z[:self._ndu]
    z[-1] = max(0.0, float(np.abs(psi).max()) - self.psi_limit) * (1 + 1e-9) + 1e-12
    return z

  @property
  def name(self) -> str:
    parts = []
    if self.u_limit is not None:
      parts.append(f"|u|<={self.u_limit:g} V")
    if self.du_limit is not None:
      parts.append(f"|du|<={self.du_limit:g} V")
    if self.psi_limit is not None:
      parts.append(f"|psi|<={self.psi_limit:g} rad")
    horizon = "" if (self.p, self.m) == (DEFAULT_P, DEFAULT_M) else f" p={self.p} m={self.m}"
    return f"MPC{horizon}" + (f", {', '.join(parts)}" if parts else "")

  def settings(self) -> dict:
    return {"type": "mpc", "Ts": self.Ts, "p": self.p, "m": self.m,
            "Qy": self.Qy.diagonal().tolist(), "R_du": self.R_du.diagonal().tolist(),
            "R_u": self.R_u.diagonal().tolist(), "u_target": self.u_target.tolist(),
            "u_limit": self.u_limit, "du_limit": self.du_limit, "psi_limit": self.psi_limit,
            "soft_weights": list(self.soft_weights),
            "solver": "closed form" if self.closed_form else "osqp",
            "osqp_settings": None if self.closed_form else dict(self.osqp_settings)}

  def reset(self) -> None:
    self._first = True
    self._up[:] = 0.0
    self._xp[:] = 0.0
    self._plan[:] = 0.0
    self._next = 0  # index into the plan of the move due now if the solve fails
    for stage in self._stages:
      stage.setup()
    self.stage_counts = [0] * len(self._stages)

  @property
  def last_input(self) -> np.ndarray:
    """u(k-1) the controller remembers, (2,) [V]."""
    return self._up.copy()

  def plan(self) -> np.ndarray:
    """The last accepted moves dU, shape (m, 2) [V per period]."""
    return self._plan.reshape(self.m, analytic.NU).copy()

  def solution(self) -> np.ndarray:
    """The minimiser of the controller's QP at the last accepted solve,
    z = [dU (2m), eps (1, with a pitch bound)], shape (nz,).

    In closed form z = dU; when the hard stage gave the result, eps = 0.
    """
    if self._K is not None:
      return self._plan.copy()
    return self._last_z.copy()

  def __call__(self, t: float, x: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, ControlInfo]:
    if ref.shape != self._ref_shape:
      raise ValueError(f"ref must have shape {self._ref_shape} (preview + 1 rows of "
                       f"[theta, psi, phi]), got {ref.shape}")
    w = self._w
    self._x[:] = x
    if self._first:
      self._xp[:] = x
      self._first = False
    self._rvec[:] = ref[1:].ravel()
    status = ControlStatus.OK
    iters = 0
    solve_time = 0.0
    plan = self._plan
    if self._K is not None:
      np.dot(self._K, w, out=plan)
      du = plan[:2]
      self._next = 1
    else:
      ok = False
      tol = self.inaccurate_tol
      for i, stage in enumerate(self._stages):
        st = stage.solve(w)
        info = stage.info
        iters += info.iter
        solve_time += info.run_time
        if st == _SOLVED:
          ok = True
        elif st == _SOLVED_INACCURATE and info.prim_res <= tol and info.dual_res <= tol:
          ok = True
          status = ControlStatus.INACCURATE
        if ok and i == 0 and self._psi_rows is not None:
          # hard stage: the soft QP has eps = 0 iff the multipliers allow it,
          # and "solved" must mean the pitch bound holds in rad (OSQP's
          # relative tolerance is loose where long-horizon predictions cancel)
          a, b = self._psi_rows
          pred = np.dot(self._A_psi, stage.z)
          ok = (float(np.abs(stage.multipliers(self._psi_rows)).sum()) <= self.soft_weights[0]
                and bool(np.all(pred <= stage.u[a:b] + self._psi_tol))
                and bool(np.all(pred >= stage.l[a:b] - self._psi_tol)))
        if ok:
          zb, n = self._last_z, stage.z.size
          zb[:n] = stage.z
          if n < zb.size:
            zb[n:] = 0.0  # the hard stage: eps = 0
          self.stage_counts[i] += 1
          break
        status = ControlStatus.OK
      if ok:
        plan[:] = self._last_z[:self._ndu]
        du = plan[:2]
        self._next = 1
      else:
        # apply the previous plan's move due now; once it is used up, hold u
        status = ControlStatus.FAILED
        j = self._next
        self._next = j + 1
        du = plan[2 * j:2 * j + 2] if j < self.m else self._zero2
    # applied input: u(k-1) + du within the hard bounds
    up = self._up
    saturated = False
    if self.du_limit is not None:
      lim = self.du_limit
      if abs(du[0]) > lim or abs(du[1]) > lim:
        du = np.clip(du, -lim, lim)
        saturated = True
    u = up + du
    if self.u_limit is not None:
      lim = self.u_limit
      if abs(u[0]) > lim or abs(u[1]) > lim:
        np.clip(u, -lim, lim, out=u)
        saturated = True
    self._xp[:] = x
    up[:] = u
    return u, ControlInfo(status=status, solve_time=solve_time, iterations=int(iters),
                          saturated=saturated)


def _osqp_setting_names() -> list[str]:
  ext = osqp.OSQP().ext
  return [k for k in type(ext.OSQPSettings()).__dict__ if not k.startswith("_")]


def _fast_api_ok(ext) -> bool:
  return ext is not None and all(hasattr(ext, a) for a in ("update_data_vec", "solve", "info",
                                                           "solution"))
