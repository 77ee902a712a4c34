"""LQ preview tracker: the optimal LQ controller for a reference known ``preview`` periods ahead.

The LQR's fair counterpart of the MPC in the unconstrained case: the same
reference preview (default the MPC's p = 10 periods), the LQR's weights and
ZOH model, no constraints. For the discrete model x+ = A x + B u (ZOH at Ts)
it minimises

    sum_{k >= 0} (x_k - r_k)' Q (x_k - r_k) + u_k' R u_k

where r_k is the full-state set point of the output reference
(:func:`~twsbr_mj.controllers.base.reference_state`), known for r_{k+1} ..
r_{k+N} (N = preview) and assumed to stay at r_{k+N} after. With S, K of the
DARE (:func:`twsbr_mj.controllers.lqr.design_lqr`, ``dlqr``), A_c = A - B K
and G = (R + B' S B)^-1 B', the optimum is (dynamic programming, the value
function x' S x - 2 v_k' x + const):

    u_k = -K x_k + G v_{k+1},   v_j = A_c' v_{j+1} + Q r_j  (j = k+N-1 .. k+1),
    v_{k+N} = (I - A_c')^-1 Q r_{k+N}

(the stationary costate of a constant reference; = S r_{k+N} when r_{k+N} is
an equilibrium with u = 0, as every set point with zero pitch is). Unrolled:
u_k = -K x_k + sum_j F_j r_{k+j}, with the gains F_j precomputed, so a call
is one (2, 6 + 3N) matrix-vector product. preview = 0 is the LQR.
"""

from __future__ import annotations

import time

import numpy as np

from twsbr_mj.controllers.base import DEFAULT_TS, ControlInfo, DesignError, clip_input, reference_state
from twsbr_mj.controllers.lqr import design_lqr
from twsbr_mj.controllers.mpc_settings import DEFAULT_P
from twsbr_mj.core import validators
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

# rows of the full state that an output reference [theta, psi, phi] sets (reference_state)
_OUTPUT_TO_STATE = np.stack([reference_state(e) for e in np.eye(3)], axis=1)  # (6, 3)


def preview_gains(
  A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, S: np.ndarray, K: np.ndarray, preview: int
) -> np.ndarray:
  """The feedforward gains F (preview, nu, nx): u_k = -K x_k + sum_j F[j-1] r_{k+j}.

  A (nx, nx), B (nx, nu) the discrete model; Q (nx, nx), R (nu, nu) the
  weights; S (nx, nx), K (nu, nx) their DARE solution and gain; preview N >= 0
  (N = 0: no gains, the LQR applies -K (x - r_k) instead).
  """
  nx = A.shape[0]
  Ac = A - B @ K
  G = np.linalg.solve(R + B.T @ S @ B, B.T)  # (nu, nx)
  tail = np.linalg.solve(np.eye(nx) - Ac.T, Q)  # v for a constant reference
  F = np.empty((preview, B.shape[1], nx))
  M = G.copy()  # G (Ac')^(j-1)
  for j in range(preview):
    F[j] = M @ (tail if j == preview - 1 else Q)
    M = M @ Ac.T
  return F


class LQTracker:
  """Unconstrained LQ tracker with reference preview, called once per period.

  Args:
    params: robot parameters (the analytic model linearised at upright).
    Ts: control period [s] (ZOH model; the design is ``dlqr``).
    preview: periods of reference it reads ahead (>= 0; default the MPC's p).
    Q, R, weights: the LQR's (:func:`twsbr_mj.controllers.lqr.design_lqr`).
    u_limit: clip |u| to this many volts (None: no clipping).

  Bad options raise :class:`~twsbr_mj.controllers.base.DesignError`.
  """

  def __init__(
    self,
    params: RobotParams | None = None,
    *,
    Ts: float = DEFAULT_TS,
    preview: int = DEFAULT_P,
    Q=None,
    R=None,
    weights: str = "paper",
    u_limit: float | None = None,
  ):
    self.params = params if params is not None else RobotParams()
    self.Ts = validators.seconds("Ts", Ts, error=DesignError)
    self.preview = validators.positive_int("preview", preview, minimum=0, error=DesignError)
    self.u_limit = validators.optional_positive("u_limit", u_limit, unit="V", error=DesignError)
    self.design = design_lqr(self.params, Ts=self.Ts, Q=Q, R=R, weights=weights)
    Ad, Bd, _ = analytic.discretize(self.params, self.Ts)
    d = self.design
    self.K = d.K
    F = preview_gains(Ad, Bd, d.Q, d.R, d.S, d.K, self.preview)  # (N, 2, 6)
    # on the output references: (2, 3N), applied to ref[1:].ravel()
    self.F = np.concatenate([f @ _OUTPUT_TO_STATE for f in F], axis=1) if self.preview else np.zeros((2, 0))

  @property
  def name(self) -> str:
    lim = f", |u|<={self.u_limit:g} V" if self.u_limit is not None else ""
    bryson = ", Bryson weights" if self.design.weights == "bryson" else ""
    return f"LQ tracker (preview {self.preview}{bryson}){lim}"

  def settings(self) -> dict:
    return {
      "type": "lq_tracker",
      "Ts": self.Ts,
      "preview": self.preview,
      "Q": self.design.Q.diagonal().tolist(),
      "R": self.design.R.diagonal().tolist(),
      "weights": self.design.weights,
      "design": self.design.label,
      "u_limit": self.u_limit,
    }

  def reset(self) -> None:
    pass  # stateless

  def __call__(self, t: float, x: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, ControlInfo]:
    t0 = time.perf_counter()
    if self.preview:
      u = self.F @ ref[1 : self.preview + 1].ravel() - self.K @ x
    else:
      u = -self.K @ (x - reference_state(ref[0]))
    u, sat = clip_input(u, self.u_limit)
    return u, ControlInfo(solve_time=time.perf_counter() - t0, saturated=sat)
