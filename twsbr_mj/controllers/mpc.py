"""The MPC, called once per control period (protocol in :mod:`.base`).

The MPC is split into rooms with one job each:

* :mod:`.mpc_settings`: :class:`MPCSettings`, every option validated once,
  and the paper's defaults;
* :mod:`.mpc_prediction`: the two formulations' predictions, affine in
  w = [x, x_prev, r(k+1..k+p), u_prev, 1] and the decision variables: the
  paper's velocity form (the moves are decided) and the prestabilised dual
  mode form (perturbations of the velocity form's LQR are decided);
  :mod:`.dare` solves that LQR on the controllable subspace;
* :mod:`.mpc_formulation`: cost and constraints condensed into one QP whose
  data are linear in w, and the conditioning guard; NumPy only;
* :mod:`.qp`: turning that QP into its minimiser each period (DAQP or OSQP
  stages, the closed form, the exact soft pitch bound);
* this module: :class:`MPCController`, which keeps the memory the velocity
  form needs (:class:`MPCState`), fills w, applies the first move within
  the hard bounds and falls back on the previous plan when the solve fails.

How each period's QP is solved (built once; per period one matrix-vector
product gives its gradient and bounds):

* no constraint: the minimiser is linear in w and applied in closed form
  (``solver="auto"``; the same QP solved exactly); a named backend solves it
  anyway;
* input/move bounds: one solve by the backend (DAQP by default), warm-started;
* a pitch bound: the hard-bounded QP first; if it is infeasible the soft QP,
  whose slack is certified to be the least achievable violation
  (:class:`~twsbr_mj.controllers.qp.ExactSoftSolver`). Either way the result
  is the exact soft QP's minimiser.

The velocity form needs x(k-1) and u(k-1): the controller remembers the state
and input of its previous call; on its first call after ``reset()`` it takes
dx_m = 0 and u(k-1) = 0. With an explicit disturbance model
(``disturbance = "observer"`` or ``"none"``, :mod:`.disturbance`) the x(k-1)
it gives the velocity form is the one the model makes consistent with x(k),
and it remembers the observer's estimate too. :meth:`MPCController.solve` is
the same step with that memory passed in and returned instead of kept.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import numpy as np

from twsbr_mj.controllers.base import DEFAULT_TS, ControlInfo
from twsbr_mj.controllers.disturbance import InputDisturbanceObserver
from twsbr_mj.controllers.mpc_formulation import PSI_ROW, CondensedQP, build_condensed_qp, check_conditioning
from twsbr_mj.controllers.mpc_prediction import (
  augmented_model,
  prediction_matrices,
  prestabilised_prediction,
  velocity_prediction,
)
from twsbr_mj.controllers.mpc_settings import (
  DEFAULT_INACCURATE_TOL,
  DEFAULT_M,
  DEFAULT_P,
  DEFAULT_QY,
  DEFAULT_R_DU,
  DEFAULT_SOFT_WEIGHTS,
  MPCSettings,
)
from twsbr_mj.controllers.qp import (
  DEFAULT_BACKEND,
  DEFAULT_OSQP_SETTINGS,
  ClosedForm,
  DirectSolver,
  ExactSoftSolver,
  make_stage,
)
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

__all__ = [
  "DEFAULT_TS",
  "DEFAULT_P",
  "DEFAULT_M",
  "DEFAULT_QY",
  "DEFAULT_R_DU",
  "DEFAULT_SOFT_WEIGHTS",
  "DEFAULT_INACCURATE_TOL",
  "DEFAULT_OSQP_SETTINGS",
  "PSI_ROW",
  "PSI_TOL",
  "CondensedQP",
  "augmented_model",
  "prediction_matrices",
  "build_condensed_qp",
  "MPCSettings",
  "MPCState",
  "MPCStep",
  "MPCController",
]

# a hard-stage solution is accepted if its predicted pitch exceeds the bound
# by at most this fraction of the bound (else the soft QP is solved)
PSI_TOL = 1e-3


# u(k-1) before the first call; shared by every fresh MPCState, hence read-only
_NO_INPUT = np.zeros(analytic.NU)
_NO_INPUT.flags.writeable = False
_FLOAT = np.dtype(float)


class MPCState(NamedTuple):
  """What the controller remembers from one period to the next (immutable;
  a NamedTuple, cheap to make once per period; its arrays are not to be
  written to).

  Attributes:
    x_prev: (6,) the state at the previous call, or None before the first
      call (then x(k-1) = x(k): dx_m = 0).
    u_prev: (2,) the input the motors got at the previous call [V]: the controller's
      output within the driver's supply clip +-v_supply (0 before the first call).
    plan: (m, 2) the last accepted decision variables v: the moves dU [V per
      period] of the velocity form, the perturbations c of the prestabilised
      one; or None if no solve has been accepted yet.
    next_move: the row of ``plan`` that stands first if this period's solve
      fails (the plan is followed, shifted, from there).
    d_hat: (2,) the input-disturbance estimate [V] (``disturbance =
      "observer"``; 0 otherwise).
  """

  x_prev: np.ndarray | None = None
  u_prev: np.ndarray = _NO_INPUT
  plan: np.ndarray | None = None
  next_move: int = 0
  d_hat: np.ndarray = _NO_INPUT


class MPCStep(NamedTuple):
  """One period's outcome (:meth:`MPCController.solve`).

  Attributes:
    u: (2,) the input to apply [V], within the hard bounds.
    info: the :class:`ControlInfo` the controller reports.
    plan: (m, 2) the decision variables being followed: this solve's, or
      the previous plan on a failure (None if there is none).
    z: the minimiser of the controller's QP, [v (2m), eps (1, with a pitch
      bound)] (nz,), or None when the solve failed. In closed form z = v;
      when the hard stage gave the result eps = 0. ``plan`` is a view of it.
    stage: index of the solver stage that gave z (None in closed form or on
      failure), counted in ``MPCController.stage_counts``.
    state: the memory for the next period.
  """

  u: np.ndarray
  info: ControlInfo
  plan: np.ndarray | None
  z: np.ndarray | None
  stage: int | None
  state: MPCState


class MPCController:
  """The MPC (module docstring), called once per control period.

  Args:
    params: robot parameters the prediction model is built from.
    config: the options as an :class:`MPCSettings` (default: the paper's);
      keyword ``options`` replace its fields (``dataclasses.replace``).
    model: (Ad (6, 6), Bd (6, 2)) prediction model instead of the one
      discretised from ``params`` (e.g. a deliberately mismatched model).
    precondition, osqp_extension: measurement knobs of the OSQP stages
      (:class:`~twsbr_mj.controllers.qp.OSQPStage`); not settings of the MPC.
    **options: fields of :class:`MPCSettings`.

  Attributes:
    config: the :class:`MPCSettings` (``settings()`` is its record for the log).
    Ad (6, 6), Bd (6, 2), C (3, 6): the prediction model.
    prediction: the :class:`~twsbr_mj.controllers.mpc_prediction.Prediction`.
    qp: the :class:`CondensedQP` the controller solves (soft pitch bound if any).
    hard_qp: the same QP with the pitch bound hard (None without a pitch bound).
    condition: the condition number of its Hessian (the guard's figure).
    closed_form: True if that QP is solved in closed form.
    qp_solver: what solves it each period (:mod:`~twsbr_mj.controllers.qp`:
      ``ClosedForm``, ``DirectSolver`` or ``ExactSoftSolver``).
    stage_counts: per solver stage, the periods it gave the result since
      ``reset()`` ([] in closed form; with a pitch bound [hard, soft]).
  """

  def __init__(
    self,
    params: RobotParams | None = None,
    *,
    config: MPCSettings | None = None,
    model: tuple[np.ndarray, np.ndarray] | None = None,
    precondition: bool = True,
    osqp_extension: bool = True,
    **options,
  ):
    if config is not None and not isinstance(config, MPCSettings):
      raise TypeError(f"config must be an MPCSettings, got {type(config).__name__}")
    if config is None:
      config = MPCSettings(**options)
    elif options:
      config = dataclasses.replace(config, **options)
    self.config = cfg = config
    self.params = params if params is not None else RobotParams()
    self.Ad, self.Bd, self.C = Ad, Bd, C = _prediction_model(self.params, cfg.Ts, model)
    Qy, R_du = np.array(cfg.Qy), np.array(cfg.R_du)
    if cfg.formulation == "prestabilised":
      self.prediction = prestabilised_prediction(
        Ad, Bd, C, p=cfg.p, m=cfg.m, Qy=Qy, R_du=R_du, terminal_cost=cfg.terminal_cost
      )
    else:
      self.prediction = velocity_prediction(Ad, Bd, C, p=cfg.p, m=cfg.m)
    build = functools.partial(
      build_condensed_qp,
      self.prediction,
      Qy=Qy,
      R_du=R_du,
      R_u=np.array(cfg.R_u),
      u_target=np.array(cfg.u_target),
      u_limit=cfg.u_limit,
      du_limit=cfg.du_limit,
      psi_limit=cfg.predicted_psi_limit,
      soft_weights=cfg.soft_weights,
    )
    self.qp = build(soft=True)
    # the same QP with the pitch bound hard: the exact soft bound's first stage
    self.hard_qp = build(soft=False) if cfg.psi_limit is not None else None
    self.condition = check_conditioning(self.qp, p=cfg.p, m=cfg.m, Ts=cfg.Ts, limit=cfg.max_condition)
    self.closed_form = cfg.solver == "auto" and self.qp.A.shape[0] == 0
    self.backend = DEFAULT_BACKEND if cfg.solver == "auto" else cfg.solver
    self.qp_solver = self._make_solver(precondition=precondition, extension=osqp_extension)
    lay = self.qp.layout
    self._ix, self._ixp, self._ir, self._iup = lay.x, lay.x_prev, lay.ref, lay.u_prev
    self._w = np.zeros(lay.nw)  # scratch for w: all but the trailing 1 is rewritten each solve
    self._w[lay.one] = 1.0
    self._nv = self.qp.nv
    self._M0, self._Mv = self.qp.M0, self.qp.Mv
    # the applied move is the first decision (velocity form) or the feedback plus it
    self._feedback = self.qp.formulation == "prestabilised"
    self._ref_shape = (cfg.p + 1, analytic.NY)
    self._v_supply = float(self.params.v_supply)  # [V] the driver's clip: u(k-1) is within it
    # the explicit disturbance model (None: the velocity form's implicit one)
    self.observer = None
    if cfg.disturbance != "implicit":
      self.observer = InputDisturbanceObserver(
        Ad, Bd, pole=cfg.observer_pole, estimate=cfg.disturbance == "observer"
      )
    self.reset()

  def _make_solver(self, *, precondition: bool, extension: bool):
    cfg = self.config
    if self.closed_form:
      return ClosedForm(self.qp)
    stage = functools.partial(
      make_stage,
      self.backend,
      daqp=cfg.daqp_settings,
      osqp=cfg.osqp_settings,
      inaccurate_tol=cfg.inaccurate_tol,
      precondition=precondition,
      extension=extension,
    )
    if cfg.psi_limit is None:
      return DirectSolver(stage(self.qp))
    hard = self.hard_qp
    rows = hard.rows["psi"]
    return ExactSoftSolver(
      stage(hard, relax_rows=rows),
      stage(self.qp),
      psi_rows=rows,
      tol=PSI_TOL * cfg.predicted_psi_limit,
      linear_weight=cfg.soft_weights[0],
    )

  # --- the protocol and its record ---------------------------------------------------

  @property
  def Ts(self) -> float:
    return self.config.Ts

  @property
  def preview(self) -> int:
    return self.config.p

  @property
  def p(self) -> int:
    return self.config.p

  @property
  def m(self) -> int:
    return self.config.m

  @property
  def u_limit(self) -> float | None:
    return self.config.u_limit

  @property
  def du_limit(self) -> float | None:
    return self.config.du_limit

  @property
  def psi_limit(self) -> float | None:
    return self.config.psi_limit

  @property
  def name(self) -> str:
    cfg = self.config
    parts = []
    if cfg.u_limit is not None:
      parts.append(f"|u|<={cfg.u_limit:g} V")
    if cfg.du_limit is not None:
      parts.append(f"|du|<={cfg.du_limit:g} V")
    if cfg.psi_limit is not None:
      parts.append(f"|psi|<={cfg.psi_limit:g} rad")
      if cfg.psi_backoff:
        parts[-1] += f" ({cfg.psi_backoff * 100:g}% back-off)"
    if cfg.disturbance == "observer":
      parts.append(f"disturbance observer (pole {cfg.observer_pole:g})")
    elif cfg.disturbance == "none":
      parts.append("no disturbance model")
    if cfg.formulation == "prestabilised":
      horizon = f" pre-stabilised N={cfg.p}" + ("" if cfg.m == cfg.p else f" m={cfg.m}")
      if not cfg.terminal_cost:
        horizon += " no terminal cost"
    else:
      horizon = "" if (cfg.p, cfg.m) == (DEFAULT_P, DEFAULT_M) else f" p={cfg.p} m={cfg.m}"
    return f"MPC{horizon}" + (f", {', '.join(parts)}" if parts else "")

  def settings(self) -> dict:
    """The log's record: :meth:`MPCSettings.as_dict` (``MPCSettings(**its
    fields)`` rebuilds the config), ``type``, ``solved_by`` ("closed form",
    "daqp" or "osqp", with a pitch bound "... + exact soft bound") and
    ``hessian_condition`` (the conditioning guard's figure)."""
    if self.closed_form:
      how = "closed form"
    else:
      how = self.backend + ("" if self.config.psi_limit is None else " + exact soft bound")
    return {"type": "mpc", **self.config.as_dict(), "solved_by": how, "hessian_condition": self.condition}

  @property
  def penalty_escalations(self) -> int:
    """Times since ``reset()`` the soft bound's penalty was raised to stay exact."""
    return getattr(self.qp_solver, "escalations", 0)

  def reset(self) -> None:
    self._state = MPCState()
    self._z = np.zeros(self.qp.nz)
    self.qp_solver.setup()
    self.stage_counts = [0] * self.qp_solver.n_stages

  def __call__(
    self, t: float, x: np.ndarray, ref: np.ndarray, *, disturbance: np.ndarray | None = None
  ) -> tuple[np.ndarray, ControlInfo]:
    """The protocol's call; ``disturbance``: (2,) [V] the input disturbance to
    predict with, given by the caller (``disturbance = "none"`` only: the tube
    MPC's planner gets the tube's estimate)."""
    state = self._state
    if disturbance is not None:
      if self.config.disturbance != "none":
        raise InputError(
          f"an input disturbance is given by the caller only with disturbance = 'none', "
          f"not {self.config.disturbance!r}"
        )
      state = state._replace(d_hat=np.asarray(disturbance, dtype=float))
    step = self.solve(state, x, ref)
    self._state = step.state
    if step.stage is not None:
      self.stage_counts[step.stage] += 1
    if step.z is not None:
      self._z = step.z
    return step.u, step.info

  # --- the step itself ---------------------------------------------------------------

  def solve(self, state: MPCState, x: np.ndarray, ref: np.ndarray) -> MPCStep:
    """One period from ``state``, without touching the controller's memory.

    x (6,) the state now; ref (p + 1, 3) the reference [theta, psi, phi] at
    t, t + Ts, ..., t + p Ts (row 0 unused). The solver stages keep their
    warm starts between calls (``reset()`` drops them), which moves the
    answer only within the solver's tolerance.
    """
    if ref.shape != self._ref_shape:
      raise InputError(
        f"ref must have shape {self._ref_shape} (preview + 1 rows of [theta, psi, phi]), got {ref.shape}"
      )
    cfg = self.config
    w = self._w
    up = state.u_prev  # the controller's own states hold float arrays: no conversion
    if type(up) is not np.ndarray or up.dtype != _FLOAT:
      up = np.asarray(up, dtype=float)
    w[self._ix] = x
    d_hat = state.d_hat
    obs = self.observer
    if obs is None or state.x_prev is None:  # the velocity form's own: dx_m = x(k) - x(k-1)
      w[self._ixp] = x if state.x_prev is None else state.x_prev
    else:  # the x(k-1) consistent with the model and the input disturbance
      d_hat, w[self._ixp] = obs.step(d_hat, x, state.x_prev, up)
    w[self._ir] = ref[1:].ravel()
    w[self._iup] = up
    res = self.qp_solver.solve(w)
    z = res.z
    if z is not None:
      v = z[: self._nv]
      plan = v.reshape(cfg.m, analytic.NU)
      du = np.dot(self._M0, w) + np.dot(self._Mv, v) if self._feedback else plan[0]
      next_move = 1
    else:
      # follow the previous plan from the row due now (velocity form: its
      # move, u held once it is used up; prestabilised: the feedback plus
      # its perturbation, the bare feedback after it)
      plan, j = state.plan, state.next_move
      next_move = j + 1
      if self._feedback:
        v = np.zeros(self._nv)
        if plan is not None and j < cfg.m:
          v[: self._nv - j * analytic.NU] = plan[j:].ravel()
        du = np.dot(self._M0, w) + np.dot(self._Mv, v)
      else:
        du = plan[j] if plan is not None and j < cfg.m else _NO_INPUT
    # applied input: u(k-1) + du within the hard bounds. The tests on Python floats
    # (one tolist each), not on NumPy scalars: in an episode, with the caches cold after
    # the physics steps, every NumPy operation costs several times its warm time
    saturated = False
    lim = cfg.du_limit
    if lim is not None:
      d0, d1 = du.tolist()
      if abs(d0) > lim or abs(d1) > lim:
        du = np.clip(du, -lim, lim)
        saturated = True
    u = up + du
    u0, u1 = u.tolist()
    lim = cfg.u_limit
    if lim is not None and (abs(u0) > lim or abs(u1) > lim):
      np.clip(u, -lim, lim, out=u)
      saturated = True
      u0, u1 = u.tolist()
    info = ControlInfo(
      status=res.status, solve_time=res.solve_time, iterations=res.iterations, saturated=saturated
    )
    # copies: the caller may reuse its x buffer and change the u it was given. u(k-1) is
    # what the motors got: the command within the driver's supply clip (runner), not beyond
    vs = self._v_supply
    held = u.copy() if (abs(u0) <= vs and abs(u1) <= vs) else np.clip(u, -vs, vs)
    nxt = MPCState(np.array(x, dtype=float), held, plan, next_move, d_hat)
    return MPCStep(u, info, plan, z, res.stage, nxt)

  # --- what the memory holds -----------------------------------------------------------

  @property
  def state(self) -> MPCState:
    """The memory the next call starts from (immutable)."""
    return self._state

  @property
  def last_input(self) -> np.ndarray:
    """u(k-1) the controller remembers, (2,) [V]."""
    return self._state.u_prev.copy()

  def plan(self) -> np.ndarray:
    """The last accepted moves dU, shape (m, 2) [V per period] (0 before any)."""
    plan = self._state.plan
    return np.zeros((self.config.m, analytic.NU)) if plan is None else plan.copy()

  def solution(self) -> np.ndarray:
    """The minimiser z (nz,) of the controller's QP at the last accepted
    solve (0 before any); see :attr:`MPCStep.z`."""
    return self._z.copy()


def _prediction_model(params: RobotParams, Ts: float, model):
  """(Ad (6, 6), Bd (6, 2), C (3, 6)): discretised from params, or ``model``'s."""
  if model is None:
    return analytic.discretize(params, Ts)
  Ad, Bd = (np.asarray(a, dtype=float) for a in model)
  if Ad.shape != (analytic.NX, analytic.NX) or Bd.shape != (analytic.NX, analytic.NU):
    raise InputError(f"model must be (Ad (6, 6), Bd (6, 2)), got shapes {Ad.shape}, {Bd.shape}")
  return Ad, Bd, analytic.output_matrix()
