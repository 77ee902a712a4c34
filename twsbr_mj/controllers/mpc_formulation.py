"""The MPC's formulation: Wang's velocity form, condensed into one QP (pure NumPy).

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

Condensed, the QP is min_z z'Pz/2 + q'z s.t. l <= A z <= u with P and A
constant and q, l, u linear in one parameter vector w (:class:`ParameterLayout`),
so it is built once and each period costs one matrix-vector product. This
module only builds matrices: how the QP is solved is :mod:`twsbr_mj.controllers.qp`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twsbr_mj.errors import InputError

# A bound this large means "no bound"; it is OSQP_INFTY, so the QP stage can
# hand such rows to OSQP unchanged (twsbr_mj.controllers.qp checks they agree).
INF = 1e30
PSI_ROW = 1  # index of psi in y = [theta, psi, phi]


@dataclasses.dataclass(frozen=True)
class ParameterLayout:
  """Where each datum sits in w = [x (n), x_prev (n), r (p ny), u_prev (nu), 1].

  x: the state now; x_prev: the state one period ago; r = r(k+1..k+p)
  stacked row by row; u_prev: u(k-1) [V]; the trailing 1 carries the
  constant terms. The properties are slices (``one`` an index) into w (nw,).
  """

  n: int
  ny: int
  nu: int
  p: int

  @property
  def x(self) -> slice:
    return slice(0, self.n)

  @property
  def x_prev(self) -> slice:
    return slice(self.n, 2 * self.n)

  @property
  def ref(self) -> slice:
    return slice(2 * self.n, 2 * self.n + self.p * self.ny)

  @property
  def u_prev(self) -> slice:
    start = 2 * self.n + self.p * self.ny
    return slice(start, start + self.nu)

  @property
  def one(self) -> int:
    return 2 * self.n + self.p * self.ny + self.nu

  @property
  def nw(self) -> int:
    return self.one + 1


@dataclasses.dataclass(frozen=True)
class CondensedQP:
  """The condensed QP, min_z z'Pz/2 + q'z s.t. l <= A z <= u, with
  q = Gq w, l = Gl w, u = Gu w and w as in ``layout``.

  z = [du(k) .. du(k+m-1) (2m), eps (1, if soft)]. P (nz, nz) dense,
  A (nc, nz) dense, Gq (nz, nw), Gl and Gu (nc, nw). Infinite bounds are
  +-:data:`INF` in the constant column. Also kept: the prediction
  Y = Y0 w + Phi dU (Y0 (3p, nw), Phi (3p, 2m)) and the row ranges [a, b) of
  each constraint group (``rows``, see :func:`build_condensed_qp`).
  """

  P: np.ndarray
  A: np.ndarray
  Gq: np.ndarray
  Gl: np.ndarray
  Gu: np.ndarray
  Y0: np.ndarray
  Phi: np.ndarray
  rows: dict
  layout: ParameterLayout

  @property
  def nz(self) -> int:
    return self.P.shape[0]

  @property
  def nw(self) -> int:
    return self.Gq.shape[1]

  @property
  def ndu(self) -> int:
    """Number of move variables, 2m (z's leading entries)."""
    return self.Phi.shape[1]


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


def _check_finite(p: int, Ad: np.ndarray, *arrays: np.ndarray) -> None:
  """Refuse (InputError) a horizon whose predictions overflow a double."""
  if all(np.isfinite(a).all() for a in arrays):
    return
  growth = float(np.abs(np.linalg.eigvals(Ad)).max())
  raise InputError(f"p = {p}: the predictions over the horizon overflow (the model's largest "
                   f"pole grows {growth:.3g}-fold per control period); use a shorter control "
                   f"period Ts or a shorter horizon")


def build_condensed_qp(Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, *, p: int, m: int,
                       Qy: np.ndarray, R_du: np.ndarray, R_u: np.ndarray, u_target: np.ndarray,
                       u_limit: float | None, du_limit: float | None, psi_limit: float | None,
                       soft_weights: tuple[float, float], soft: bool = True) -> CondensedQP:
  """Build the condensed QP of the module docstring (shapes in :class:`CondensedQP`).

  Ad (n, n), Bd (n, nu), C (ny, n): the prediction model; Qy (ny, ny),
  R_du and R_u (nu, nu), u_target (nu,) [V]; limits in V, V per period and
  rad (None: no such row); soft_weights = (rho_lin, rho_quad).

  With ``psi_limit`` and ``soft=True`` the pitch bound is soft (slack eps,
  row groups "psi_upper", "psi_lower", "slack"); with ``soft=False`` it is a
  hard two-sided row per predicted step (group "psi") and there is no slack.
  Other row groups: "u", "du".
  """
  n, nu = Bd.shape
  ny = C.shape[0]
  Ae, Be, Ce = augmented_model(Ad, Bd, C)
  with np.errstate(over="ignore", invalid="ignore"):   # checked below, with the reason
    F, Phi = prediction_matrices(Ae, Be, Ce, p, m)
  _check_finite(p, Ad, F, Phi)
  soft = soft and psi_limit is not None
  ndu = m * nu
  nz = ndu + (1 if soft else 0)
  layout = ParameterLayout(n=n, ny=ny, nu=nu, p=p)
  ix, ixp, ir, iup, i1 = (layout.x.start, layout.x_prev.start, layout.ref.start,
                          layout.u_prev.start, layout.one)
  nw = layout.nw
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
  with np.errstate(over="ignore", invalid="ignore"):   # checked just below
    H = Phi.T @ Qbar @ Phi + Rbar + Su.T @ Rubar @ Su
    g = Phi.T @ Qbar @ E0 + Su.T @ Rubar @ U0
  _check_finite(p, Ad, H, g)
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
    idx = psi_rows(p, ny)
    Phi_psi, Y0_psi = Phi[idx], Y0[idx]
    if soft:
      inf_col = np.zeros((p, nw))
      inf_col[:, i1] = INF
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
      hi[0, i1] = INF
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
  return CondensedQP(P=P, A=A, Gq=Gq, Gl=Gl, Gu=Gu, Y0=Y0, Phi=Phi, rows=rows, layout=layout)


def psi_rows(p: int, ny: int) -> np.ndarray:
  """Indices of the predicted pitch psi(k+1..k+p) in Y (p,)."""
  return np.arange(p) * ny + PSI_ROW


def unconstrained_gain(qp: CondensedQP) -> np.ndarray:
  """K (2m, nw) with dU* = K w, the minimiser of a QP without constraint rows.

  dU* = -P^-1 q = -P^-1 Gq w: the same QP solved exactly, once for all w.
  """
  if qp.A.shape[0]:
    raise ValueError("unconstrained_gain: the QP has constraint rows")
  return np.ascontiguousarray(-np.linalg.solve(qp.P, qp.Gq)[:qp.ndu])


def soft_feasible_point(qp: CondensedQP, w: np.ndarray, *, u_limit: float | None,
                        psi_limit: float) -> np.ndarray:
  """A feasible z (nz,) of the soft-bounded QP at w: the first move brings
  u(k-1) within the input bound, no later move, eps just large enough.

  Rows other than "u" and the pitch rows (e.g. "du") are not guaranteed.
  """
  lay = qp.layout
  z = np.zeros(qp.nz)
  up = w[lay.u_prev]
  if u_limit is not None:
    z[:lay.nu] = np.clip(up, -u_limit, u_limit) - up
  idx = psi_rows(lay.p, lay.ny)
  psi = qp.Y0[idx] @ w + qp.Phi[idx] @ z[:qp.ndu]
  z[-1] = max(0.0, float(np.abs(psi).max()) - psi_limit) * (1 + 1e-9) + 1e-12
  return z


def check_conditioning(qp: CondensedQP, *, p: int, Ts: float) -> None:
  """Refuse a QP whose Hessian P is not numerically positive definite.

  The unstable pitch mode grows ~2.1x per period over the horizon, so the
  condensed Hessian's condition number grows geometrically with p (5.5e4 at
  p = 10, 2.5e14 at 25): past double precision no solver can honour the QP.
  Raises InputError naming p and Ts.
  """
  try:
    if not np.isfinite(qp.P).all():
      raise np.linalg.LinAlgError("non-finite Hessian")
    np.linalg.cholesky(qp.P)
  except np.linalg.LinAlgError:
    raise InputError(
        f"p = {p}: the condensed QP's Hessian (condition number "
        f"{np.linalg.cond(qp.P):.1e}) is not numerically positive definite for this "
        f"open-loop unstable model at Ts = {Ts:g} s; use a shorter prediction horizon") from None
