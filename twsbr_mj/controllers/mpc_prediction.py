"""The MPC's predictions: what the decision variables do to the future (pure NumPy).

Both formulations predict with Wang's velocity form (paper eqs. 9-12;
L. Wang, "Model Predictive Control System Design and Implementation Using
MATLAB", ch. 1-3): the ZOH-discretised model x_m(k+1) = A x_m(k) + B u(k),
y = C x_m, augmented with its outputs,

    x_a(k) = [dx_m(k); y(k)],   dx_m(k) = x_m(k) - x_m(k-1),
    x_a(k+1) = [[A, 0], [C A, I]] x_a(k) + [[B], [C B]] du(k),   y = [0, I] x_a.

They differ in what the decision variables v are:

* ``velocity`` (the paper's): v = the moves du(k..k+m-1) over the control
  horizon m, du = 0 beyond it. The open-loop prediction multiplies the
  unstable pitch mode (2.1x per period) into every column, so the condensed
  Hessian's condition number grows geometrically with p (5.5e4 at p = 10,
  m = 2; 1e21 at p = m = 30).
* ``prestabilised`` (dual mode, the closed-loop paradigm; Rossiter,
  "Model-Based Predictive Control", ch. 6): the prediction applies
  du(k+i) = -K (x_a(k+i) - [0; r(k+i+1)]) + c(k+i) with K the LQR of the
  velocity form (:mod:`.dare`) and v = the perturbations c(k..k+m-1)
  (c = 0 beyond, so the tail is the LQR). The predictions stay bounded at any
  horizon and the Hessian's condition number stays near 6.5 from N = 10 to
  60. A terminal cost, the LQR's cost-to-go from x_a(k+p), stands for the
  infinite tail. With m = p and no terminal cost both formulations pose the
  same problem (the map from c to du is one-to-one), which the tests use.

Every prediction is affine in the parameter vector w (:class:`ParameterLayout`)
and v: :class:`Prediction`. :mod:`.mpc_formulation` turns one into a QP.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twsbr_mj.controllers.dare import controllable_dare
from twsbr_mj.core.choices import MPC_FORMULATIONS
from twsbr_mj.core.errors import InputError

FORMULATIONS = MPC_FORMULATIONS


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
class Prediction:
  """The predicted trajectory, affine in w (nw,) and the decision v (nv,).

  Y = Y0 w + Yv v: outputs y(k+1..k+p) stacked (p ny,).
  DU = D0 w + Dv v: moves du(k..k+p-1) stacked (p nu,).
  E = T0 w + Tv v: the terminal error x_a(k+p) - [0; r(k+p)] (na,), weighted
  by ``terminal`` (na, na) in the cost, or None (no terminal cost).
  n_bounded: the leading steps whose input and move are bounded: m in the
  velocity form (u is held beyond m, so those rows bound every predicted
  input), p in the prestabilised one (the feedback moves u at every step).
  gain: the pre-stabilising feedback K (nu, na), or None.
  """

  formulation: str
  layout: ParameterLayout
  Y0: np.ndarray
  Yv: np.ndarray
  D0: np.ndarray
  Dv: np.ndarray
  T0: np.ndarray
  Tv: np.ndarray
  terminal: np.ndarray | None
  n_bounded: int
  gain: np.ndarray | None = None

  @property
  def nv(self) -> int:
    return self.Yv.shape[1]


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
    F[(i - 1) * ny : i * ny] = CA[i]
    for j in range(min(i, m)):
      Phi[(i - 1) * ny : i * ny, j * nu : (j + 1) * nu] = CA[i - 1 - j] @ Be
  return F, Phi


def check_finite(p: int, Ad: np.ndarray, *arrays: np.ndarray) -> None:
  """Refuse (InputError) a horizon whose predictions overflow a double."""
  if all(np.isfinite(a).all() for a in arrays):
    return
  growth = float(np.abs(np.linalg.eigvals(Ad)).max())
  raise InputError(
    f"p = {p}: the predictions over the horizon overflow (the model's largest "
    f"pole grows {growth:.3g}-fold per control period); use a shorter control "
    f"period Ts, a shorter horizon or formulation='prestabilised'"
  )


def _state_map(layout: ParameterLayout, C: np.ndarray) -> np.ndarray:
  """Tx (na, nw): x_a(k) = [x - x_prev; C x] = Tx w."""
  n, ny = layout.n, layout.ny
  Tx = np.zeros((n + ny, layout.nw))
  Tx[:n, layout.x] = np.eye(n)
  Tx[:n, layout.x_prev] = -np.eye(n)
  Tx[n:, layout.x] = C
  return Tx


def _target(layout: ParameterLayout, i: int) -> np.ndarray:
  """(na, nw): [0; r(k+i)] picked out of w, i = 1..p."""
  n, ny = layout.n, layout.ny
  R = np.zeros((n + ny, layout.nw))
  start = layout.ref.start + (i - 1) * ny
  R[n:, start : start + ny] = np.eye(ny)
  return R


def velocity_prediction(Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, *, p: int, m: int) -> Prediction:
  """The paper's prediction: v = dU over m moves, u held after (module docstring)."""
  n, nu = Bd.shape
  ny = C.shape[0]
  layout = ParameterLayout(n=n, ny=ny, nu=nu, p=p)
  Ae, Be, Ce = augmented_model(Ad, Bd, C)
  with np.errstate(over="ignore", invalid="ignore"):  # checked just below, with the reason
    F, Phi = prediction_matrices(Ae, Be, Ce, p, m)
    Y0 = F @ _state_map(layout, C)
  check_finite(p, Ad, Y0, Phi)
  nv = m * nu
  Dv = np.zeros((p * nu, nv))
  Dv[:nv] = np.eye(nv)
  na = n + ny
  return Prediction(
    "velocity",
    layout,
    Y0=Y0,
    Yv=Phi,
    D0=np.zeros((p * nu, layout.nw)),
    Dv=Dv,
    T0=np.zeros((na, layout.nw)),
    Tv=np.zeros((na, nv)),
    terminal=None,
    n_bounded=m,
  )


def prestabilised_prediction(
  Ad: np.ndarray,
  Bd: np.ndarray,
  C: np.ndarray,
  *,
  p: int,
  m: int,
  Qy: np.ndarray,
  R_du: np.ndarray,
  terminal_cost: bool = True,
) -> Prediction:
  """The dual-mode prediction: du = -K (x_a - [0; r]) + c, v = c over m steps.

  K and the terminal weight come from the velocity form's LQR with the MPC's
  own weights (Q = Ce' Qy Ce, R = R_du), solved on the controllable subspace
  (:func:`~twsbr_mj.controllers.dare.controllable_dare`). The terminal weight
  is P - Q: the cost-to-go from x_a(k+p) minus that state's stage cost, which
  the stage sum already counts.
  """
  n, nu = Bd.shape
  ny = C.shape[0]
  layout = ParameterLayout(n=n, ny=ny, nu=nu, p=p)
  nw, nv = layout.nw, m * nu
  Ae, Be, Ce = augmented_model(Ad, Bd, C)
  lqr = controllable_dare(Ae, Be, Ce.T @ Qy @ Ce, R_du)
  K = lqr.K
  # the state and each move as matrices acting on [w; v]
  X = np.hstack([_state_map(layout, C), np.zeros((n + ny, nv))])
  Y = np.zeros((p * ny, nw + nv))
  DU = np.zeros((p * nu, nw + nv))
  for i in range(p):
    target = np.hstack([_target(layout, i + 1), np.zeros((n + ny, nv))])
    du = -K @ (X - target)
    if i < m:
      du[:, nw + i * nu : nw + (i + 1) * nu] += np.eye(nu)
    X = Ae @ X + Be @ du
    Y[i * ny : (i + 1) * ny] = Ce @ X
    DU[i * nu : (i + 1) * nu] = du
  E = X - np.hstack([_target(layout, p), np.zeros((n + ny, nv))])
  terminal = None
  if terminal_cost:
    Q = Ce.T @ Qy @ Ce
    terminal = lqr.P - Q
    terminal = (terminal + terminal.T) / 2
  check_finite(p, Ad, Y, DU, E)
  return Prediction(
    "prestabilised",
    layout,
    Y0=Y[:, :nw],
    Yv=Y[:, nw:],
    D0=DU[:, :nw],
    Dv=DU[:, nw:],
    T0=E[:, :nw],
    Tv=E[:, nw:],
    terminal=terminal,
    n_bounded=p,
    gain=K,
  )
