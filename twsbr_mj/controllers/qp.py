"""The MPC's QP stage: the condensed QP of :mod:`~twsbr_mj.controllers.mpc_formulation`
turned into its minimiser z once per period. No MPC knowledge beyond the QP's
shape: P, A constant; q, l, u linear in the parameter vector w.

Two levels, each with ``setup()`` (forget warm starts) and ``solve(w)``:

* stages solve one QP and keep the answer: ``solve(w)`` returns an OSQP
  status code, then ``z`` (nz,) and ``info`` (iterations, residuals, time):

  - :class:`QPStage`: OSQP, warm-started, only the vectors q, l, u updated
    each period, in preconditioned variables;
  - :class:`ActiveSetStage`: the same QP solved exactly by a dense primal
    active-set method (for the soft pitch-bounded QP, where ADMM is slow);

* solvers give the controller one answer, ``solve(w) -> QPResult``:

  - :class:`ClosedForm`: a QP without constraint rows, z = K w;
  - :class:`StagedSolver`: stages tried in order, the first acceptable
    answer taken (:func:`accepted` maps solver statuses to
    :class:`ControlStatus`), the first optionally certified by an
    :class:`ExactPenaltyCheck` (the hard-bounded QP standing in for the soft one).

A different way of solving (another solver, an exact soft bound in one
stage, a guard on conditioning) is a new stage or solver with these methods;
the controller (:mod:`twsbr_mj.controllers.mpc`) only calls ``setup()``,
``solve(w)`` and reads ``n_stages``.
"""

from __future__ import annotations

import time
from typing import Callable, Mapping, NamedTuple, Sequence

import numpy as np
import osqp
import scipy.sparse as sp

from twsbr_mj.controllers.base import ControlStatus
from twsbr_mj.controllers.mpc_formulation import INF, CondensedQP, unconstrained_gain
from twsbr_mj.errors import InputError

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

SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
SOLVED_INACCURATE = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
# the formulation writes "no bound" as INF and this stage passes it on as is
if INF != osqp.constant("OSQP_INFTY"):
  raise ImportError(f"this osqp's OSQP_INFTY is {osqp.constant('OSQP_INFTY')!r}, not {INF!r}")


def osqp_setting_names() -> list[str]:
  """The setting names this OSQP accepts (for validating overrides)."""
  ext = osqp.OSQP().ext
  return [k for k in type(ext.OSQPSettings()).__dict__ if not k.startswith("_")]


def osqp_settings(overrides: Mapping | None, *, name: str = "osqp_settings") -> dict:
  """:data:`DEFAULT_OSQP_SETTINGS` updated with ``overrides``; an unknown
  setting name raises InputError (values are OSQP's to check at setup)."""
  settings = dict(DEFAULT_OSQP_SETTINGS)
  if overrides is None:
    return settings
  if not isinstance(overrides, Mapping):
    raise InputError(f"{name} must be a mapping of OSQP setting names to values, "
                     f"got {overrides!r}")
  unknown = set(overrides) - set(osqp_setting_names())
  if unknown:
    raise InputError(f"{name}: unknown OSQP setting(s) {', '.join(sorted(map(str, unknown)))}")
  settings.update(overrides)
  return settings


def accepted(status_val: int, info, inaccurate_tol: float) -> ControlStatus | None:
  """The controller's status for a stage's result, or None if it is unusable.

  "Solved" is OK; "solved inaccurate" is used (INACCURATE) only if both its
  primal and dual residuals are <= ``inaccurate_tol``; anything else fails.
  """
  if status_val == SOLVED:
    return ControlStatus.OK
  if (status_val == SOLVED_INACCURATE and info.prim_res <= inaccurate_tol
      and info.dual_res <= inaccurate_tol):
    return ControlStatus.INACCURATE
  return None


class SolverInfo:
  """The few solver-report fields the controller reads (like OSQP's info)."""

  __slots__ = ("status_val", "iter", "run_time", "prim_res", "dual_res")

  def __init__(self):
    self.status_val, self.iter, self.run_time, self.prim_res, self.dual_res = 0, 0, 0.0, 0.0, 0.0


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

  Args:
    qp: the QP.
    settings: OSQP settings (all of them, e.g. :func:`osqp_settings`).
    precondition: False solves the condensed QP as it stands (for measurements).
    extension: False drives OSQP through its public ``update()/solve()``
      instead of its extension object (for measurements; same iterates).

  ``solve(w)`` returns the OSQP status code; afterwards ``z`` (nz,) holds the
  minimiser, ``info`` the solver report, ``l`` and ``u`` (nc,) the bounds
  posed and ``multipliers(rows)`` the multipliers of the original rows.
  """

  def __init__(self, qp: CondensedQP, settings: Mapping, *, precondition: bool = True,
               extension: bool = True):
    self.qp = qp
    nz, nc = qp.nz, qp.A.shape[0]
    self.preconditioned = precondition
    self.use_extension = extension
    if precondition:
      L = np.linalg.cholesky(qp.P)
      self.T = np.ascontiguousarray(np.linalg.inv(L.T))  # z = T v
    else:
      self.T = np.eye(nz)
    Av = qp.A @ self.T  # rows keep their units (class docstring): no row scaling
    Gl, Gu = qp.Gl.copy(), qp.Gu.copy()
    # keep infinite bounds exactly +-OSQP_INFTY
    Gl[qp.Gl[:, -1] <= -INF] = 0.0
    Gl[qp.Gl[:, -1] <= -INF, -1] = -INF
    Gu[qp.Gu[:, -1] >= INF] = 0.0
    Gu[qp.Gu[:, -1] >= INF, -1] = INF
    self.G = np.ascontiguousarray(np.vstack([self.T.T @ qp.Gq, Gl, Gu]))
    self.vec = np.zeros(self.G.shape[0])
    self.q, self.l, self.u = self.vec[:nz], self.vec[nz:nz + nc], self.vec[nz + nc:]
    self.z = np.zeros(nz)
    self.Pv = sp.csc_matrix(np.eye(nz) if precondition else np.triu(qp.P))
    self.Av = sp.csc_matrix(Av)
    self.settings = dict(settings)
    self.setup()

  def setup(self) -> None:
    """(Re)create the OSQP instance: forgets warm starts and adapted rho."""
    self.osqp = osqp.OSQP()
    self.osqp.setup(self.Pv, np.zeros(self.qp.nz), self.Av, np.full(self.l.size, -INF),
                    np.full(self.u.size, INF), **self.settings)
    # The wrapper's update()/solve() cost more than the solve itself on this
    # tiny QP (they copy, clamp and build a namespace); its extension object
    # takes the same vectors directly. The public API stays the fallback.
    ext = getattr(self.osqp, "_solver", None) if self.use_extension else None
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


def _fast_api_ok(ext) -> bool:
  return ext is not None and all(hasattr(ext, a) for a in ("update_data_vec", "solve", "info",
                                                           "solution"))


class ActiveSetStage:
  """A condensed QP solved exactly by a dense primal active-set method.

  For the soft QP only: it is always feasible and a feasible start is known
  (``start(w) -> z0`` (nz,)). Works in the preconditioned variables of
  :class:`QPStage` (identity Hessian, unit constraint rows), where each
  iteration is one small least-squares solve; Nocedal & Wright, "Numerical
  Optimization", algorithm 16.3. The result satisfies the KKT conditions to
  rounding, or the status is a failure (iteration cap, or an infeasible start).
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
    fin_u = qp.Gu[:, -1] < INF
    fin_l = qp.Gl[:, -1] > -INF
    self.C = np.vstack([(Av / nrm[:, None])[fin_u], -(Av / nrm[:, None])[fin_l]])
    self.Gd = np.vstack([(qp.Gu / nrm[:, None])[fin_u], -(qp.Gl / nrm[:, None])[fin_l]])
    self.Gg = self.T.T @ qp.Gq
    self.z = np.zeros(qp.nz)
    self.info = SolverInfo()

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
          info.status_val = SOLVED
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


# --- from stages to one answer ---------------------------------------------------

class QPResult(NamedTuple):
  """One period's answer (a NamedTuple: made once per period, cheaply).

  z: the minimiser (nz,) of the QP the controller poses, or None when no
  stage gave an acceptable one (then ``status`` is FAILED); stage: the
  index of the stage that gave it (None in closed form or on failure);
  iterations and solve_time [s]: summed over the stages tried.
  """

  z: np.ndarray | None
  status: ControlStatus
  stage: int | None
  iterations: int
  solve_time: float


class ClosedForm:
  """A QP without constraint rows: its minimiser z = K w, exactly."""

  n_stages = 0

  def __init__(self, qp: CondensedQP):
    self.K = unconstrained_gain(qp)

  def setup(self) -> None:
    pass

  def solve(self, w: np.ndarray) -> QPResult:
    return QPResult(np.dot(self.K, w), ControlStatus.OK, None, 0, 0.0)


class ExactPenaltyCheck:
  """Is the hard-bounded QP's minimiser also the soft QP's?

  With a slack eps >= 0 on the rows ``rows`` penalised by
  rho_lin eps + rho_quad eps^2, the soft QP's minimiser has eps = 0 exactly
  when the hard QP (eps fixed at 0) is feasible and the sum of the magnitudes
  of those rows' multipliers is at most rho_lin (then eps's own multiplier is
  non-negative and the soft QP's KKT conditions hold). "Solved" must also
  mean the rows hold within ``tol`` in their own units (rad): OSQP's relative
  tolerance is loose where long-horizon predictions cancel.
  """

  def __init__(self, hard: CondensedQP, rows: tuple[int, int], *, linear_weight: float,
               tol: float):
    self.rows = rows
    self.A = np.ascontiguousarray(hard.A[slice(*rows)])
    self.linear_weight = linear_weight
    self.tol = tol

  def __call__(self, stage: QPStage) -> bool:
    a, b = self.rows
    pred = np.dot(self.A, stage.z)
    return (float(np.abs(stage.multipliers(self.rows)).sum()) <= self.linear_weight
            and bool(np.all(pred <= stage.u[a:b] + self.tol))
            and bool(np.all(pred >= stage.l[a:b] - self.tol)))


class StagedSolver:
  """Stages tried in order on the same w; the first acceptable answer wins.

  Args:
    stages: :class:`QPStage` / :class:`ActiveSetStage` objects; a stage
      with fewer variables than ``nz`` solves the QP with the trailing
      variables fixed at 0 (the hard-bounded QP: eps = 0).
    nz: number of variables of the QP the controller poses.
    inaccurate_tol: see :func:`accepted`.
    check_first: an extra test the first stage's answer must pass
      (:class:`ExactPenaltyCheck`), or None.
  """

  def __init__(self, stages: Sequence, *, nz: int, inaccurate_tol: float,
               check_first: Callable[[QPStage], bool] | None = None):
    self.stages = tuple(stages)
    self.n_stages = len(self.stages)
    self.nz = nz
    self.inaccurate_tol = inaccurate_tol
    self.check_first = check_first

  def setup(self) -> None:
    for stage in self.stages:
      stage.setup()

  def solve(self, w: np.ndarray) -> QPResult:
    iters = 0
    solve_time = 0.0
    for i, stage in enumerate(self.stages):
      st = stage.solve(w)
      info = stage.info
      iters += info.iter
      solve_time += info.run_time
      status = accepted(st, info, self.inaccurate_tol)
      if status is not None and i == 0 and self.check_first is not None \
          and not self.check_first(stage):
        status = None
      if status is not None:
        z = np.zeros(self.nz)
        z[:stage.z.size] = stage.z
        return QPResult(z, status, i, int(iters), solve_time)
    return QPResult(None, ControlStatus.FAILED, None, int(iters), solve_time)
