"""The MPC's settings: one frozen, validated record (:class:`MPCSettings`).

Every option of :class:`~twsbr_mj.controllers.mpc.MPCController` except the
robot, the prediction model and the solver's measurement knobs lives here. It
is checked once, on construction, and stored normalised (weights as full
matrices, limits as floats, the complete OSQP settings), so that
``dataclasses.replace`` re-validates and :meth:`MPCSettings.as_dict` is what
the log records.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Mapping
from typing import Any

import numpy as np

from twsbr_mj.controllers import mpc_memory, qp
from twsbr_mj.controllers.base import DEFAULT_TS, check_weight
from twsbr_mj.controllers.disturbance import DEFAULT_OBSERVER_POLE, DISTURBANCE_MODELS, check_pole
from twsbr_mj.controllers.mpc_formulation import MAX_CONDITION
from twsbr_mj.controllers.mpc_prediction import FORMULATIONS
from twsbr_mj.core import validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic

# The paper's settings (SEED_NOTES.md; also the MATLAB MPC Toolbox defaults);
# DEFAULT_TS, the paper's control period, comes from controllers.base.
DEFAULT_P = 10
DEFAULT_M = 2
DEFAULT_QY = 1.0
DEFAULT_R_DU = 0.1
# Penalty of the pitch slack: linear and quadratic weight. The linear weight
# is where the exact-penalty solver starts (qp.ExactSoftSolver raises it
# where a period shows it too small); the quadratic one is MATLAB's default
# ECR weight, 1e5 x the largest weight.
DEFAULT_SOFT_WEIGHTS = (1e5, 1e5)
# a "solved inaccurate" result is used (status INACCURATE) if its primal and
# dual residuals are below this; beyond it the period counts as FAILED.
DEFAULT_INACCURATE_TOL = 1e-3
SOLVERS = ("auto",) + qp.BACKENDS

Matrix = tuple[tuple[float, ...], ...]


@dataclasses.dataclass(frozen=True)
class MPCSettings:
  """The MPC's options, validated on construction (InputError naming the field).

  Attributes (as given -> as stored):
    Ts: control period [s] (paper 0.1).
    p: prediction horizon [periods] (paper 10); also the reference preview.
    m: control horizon [periods] (paper 2), 1 <= m <= p: the number of moves
      (velocity form) or of perturbations c (prestabilised form) optimised.
    formulation: "velocity" (the paper's: the moves du are the decision
      variables) or "prestabilised" (du = -K x_a + c, c optimised; well
      conditioned at any horizon; :mod:`.mpc_prediction`).
    terminal_cost: prestabilised form only: add the LQR's cost-to-go at the
      end of the horizon (True) or not.
    Qy: output weight on y = [theta, psi, phi]: scalar, (3,) or (3, 3) ->
      (3, 3) nested tuple; symmetric positive semi-definite.
    R_du: input-move weight: scalar, (2,) or (2, 2) -> (2, 2); positive definite.
    R_u: input weight towards ``u_target``: scalar, (2,) or (2, 2) -> (2, 2).
    u_target: (2,) input target [V]; None -> (0, 0).
    u_limit: hard bound |u| <= u_limit [V] (None: none).
    du_limit: hard bound |du| <= du_limit [V per period] (None: none).
    psi_limit: soft bound |psi| <= psi_limit [rad] at the predicted
      instants (None: none).
    psi_backoff: fraction 0 <= b < 1 by which the predicted pitch bound is
      tightened, psi_limit (1 - b), so that the pitch also stays within
      psi_limit between the control instants and under model mismatch.
    soft_weights: (linear >= 0, quadratic > 0) penalty of the pitch slack.
    disturbance: what the prediction takes the disturbance to be
      (:mod:`.disturbance`): "implicit" (the velocity form's own, read off
      x(k) - x(k-1) on all six states; the paper's), "observer" (an explicit
      input-disturbance observer, two states with pole ``observer_pole``)
      or "none" (the nominal model alone: not offset-free).
    observer_pole: the observer's error pole per period, in [0, 1).
    solver: "auto" (closed form when there is no constraint, else
      :data:`~twsbr_mj.controllers.qp.DEFAULT_BACKEND`), "daqp" or "osqp"
      (that backend even without constraints).
    osqp_settings, daqp_settings: overrides of the backend's defaults
      (:data:`~twsbr_mj.controllers.qp.DEFAULT_OSQP_SETTINGS`,
      ``DEFAULT_DAQP_SETTINGS``) -> the complete settings, read-only.
    max_condition: the conditioning guard: a QP whose Hessian's condition
      number exceeds this is refused (InputError naming the number).
    inaccurate_tol: largest primal/dual residual of a "solved inaccurate"
      result that is still applied (status INACCURATE).
    max_memory: [bytes] the memory guard: settings whose controller would
      need more (:meth:`memory_estimate`, :mod:`.mpc_memory`) are refused
      here, before anything is built (:class:`~.mpc_memory.MPCSizeError`
      naming the horizons, the size and the limit); default
      :data:`~.mpc_memory.DEFAULT_MAX_MEMORY` (2 GiB).

  Compares by value; not hashable (``osqp_settings`` is a mapping).
  """

  Ts: float = DEFAULT_TS
  p: int = DEFAULT_P
  m: int = DEFAULT_M
  Qy: Any = DEFAULT_QY
  R_du: Any = DEFAULT_R_DU
  R_u: Any = 0.0
  u_target: Any = None
  u_limit: float | None = None
  du_limit: float | None = None
  psi_limit: float | None = None
  psi_backoff: float = 0.0
  soft_weights: tuple[float, float] = DEFAULT_SOFT_WEIGHTS
  formulation: str = "velocity"
  terminal_cost: bool = True
  disturbance: str = "implicit"
  observer_pole: float = DEFAULT_OBSERVER_POLE
  solver: str = "auto"
  osqp_settings: Mapping | None = None
  daqp_settings: Mapping | None = None
  inaccurate_tol: float = DEFAULT_INACCURATE_TOL
  max_condition: float = MAX_CONDITION
  max_memory: float = mpc_memory.DEFAULT_MAX_MEMORY

  def __post_init__(self):
    def put(name, value):  # frozen: the normalised value replaces the given one
      object.__setattr__(self, name, value)

    put("Ts", validators.seconds("Ts", self.Ts))
    put("p", validators.positive_int("p", self.p))
    put("m", validators.positive_int("m", self.m))
    if self.m > self.p:
      raise InputError(
        f"control horizon m = {self.m!r} must not exceed the prediction horizon p = {self.p!r}"
      )
    put("Qy", _weight("Qy", self.Qy, analytic.NY))
    put("R_du", _weight("R_du", self.R_du, analytic.NU, definite=True))
    put("R_u", _weight("R_u", self.R_u, analytic.NU))
    put("u_target", _volts("u_target", self.u_target))
    put("u_limit", validators.optional_positive("u_limit", self.u_limit, unit="V"))
    put("du_limit", validators.optional_positive("du_limit", self.du_limit, unit="V per period"))
    put("psi_limit", validators.optional_positive("psi_limit", self.psi_limit, unit="rad"))
    backoff = validators.non_negative("psi_backoff", self.psi_backoff)
    if backoff >= 1:
      raise InputError(f"psi_backoff must be a fraction in [0, 1), got {self.psi_backoff!r}")
    put("psi_backoff", backoff)
    put("formulation", validators.choice("formulation", self.formulation, FORMULATIONS))
    put("disturbance", validators.choice("disturbance", self.disturbance, DISTURBANCE_MODELS))
    put("observer_pole", check_pole("observer_pole", self.observer_pole))
    if not isinstance(self.terminal_cost, bool):
      raise InputError(f"terminal_cost must be true or false, got {self.terminal_cost!r}")
    lin, quad = _pair("soft_weights", self.soft_weights)
    put(
      "soft_weights",
      (
        validators.non_negative("soft_weights[0] (linear)", lin),
        validators.positive("soft_weights[1] (quadratic)", quad),
      ),
    )
    put("solver", validators.choice("solver", self.solver, SOLVERS))
    put("osqp_settings", types.MappingProxyType(qp.osqp_settings(self.osqp_settings)))
    put("daqp_settings", types.MappingProxyType(qp.daqp_settings(self.daqp_settings)))
    put("inaccurate_tol", validators.positive("inaccurate_tol", self.inaccurate_tol))
    put("max_condition", validators.positive("max_condition", self.max_condition))
    put("max_memory", validators.positive("max_memory", self.max_memory, unit="bytes"))
    # last: the estimate needs the horizons, the formulation, the bounds and the solver
    mpc_memory.check(**self._size(), max_memory=self.max_memory)

  @property
  def predicted_psi_limit(self) -> float | None:
    """The pitch bound the prediction keeps [rad]: psi_limit (1 - psi_backoff)."""
    return None if self.psi_limit is None else self.psi_limit * (1.0 - self.psi_backoff)

  def memory_estimate(self) -> mpc_memory.MemoryEstimate:
    """The memory the controller of these settings allocates (:func:`.mpc_memory.estimate`)."""
    return mpc_memory.estimate(**self._size())

  def _size(self) -> dict:
    return {
      "p": self.p,
      "m": self.m,
      "formulation": self.formulation,
      "solver": self.solver,
      "u_limit": self.u_limit is not None,
      "du_limit": self.du_limit is not None,
      "psi_limit": self.psi_limit is not None,
    }

  def as_dict(self) -> dict:
    """Every field as plain JSON types (lists, dicts, floats, None)."""
    return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}


def _weight(name: str, value, size: int, *, definite: bool = False) -> Matrix:
  try:
    arr = np.asarray(value, dtype=float)
  except (TypeError, ValueError):
    raise InputError(f"{name} must be a number or an array of numbers, got {value!r}") from None
  try:
    w = check_weight(name, arr, size)
  except ValueError as e:  # one exception type for every bad setting
    raise InputError(str(e)) from None
  # R_du makes the QP strictly convex in the moves (positive definite Hessian)
  if definite and np.min(np.linalg.eigvalsh(w)) <= 0:
    raise InputError(f"{name} must be positive definite, got {value!r}")
  return tuple(tuple(float(v) for v in row) for row in w)


def _pair(name: str, value) -> tuple:
  if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
    raise InputError(f"{name} must be a pair of numbers, got {value!r}")
  return tuple(value)


def _volts(name: str, value) -> tuple[float, float]:
  if value is None:
    return (0.0, 0.0)
  if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != analytic.NU:
    raise InputError(f"{name} must be 2 finite volts [v_l, v_r], got {value!r}")
  v_l, v_r = (validators.finite(f"{name}[{i}]", v) for i, v in enumerate(value))
  return (v_l, v_r)


def _plain(value):
  if isinstance(value, (tuple, list)):
    return [_plain(v) for v in value]
  if isinstance(value, Mapping):
    return {k: _plain(v) for k, v in value.items()}
  return value
