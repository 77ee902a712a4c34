"""LQR state feedback tracking references on theta and phi.

Designed on the analytic model linearised at upright: ``dlqr`` on the
ZOH-discretised model at Ts (default: the design that is exact for a
controller applied once per period), or ``lqr`` on the continuous model
(``continuous=True``: the paper's design, applied at Ts). Both are
python-control's functions of those names, computed as it computes them
(:mod:`.dare`) without importing it.

Weights (``weights``): "paper", the paper's structure Q = diag(q_theta, q_psi,
1, 1, q_phi, 1), R = r I in radians and volts (DEFAULT_Q_DIAG, DEFAULT_R); or
"bryson", per-unit weights by Bryson's rule, Q_ii = 1 / x_max,i^2 and
R = I / u_max^2 (BRYSON_STATE_MAX, BRYSON_U_MAX). Explicit Q, R replace the
paper's weights; they cannot be combined with "bryson".

u = -K (x - x_r), x_r = [theta_r, 0, 0, 0, phi_r, 0], optionally clipped.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from twsbr_mj.controllers import dare
from twsbr_mj.controllers.base import (
  DEFAULT_TS,
  DesignError,
  StateFeedback,
  check_weight,
)
from twsbr_mj.core import validators
from twsbr_mj.core.choices import LQR_DESIGNS, LQR_WEIGHTS
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams, describe_changes

# Paper's structure Q = diag(q_theta, q_psi, 1, 1, q_phi, 1), R = r I, with the
# exponents inferred from the printed gains (SEED_NOTES.md). q_psi is not
# legible; README "LQR weights" shows the measurement behind this choice.
DEFAULT_Q_DIAG = (800.0, 1.0, 1.0, 1.0, 1e4, 1.0)
DEFAULT_R = 1e3

WEIGHTS = LQR_WEIGHTS
DESIGNS = LQR_DESIGNS  # the CLI's names for continuous=False / True
# Bryson's rule: the largest acceptable deviation of each state, in its own
# unit [rad, rad, rad/s, rad/s, rad, rad/s]: theta 1.25 rad (5 cm of travel at
# R = 4 cm), psi 0.01 rad (the paper's pitch interval), theta' 5 rad/s
# (0.2 m/s), psi' 0.5 rad/s, phi 0.1 rad, phi' 1 rad/s; and of the input [V]:
# the paper's 5 V limit. A choice, not a measurement (see README "LQR weights").
BRYSON_STATE_MAX = (1.25, 0.01, 5.0, 0.5, 0.1, 1.0)
BRYSON_U_MAX = 5.0


def bryson_weights(state_max=BRYSON_STATE_MAX, u_max: float = BRYSON_U_MAX) -> tuple[np.ndarray, np.ndarray]:
  """Bryson's per-unit weights: Q = diag(1 / state_max^2) (6, 6), R = I / u_max^2 (2, 2).

  state_max (6,) positive [state units], u_max [V] positive; otherwise a
  :class:`DesignError` naming the value.
  """
  try:
    xm = np.asarray(state_max, dtype=float)
  except (TypeError, ValueError):
    raise DesignError(f"state_max must be 6 positive numbers, got {state_max!r}") from None
  if xm.shape != (6,) or not np.all(np.isfinite(xm)) or not np.all(xm > 0):
    raise DesignError(f"state_max must be 6 positive finite numbers, got {state_max!r}")
  u_max = validators.positive("u_max", u_max, unit="V", error=DesignError)
  return np.diag(1.0 / xm**2), np.eye(2) / u_max**2


def design_weights(weights: str = "paper", *, Q=None, R=None) -> tuple[np.ndarray, np.ndarray]:
  """The (Q (6, 6), R (2, 2)) of ``weights`` ("paper" or "bryson", any case),
  with explicit Q, R replacing the paper's; checked (:func:`check_weight`)."""
  weights = validators.choice("weights", weights, WEIGHTS, error=DesignError)
  if weights == "bryson":
    if Q is not None or R is not None:
      raise DesignError("weights='bryson' sets Q and R itself; give Q, R only with weights='paper'")
    Q, R = bryson_weights()
  Q = check_weight("Q", DEFAULT_Q_DIAG if Q is None else Q, 6)
  R = check_weight("R", DEFAULT_R if R is None else R, 2)
  if np.min(np.linalg.eigvalsh(R)) <= 0:
    raise DesignError("R must be positive definite")
  return Q, R


@dataclasses.dataclass(frozen=True)
class LQRDesign:
  """Gain and Riccati solution. K (2, 6), S (6, 6), closed-loop poles E (6,)."""

  K: np.ndarray
  S: np.ndarray
  E: np.ndarray
  Q: np.ndarray
  R: np.ndarray
  continuous: bool
  weights: str = "paper"

  @property
  def label(self) -> str:
    """How it was designed, e.g. "dlqr, paper weights" or "continuous lqr, Bryson weights"."""
    how = "continuous lqr" if self.continuous else "dlqr"
    return f"{how}, {'Bryson' if self.weights == 'bryson' else 'paper'} weights"


def design_lqr(
  params: RobotParams,
  *,
  Ts: float = DEFAULT_TS,
  Q=None,
  R=None,
  continuous: bool = False,
  weights: str = "paper",
) -> LQRDesign:
  """The LQR gain for ``params``.

  Args:
    Ts: control period [s] (the ZOH model's period; unused if continuous).
    Q: state weight: scalar, (6,) diagonal or (6, 6). Default DEFAULT_Q_DIAG.
    R: input weight: scalar, (2,) diagonal or (2, 2). Default DEFAULT_R * I.
    continuous: design on the continuous model (the paper's way); the gain
      must still stabilise the ZOH model at Ts, where it is applied.
    weights: "paper" (Q, R above) or "bryson" (:func:`bryson_weights`;
      Q and R must then be None).

  Raises :class:`~twsbr_mj.controllers.base.DesignError` (an InputError) for
  bad options, and when no gain can be computed: the Riccati solver fails,
  or returns a gain that is not finite or a closed loop that is not stable
  (numerical failure, e.g. at Ts = 10 s where the unstable pole grows
  2e32-fold per period); the message names Ts, the fields that differ from
  the defaults and the solver's reason. The models' own refusals
  (:func:`twsbr_mj.robot.analytic.discretize`) pass through.
  """
  Ts = validators.seconds("Ts", Ts, error=DesignError)
  continuous = _flag("continuous", continuous)
  weights = validators.choice("weights", weights, WEIGHTS, error=DesignError)
  Q, R = design_weights(weights, Q=Q, R=R)
  if continuous:
    A, B, _ = analytic.linearize(params)
    solve = lambda: dare.lqr(A, B, Q, R)  # noqa: E731
  else:
    Ad, Bd, _ = analytic.discretize(params, Ts)
    solve = lambda: dare.dlqr(Ad, Bd, Q, R)  # noqa: E731
  why = None
  with np.errstate(all="ignore"), warnings.catch_warnings():
    warnings.simplefilter("ignore")  # an ill-conditioned solve warns; the checks below judge
    try:
      K, S, E = (np.asarray(v) for v in solve())
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as e:  # SciPy's failures
      why = f"the Riccati solver failed: {' '.join(str(e).split())}"
  if why is None:
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(S))):
      why = "the Riccati solver returned a gain that is not finite"
    elif (
      (np.max(E.real) > 1e-9 * max(1.0, np.max(np.abs(E)))) if continuous else (np.max(np.abs(E)) > 1 + 1e-9)
    ):
      why = "the Riccati solver returned a gain whose closed loop is unstable"
    elif continuous:
      # the gain is applied once per period: it must stabilise the ZOH model at Ts
      Ad, Bd, _ = analytic.discretize(params, Ts)
      rho = float(np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K))))
      if not rho < 1:
        raise DesignError(
          f"the continuous LQR design ({weights} weights) applied at "
          f"Ts = {Ts:.6g} s is unstable (closed-loop spectral radius "
          f"{rho:.3g} >= 1): use the dlqr design or a shorter Ts"
        )
  if why is not None:
    where = describe_changes(params, {} if continuous else {"Ts": f"{Ts:.6g} s"})
    grow = float(np.max(np.linalg.eigvals(analytic.linearize(params)[0]).real))
    if not continuous and grow * Ts > 3:
      why += f" (the unstable pole {grow:.3g} 1/s grows {math.exp(grow * Ts):.3g}-fold per control period)"
    raise DesignError(f"LQR design failed for {where}: {why}")
  return LQRDesign(K=K, S=S, E=E, Q=Q, R=R, continuous=continuous, weights=weights)


def _flag(name: str, value) -> bool:
  """A bool option (NumPy bools too); anything else is a DesignError naming it."""
  if isinstance(value, (bool, np.bool_)):
    return bool(value)
  raise DesignError(f"{name} must be True or False, got {validators.show(value)}")


class LQRController(StateFeedback):
  """State-feedback LQR, called once per control period.

  Args:
    params: robot parameters the gain is designed for.
    Ts: control period [s].
    Q, R, continuous, weights: see :func:`design_lqr`.
    u_limit: clip |u| to this many volts (None: no clipping by the controller;
      the motor driver still saturates at the supply voltage).
  """

  def __init__(
    self,
    params: RobotParams | None = None,
    *,
    Ts: float = DEFAULT_TS,
    Q=None,
    R=None,
    continuous: bool = False,
    weights: str = "paper",
    u_limit: float | None = None,
  ):
    self.params = params if params is not None else RobotParams()
    self.Ts = validators.seconds("Ts", Ts, error=DesignError)
    self.u_limit = validators.optional_positive("u_limit", u_limit, unit="V", error=DesignError)
    self.design = design_lqr(self.params, Ts=self.Ts, Q=Q, R=R, continuous=continuous, weights=weights)
    self.K = self.design.K

  @property
  def name(self) -> str:
    lim = f", |u|<={self.u_limit:g} V" if self.u_limit is not None else ""
    bryson = " (Bryson weights)" if self.design.weights == "bryson" else ""
    return f"LQR{' (continuous design)' if self.design.continuous else ''}{bryson}{lim}"

  def settings(self) -> dict:
    return {
      "type": "lqr",
      "Ts": self.Ts,
      "Q": self.design.Q.diagonal().tolist(),
      "R": self.design.R.diagonal().tolist(),
      "continuous": self.design.continuous,
      "weights": self.design.weights,
      "design": self.design.label,
      "u_limit": self.u_limit,
    }
