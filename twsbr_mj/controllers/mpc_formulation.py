"""The MPC's QP: a prediction (:mod:`.mpc_prediction`) and the cost and
constraints, condensed into one QP (pure NumPy).

With the prediction Y = Y0 w + Yv v, DU = D0 w + Dv v and terminal error
E = T0 w + Tv v, the cost is

    J = sum_{i=1..p} |y(k+i) - r(k+i)|^2_Qy + sum_{i=0..p-1} |du(k+i)|^2_Rdu
        + sum_{i=0..p-1} |u(k+i) - u_target|^2_Ru + E' P_N E
        + rho_lin eps + rho_quad eps^2

(the velocity form has du = 0 beyond m and no terminal cost: the paper's cost)
subject to the optional constraints

* hard |u(k+i)| <= u_limit and |du(k+i)| <= du_limit for the prediction's
  bounded steps i < n_bounded;
* soft |psi(k+i)| <= psi_limit + eps for i = 1..p, eps >= 0: one slack shared
  by all pitch rows (MATLAB's ECR), penalised linearly and quadratically; or,
  with ``soft=False``, the hard rows |psi(k+i)| <= psi_limit. How the soft
  bound is made exact is the solver's job (:mod:`.qp`).

Integral action comes from the velocity form: the prediction equals the plant
model driven by the constant disturbance d = x(k) - A x(k-1) - B u(k-1), so a
constant input disturbance leaves no steady-state error on the tracked outputs.

Condensed, the QP is min_z z'Pz/2 + q'z s.t. l <= A z <= u with P and A
constant and q, l, u linear in one parameter vector w (:class:`ParameterLayout`),
so it is built once and each period costs one matrix-vector product. This
module only builds matrices: how the QP is solved is :mod:`twsbr_mj.controllers.qp`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twsbr_mj.controllers.mpc_prediction import (  # noqa: F401
  ParameterLayout,
  Prediction,
  augmented_model,
  check_finite,
  prediction_matrices,
)
from twsbr_mj.core.errors import InputError

# A bound this large means "no bound"; it is OSQP_INFTY (and DAQP's), so the
# QP stages hand such rows to the solvers unchanged (twsbr_mj.controllers.qp
# checks they agree).
INF = 1e30
PSI_ROW = 1  # index of psi in y = [theta, psi, phi]
# The conditioning guard (check_conditioning): a Hessian whose condition
# number exceeds this is refused. Double precision leaves about
# 16 - log10(cond) digits of the minimiser: at 1e10 about 6 (1e-6 relative,
# micro-volts on the first move); measured at p = 20 (cond 1.5e11) two exact
# solvers' first moves differed by up to 3 V.
MAX_CONDITION = 1e10


@dataclasses.dataclass(frozen=True)
class CondensedQP:
  """The condensed QP, min_z z'Pz/2 + q'z s.t. l <= A z <= u, with
  q = Gq w, l = Gl w, u = Gu w and w as in ``layout``.

  z = [v (nv), eps (1, if soft)]: v the prediction's decision variables.
  P (nz, nz) dense, A (nc, nz) dense, Gq (nz, nw), Gl and Gu (nc, nw).
  Infinite bounds are +-:data:`INF` in the constant column. Also kept: the
  prediction Y = Y0 w + Phi v (Y0 (3p, nw), Phi (3p, nv)), the first move
  du(k) = M0 w + Mv v (M0 (nu, nw), Mv (nu, nv)), the row ranges [a, b) of
  each constraint group (``rows``, see :func:`build_condensed_qp`) and the
  formulation's name.
  """

  P: np.ndarray
  A: np.ndarray
  Gq: np.ndarray
  Gl: np.ndarray
  Gu: np.ndarray
  Y0: np.ndarray
  Phi: np.ndarray
  M0: np.ndarray
  Mv: np.ndarray
  rows: dict
  layout: ParameterLayout
  formulation: str = "velocity"

  @property
  def nz(self) -> int:
    return self.P.shape[0]

  @property
  def nw(self) -> int:
    return self.Gq.shape[1]

  @property
  def nv(self) -> int:
    """Number of decision variables besides the slack (z's leading entries)."""
    return self.Phi.shape[1]

  @property
  def soft(self) -> bool:
    return "slack" in self.rows


def build_condensed_qp(
  pred: Prediction,
  *,
  Qy: np.ndarray,
  R_du: np.ndarray,
  R_u: np.ndarray,
  u_target: np.ndarray,
  u_limit: float | None,
  du_limit: float | None,
  psi_limit: float | None,
  soft_weights: tuple[float, float],
  soft: bool = True,
) -> CondensedQP:
  """Build the condensed QP of the module docstring (shapes in :class:`CondensedQP`).

  pred: the prediction; Qy (ny, ny), R_du and R_u (nu, nu), u_target (nu,)
  [V]; limits in V, V per period and rad (None: no such row; ``psi_limit``
  is the bound the prediction must keep, any back-off already applied);
  soft_weights = (rho_lin, rho_quad).

  With ``psi_limit`` and ``soft=True`` the pitch bound is soft (slack eps,
  row groups "psi_upper", "psi_lower", "slack"); with ``soft=False`` it is a
  hard two-sided row per predicted step (group "psi") and there is no slack.
  Other row groups: "u", "du".
  """
  lay = pred.layout
  p, ny, nu = lay.p, lay.ny, lay.nu
  nw, nv = lay.nw, pred.nv
  ir, iup, i1 = lay.ref.start, lay.u_prev.start, lay.one
  soft = soft and psi_limit is not None
  nz = nv + (1 if soft else 0)
  nb = pred.n_bounded * nu  # rows of the input and move bounds
  # output errors E0 w + Yv v, inputs u(k+i) - u_target = (U0 + S D0) w + S Dv v
  E0 = pred.Y0.copy()
  E0[:, ir : ir + p * ny] -= np.eye(p * ny)
  S = np.kron(np.tril(np.ones((p, p))), np.eye(nu))
  SD0, SDv = S @ pred.D0, S @ pred.Dv
  U0 = np.zeros((p * nu, nw))
  U0[:, iup : iup + nu] = np.tile(np.eye(nu), (p, 1))
  Uu0 = U0 + SD0
  Uu0[:, i1] -= np.tile(u_target, p)
  Qbar = np.kron(np.eye(p), Qy)
  Rbar = np.kron(np.eye(p), R_du)
  Rubar = np.kron(np.eye(p), R_u)
  with np.errstate(over="ignore", invalid="ignore"):  # checked just below
    H = pred.Yv.T @ Qbar @ pred.Yv + pred.Dv.T @ Rbar @ pred.Dv + SDv.T @ Rubar @ SDv
    g = pred.Yv.T @ Qbar @ E0 + pred.Dv.T @ Rbar @ pred.D0 + SDv.T @ Rubar @ Uu0
    if pred.terminal is not None:
      H = H + pred.Tv.T @ pred.terminal @ pred.Tv
      g = g + pred.Tv.T @ pred.terminal @ pred.T0
  if not (np.isfinite(H).all() and np.isfinite(g).all()):
    raise InputError(
      f"p = {p}: the QP's cost overflows a double over this horizon; use a "
      f"shorter control period Ts, a shorter horizon or "
      f"formulation='prestabilised'"
    )
  P = np.zeros((nz, nz))
  P[:nv, :nv] = 2 * (H + H.T) / 2
  Gq = np.zeros((nz, nw))
  Gq[:nv] = 2 * g
  if soft:
    P[nv, nv] = 2 * soft_weights[1]
    Gq[nv, i1] = soft_weights[0]

  A_rows: list[np.ndarray] = []
  Gl_rows: list[np.ndarray] = []
  Gu_rows: list[np.ndarray] = []
  rows = {}

  def add(name, A_blk, Gl_blk, Gu_blk):
    start = sum(a.shape[0] for a in A_rows)
    A_rows.append(A_blk)
    Gl_rows.append(Gl_blk)
    Gu_rows.append(Gu_blk)
    rows[name] = (start, start + A_blk.shape[0])

  def add_bounded(name, offset, coeff, limit):
    """Rows -limit <= offset w + coeff v <= limit on the bounded steps."""
    A_blk = np.zeros((nb, nz))
    A_blk[:, :nv] = coeff[:nb]
    lo, hi = -offset[:nb], -offset[:nb].copy()
    lo[:, i1] -= limit
    hi[:, i1] += limit
    add(name, A_blk, lo, hi)

  if u_limit is not None:
    # u(k+i) = u_prev + sum_{j<=i} du_j
    add_bounded("u", U0 + SD0, SDv, u_limit)
  if du_limit is not None:
    add_bounded("du", pred.D0, pred.Dv, du_limit)
  if psi_limit is not None:
    idx = psi_rows(p, ny)
    Phi_psi, Y0_psi = pred.Yv[idx], pred.Y0[idx]
    if soft:
      inf_col = np.zeros((p, nw))
      inf_col[:, i1] = INF
      # upper: Phi_psi v - eps <= psi_limit - Y0_psi w
      A_blk = np.hstack([Phi_psi, -np.ones((p, 1))])
      hi = -Y0_psi.copy()
      hi[:, i1] += psi_limit
      add("psi_upper", A_blk, -inf_col, hi)
      # lower: Phi_psi v + eps >= -psi_limit - Y0_psi w
      A_blk = np.hstack([Phi_psi, np.ones((p, 1))])
      lo = -Y0_psi.copy()
      lo[:, i1] -= psi_limit
      add("psi_lower", A_blk, lo, inf_col.copy())
      A_blk = np.zeros((1, nz))
      A_blk[0, nv] = 1.0
      hi = np.zeros((1, nw))
      hi[0, i1] = INF
      add("slack", A_blk, np.zeros((1, nw)), hi)
    else:
      # hard: -psi_limit <= Phi_psi v + Y0_psi w <= psi_limit
      lo, hi = -Y0_psi.copy(), -Y0_psi.copy()
      lo[:, i1] -= psi_limit
      hi[:, i1] += psi_limit
      add("psi", Phi_psi.copy(), lo, hi)
  if A_rows:
    A = np.vstack(A_rows)
    Gl, Gu = np.vstack(Gl_rows), np.vstack(Gu_rows)
  else:
    A, Gl, Gu = np.zeros((0, nz)), np.zeros((0, nw)), np.zeros((0, nw))
  return CondensedQP(
    P=P,
    A=A,
    Gq=Gq,
    Gl=Gl,
    Gu=Gu,
    Y0=pred.Y0,
    Phi=pred.Yv,
    M0=np.ascontiguousarray(pred.D0[:nu]),
    Mv=np.ascontiguousarray(pred.Dv[:nu]),
    rows=rows,
    layout=lay,
    formulation=pred.formulation,
  )


def psi_rows(p: int, ny: int) -> np.ndarray:
  """Indices of the predicted pitch psi(k+1..k+p) in Y (p,)."""
  return np.arange(p) * ny + PSI_ROW


def unconstrained_gain(qp: CondensedQP) -> np.ndarray:
  """G (nv, nw) with v* = G w, the minimiser of a QP without constraint rows.

  v* = -P^-1 q = -P^-1 Gq w: the same QP solved exactly, once for all w.
  """
  if qp.A.shape[0]:
    raise ValueError("unconstrained_gain: the QP has constraint rows")
  return np.ascontiguousarray(-np.linalg.solve(qp.P, qp.Gq)[: qp.nv])


def hessian_condition(qp: CondensedQP) -> float:
  """Condition number of the Hessian over the decision variables v (the
  slack's diagonal entry is its own weight and left out); inf if singular."""
  H = qp.P[: qp.nv, : qp.nv]
  if not np.isfinite(H).all():
    return float("inf")
  return float(np.linalg.cond(H))


def check_conditioning(qp: CondensedQP, *, p: int, m: int, Ts: float, limit: float = MAX_CONDITION) -> float:
  """The conditioning guard: refuse a QP no solver can honour in double precision.

  The velocity form's open-loop prediction multiplies the unstable pitch
  mode (~2.1x per period) into the Hessian, whose condition number grows
  geometrically with the horizon (5.5e4 at p = 10, m = 2; 1.5e11 at p = 20;
  1.2e21 at p = m = 30); the prestabilised form stays near 6.5. Returns the
  condition number; above ``limit`` (or not positive definite) raises
  InputError with the number and the remedy.
  """
  cond = hessian_condition(qp)
  try:
    if not np.isfinite(cond):
      raise np.linalg.LinAlgError("singular Hessian")
    np.linalg.cholesky(qp.P[: qp.nv, : qp.nv])
  except np.linalg.LinAlgError:
    cond = float("inf")
  if cond > limit:
    remedy = (
      "use formulation='prestabilised' (well conditioned at any horizon) or a shorter prediction horizon"
      if qp.formulation == "velocity"
      else "use a shorter prediction horizon or larger R_du"
    )
    raise InputError(
      f"p = {p}, m = {m}: the {qp.formulation} QP's Hessian has condition number "
      f"{cond:.1e} at Ts = {Ts:g} s, above {limit:.0e}: its minimiser is not determined in "
      f"double precision; {remedy}"
    )
  return cond
