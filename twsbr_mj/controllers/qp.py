"""The MPC's QP stage: the condensed QP of :mod:`~twsbr_mj.controllers.mpc_formulation`
turned into its minimiser z once per period. No MPC knowledge beyond the QP's
shape: P, A constant; q, l, u linear in the parameter vector w.

Two levels, each with ``setup()`` (forget warm starts) and ``solve(w)``:

* stages solve one QP with one backend and keep the answer: ``solve(w,
  relax=0)`` returns an :class:`Outcome`, then ``z`` (nz,), ``iterations``
  and ``run_time`` [s] describe it:

  - :class:`DAQPStage`: DAQP (Arnström, Bemporad & Axehill, "A dual
    active-set solver for embedded quadratic programming using recursive
    LDL' updates", IEEE TAC 2022), exact, warm-started from the previous
    active set;
  - :class:`OSQPStage`: OSQP (ADMM), warm-started, in preconditioned
    variables;

* solvers give the controller one answer, ``solve(w) -> QPResult``:

  - :class:`ClosedForm`: a QP without constraint rows, z = G w;
  - :class:`DirectSolver`: one stage (input and move bounds);
  - :class:`ExactSoftSolver`: a soft pitch bound made exact (its docstring).

Which backend is the default was chosen by measurement
(``python -m benchmarks.mpc_speed``; README "MPC solvers").
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from typing import NamedTuple

import daqp
import numpy as np
import osqp
import scipy.sparse as sp

from twsbr_mj.controllers.base import ControlStatus
from twsbr_mj.controllers.mpc_formulation import INF, CondensedQP, unconstrained_gain
from twsbr_mj.core.choices import QP_BACKENDS
from twsbr_mj.core.errors import InputError

BACKENDS = QP_BACKENDS
# the backend of solver="auto" for a constrained QP (benchmarks/mpc_speed.py:
# exact, and the fastest on every measured formulation and bound)
DEFAULT_BACKEND = "daqp"

# OSQP settings chosen by measurement (benchmarks/mpc_speed.py): accuracy of
# the applied input against a tight reference vs time per solve.
DEFAULT_OSQP_SETTINGS = {
  "eps_abs": 1e-7,
  "eps_rel": 1e-7,
  "rho": 3.0,
  "polishing": False,
  "scaling": 10,
  "adaptive_rho": True,
  "max_iter": 4000,
  "warm_starting": True,
  "verbose": False,
}
# DAQP's feasibility tolerance is absolute, in the rows' own units (V, rad):
# 1e-9 rad is far below any pitch bound and below the certificate's margin
# (ExactSoftSolver); the rest are DAQP's defaults.
DEFAULT_DAQP_SETTINGS = {"primal_tol": 1e-9, "iter_limit": 1000}

# the formulation writes "no bound" as INF; both backends take it as is
if INF != osqp.constant("OSQP_INFTY"):
  raise ImportError(f"this osqp's OSQP_INFTY is {osqp.constant('OSQP_INFTY')!r}, not {INF!r}")

_OSQP_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
_OSQP_INACCURATE = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
_OSQP_INFEASIBLE = {
  int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE),
  int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE),
}
_DAQP_INFEASIBLE = -1


class Outcome(enum.IntEnum):
  """What one stage's solve gave."""

  SOLVED = 0
  # solved within a looser tolerance (OSQP's "solved inaccurate", residuals
  # below the controller's inaccurate_tol)
  INACCURATE = 1
  INFEASIBLE = 2
  FAILED = 3


def osqp_setting_names() -> list[str]:
  """The setting names this OSQP accepts (for validating overrides)."""
  ext = osqp.OSQP().ext
  return [k for k in type(ext.OSQPSettings()).__dict__ if not k.startswith("_")]


def osqp_settings(overrides: Mapping | None, *, name: str = "osqp_settings") -> dict:
  """:data:`DEFAULT_OSQP_SETTINGS` updated with ``overrides``; an unknown
  setting name raises InputError (values are OSQP's to check at setup)."""
  return _settings(DEFAULT_OSQP_SETTINGS, overrides, osqp_setting_names(), name=name, what="OSQP")


def daqp_settings(overrides: Mapping | None, *, name: str = "daqp_settings") -> dict:
  """:data:`DEFAULT_DAQP_SETTINGS` updated with ``overrides``; an unknown
  setting name raises InputError."""
  return _settings(DEFAULT_DAQP_SETTINGS, overrides, list(daqp.Model().settings), name=name, what="DAQP")


def _settings(
  defaults: Mapping, overrides: Mapping | None, names: list[str], *, name: str, what: str
) -> dict:
  settings = dict(defaults)
  if overrides is None:
    return settings
  if not isinstance(overrides, Mapping):
    raise InputError(f"{name} must be a mapping of {what} setting names to values, got {overrides!r}")
  unknown = set(overrides) - set(names)
  if unknown:
    raise InputError(f"{name}: unknown {what} setting(s) {', '.join(sorted(map(str, unknown)))}")
  settings.update(overrides)
  return settings


class _Stage:
  """What both backends share: the data vectors q, l, u = G w, the pitch rows
  that ``relax`` widens, and the answer of the last solve."""

  def __init__(self, qp: CondensedQP, *, relax_rows: tuple[int, int] | None):
    self.qp = qp
    nz, nc = qp.nz, qp.A.shape[0]
    self.nz, self.nc = nz, nc
    self.relax_rows = relax_rows
    self.z = np.zeros(nz)
    self.iterations = 0
    self.run_time = 0.0

  def _vectors(self, Gq: np.ndarray, Gl: np.ndarray, Gu: np.ndarray):
    """Set up q, l, u = G w in one matrix-vector product. A row whose lower
    and upper bounds differ only in the constant column (the two-sided
    input, move and hard pitch rows) is computed once: l = u - width."""
    nz, nc = self.nz, self.nc
    paired = np.all(Gl[:, :-1] == Gu[:, :-1], axis=1)
    self._width = np.where(paired, Gu[:, -1] - Gl[:, -1], 0.0)
    self._unpaired = np.flatnonzero(~paired)
    self.G = np.ascontiguousarray(np.vstack([Gq, Gu, Gl[~paired]]))
    self.vec = np.zeros(self.G.shape[0])
    self.q, self.u, self._lower = self.vec[:nz], self.vec[nz : nz + nc], self.vec[nz + nc :]
    self.l = np.zeros(nc)

  def _fill(self, w: np.ndarray, relax: float) -> None:
    np.dot(self.G, w, out=self.vec)
    np.subtract(self.u, self._width, out=self.l)
    if self._unpaired.size:
      self.l[self._unpaired] = self._lower
    if relax:
      assert self.relax_rows is not None  # relax is asked of a stage with a relaxable row only
      a, b = self.relax_rows
      self.l[a:b] -= relax
      self.u[a:b] += relax


class DAQPStage(_Stage):
  """One condensed QP on one DAQP workspace (exact dual active-set method).

  The workspace is set up once; each period only q, l, u are updated and the
  solve starts from the previous period's active set.

  A QP without constraint rows (an MPC without bounds, solver="daqp") is
  solved too: DAQP then returns the unconstrained minimiser -P^-1 q, the
  closed form's answer to solver precision.

  Args:
    qp: the QP (P positive definite).
    settings: DAQP settings (:func:`daqp_settings`).
    relax_rows: row range [a, b) that ``solve(w, relax=r)`` widens by r on
      both sides (the pitch rows of a hard-bounded QP), or None.
  """

  backend = "daqp"
  # an exact active-set solution meets every row within primal_tol (1e-9):
  # no need to check the pitch rows after it
  exact = True

  def __init__(self, qp: CondensedQP, settings: Mapping, *, relax_rows: tuple[int, int] | None = None):
    super().__init__(qp, relax_rows=relax_rows)
    self._vectors(qp.Gq, qp.Gl, qp.Gu)
    self.H = np.ascontiguousarray(qp.P)
    self.A = np.ascontiguousarray(qp.A)
    self.settings = dict(settings)
    self.setup()

  def setup(self) -> None:
    self.model = daqp.Model()
    self.model.settings = self.settings
    exitflag, _ = self.model.setup(
      self.H, np.zeros(self.nz), self.A, np.full(self.nc, INF), np.full(self.nc, -INF)
    )
    if exitflag < 0:
      raise ValueError(f"DAQP could not set up the QP (exit flag {exitflag})")

  def set_linear_weight(self, index: int, weight: float) -> None:
    """Set q's coefficient of z[index] to ``weight`` (constant column of Gq)."""
    self.G[index, self.qp.layout.one] = weight

  def solve(self, w: np.ndarray, relax: float = 0.0) -> Outcome:
    self._fill(w, relax)
    model = self.model
    if self.nc:
      model.update(f=self.q, bupper=self.u, blower=self.l)
    else:  # no rows: DAQP's update indexes the bounds' first entry (IndexError on empty ones)
      model.update(f=self.q)
    x, _, flag, info = model.solve()
    self.iterations = int(info["iterations"])
    self.run_time = float(info["solve_time"])
    if flag >= 1:
      self.z[:] = x
      return Outcome.SOLVED
    # a failed solve leaves the workspace in an unknown state: start afresh next time
    self.setup()
    return Outcome.INFEASIBLE if flag == _DAQP_INFEASIBLE else Outcome.FAILED


class OSQPStage(_Stage):
  """One condensed QP on one OSQP instance, in preconditioned variables.

  OSQP (ADMM) converges slowly on the condensed problem as it stands: the
  velocity form's Hessian has a condition number about 5e4 at p = 10,
  m = 2. With P = L L' the stage solves for v = L' z, whose Hessian is the
  identity; the minimiser is the same (z = L'^-1 v) and the answers are more
  accurate for the same iterations (README "MPC settings"). The constraint
  rows keep their units (rad, V), so OSQP's absolute tolerance is in those
  units.

  Args:
    qp: the QP.
    settings: OSQP settings (all of them, e.g. :func:`osqp_settings`).
    inaccurate_tol: largest primal/dual residual of a "solved inaccurate"
      result that is still used (Outcome.INACCURATE).
    relax_rows: see :class:`DAQPStage`.
    precondition: False solves the condensed QP as it stands (for measurements).
    extension: False drives OSQP through its public ``update()/solve()``
      instead of its extension object (for measurements; same iterates).
  """

  backend = "osqp"
  # ADMM's "solved" is within relative tolerances, loose where long-horizon
  # predictions cancel: the pitch rows are checked in radians after it
  exact = False

  def __init__(
    self,
    qp: CondensedQP,
    settings: Mapping,
    *,
    inaccurate_tol: float = 1e-3,
    relax_rows: tuple[int, int] | None = None,
    precondition: bool = True,
    extension: bool = True,
  ):
    super().__init__(qp, relax_rows=relax_rows)
    nz = self.nz
    self.inaccurate_tol = inaccurate_tol
    self.preconditioned = precondition
    self.use_extension = extension
    if precondition:
      L = np.linalg.cholesky(qp.P)
      self.T = np.ascontiguousarray(np.linalg.inv(L.T))  # z = T v
    else:
      self.T = np.eye(nz)
    Gl, Gu = qp.Gl.copy(), qp.Gu.copy()
    # keep infinite bounds exactly +-OSQP_INFTY
    Gl[qp.Gl[:, -1] <= -INF] = 0.0
    Gl[qp.Gl[:, -1] <= -INF, -1] = -INF
    Gu[qp.Gu[:, -1] >= INF] = 0.0
    Gu[qp.Gu[:, -1] >= INF, -1] = INF
    self._Gq = qp.Gq.copy()
    self._vectors(self.T.T @ qp.Gq, Gl, Gu)
    self.Pv = sp.csc_matrix(np.eye(nz) if precondition else np.triu(qp.P))
    self.Av = sp.csc_matrix(qp.A @ self.T)
    self.settings = dict(settings)
    self.setup()

  def setup(self) -> None:
    """(Re)create the OSQP instance: forgets warm starts and adapted rho."""
    self.osqp = osqp.OSQP()
    self.osqp.setup(
      self.Pv, np.zeros(self.nz), self.Av, np.full(self.nc, -INF), np.full(self.nc, INF), **self.settings
    )
    # The wrapper's update()/solve() cost more than the solve itself on this
    # tiny QP (they copy, clamp and build a namespace); its extension object
    # takes the same vectors directly. The public API stays the fallback.
    ext = getattr(self.osqp, "_solver", None) if self.use_extension else None
    self.ext = ext if _fast_api_ok(ext) else None

  def set_linear_weight(self, index: int, weight: float) -> None:
    """Set q's coefficient of z[index] to ``weight`` (in the preconditioned variables)."""
    one = self.qp.layout.one
    self._Gq[index, one] = weight
    self.G[: self.nz, one] = self.T.T @ self._Gq[:, one]

  def solve(self, w: np.ndarray, relax: float = 0.0) -> Outcome:
    self._fill(w, relax)
    ext = self.ext
    if ext is not None:
      ext.update_data_vec(q=self.q, l=self.l, u=self.u)
      ext.solve()
      info, v = ext.info, ext.solution.x
    else:
      self.osqp.update(q=self.q, l=self.l, u=self.u)
      res = self.osqp.solve(raise_error=False)
      info, v = res.info, res.x
    self.iterations = int(info.iter)
    self.run_time = float(info.run_time)
    status = int(info.status_val)
    if status == _OSQP_SOLVED or (
      status == _OSQP_INACCURATE
      and info.prim_res <= self.inaccurate_tol
      and info.dual_res <= self.inaccurate_tol
    ):
      np.dot(self.T, v, out=self.z)
      return Outcome.SOLVED if status == _OSQP_SOLVED else Outcome.INACCURATE
    return Outcome.INFEASIBLE if status in _OSQP_INFEASIBLE else Outcome.FAILED


def _fast_api_ok(ext) -> bool:
  return ext is not None and all(hasattr(ext, a) for a in ("update_data_vec", "solve", "info", "solution"))


def make_stage(
  backend: str,
  qp: CondensedQP,
  *,
  daqp: Mapping,
  osqp: Mapping,
  inaccurate_tol: float,
  relax_rows=None,
  **osqp_knobs,
):
  """A stage of ``backend`` ("daqp" or "osqp") for ``qp``."""
  if backend == "daqp":
    return DAQPStage(qp, daqp, relax_rows=relax_rows)
  return OSQPStage(qp, osqp, inaccurate_tol=inaccurate_tol, relax_rows=relax_rows, **osqp_knobs)


# --- from stages to one answer ---------------------------------------------------


class QPResult(NamedTuple):
  """One period's answer (a NamedTuple: made once per period, cheaply).

  z: the minimiser (nz,) of the QP the controller poses, or None when no
  stage gave an acceptable one (then ``status`` is FAILED); stage: the
  index of the stage that gave it (None in closed form or on failure);
  iterations and solve_time [s]: summed over the solves made.
  """

  z: np.ndarray | None
  status: ControlStatus
  stage: int | None
  iterations: int
  solve_time: float


_STATUS = {Outcome.SOLVED: ControlStatus.OK, Outcome.INACCURATE: ControlStatus.INACCURATE}


class ClosedForm:
  """A QP without constraint rows: its minimiser z = G w, exactly."""

  n_stages = 0
  backend = "closed form"

  def __init__(self, qp: CondensedQP):
    self.K = unconstrained_gain(qp)

  def setup(self) -> None:
    pass

  def solve(self, w: np.ndarray) -> QPResult:
    return QPResult(np.dot(self.K, w), ControlStatus.OK, None, 0, 0.0)


class DirectSolver:
  """One stage, one solve per period (input and move bounds, no pitch bound)."""

  n_stages = 1

  def __init__(self, stage):
    self.stages = (stage,)
    self.backend = stage.backend

  def setup(self) -> None:
    self.stages[0].setup()

  def solve(self, w: np.ndarray) -> QPResult:
    stage = self.stages[0]
    out = stage.solve(w)
    status = _STATUS.get(out)
    z = stage.z.copy() if status is not None else None
    return QPResult(
      z,
      status if status is not None else ControlStatus.FAILED,
      0 if status is not None else None,
      stage.iterations,
      stage.run_time,
    )


class ExactSoftSolver:
  """A soft pitch bound that is exact at every horizon.

  The soft QP (slack eps >= 0 on every pitch row, penalty rho_lin eps +
  rho_quad eps^2) is exact when its minimiser is the hard-bounded QP's
  whenever that one is feasible, and otherwise has the least achievable
  violation. A fixed rho_lin does that only while it exceeds the pitch rows'
  multipliers, which grow with the horizon (measured: 1.45e5 at N = 30,
  1.7e5 at N = 60). So each period:

  1. the hard QP (eps = 0). If it is solved and its pitch rows hold within
     ``tol`` [rad], that is the soft QP's minimiser for any large enough
     penalty: done (eps = 0);
  2. otherwise the soft QP, and its eps is certified: the hard QP with the
     bound widened by eps (1 - CERTIFY_MARGIN) must be infeasible, i.e. no
     smaller violation exists. If it is feasible the penalty was too small:
     rho_lin grows tenfold (kept for later periods: the problem has shown
     the size of its multipliers) and the soft QP is solved again, up to
     MAX_ESCALATIONS times; an uncertified answer is applied as INACCURATE.

  Stage indices: 0 the hard QP, 1 the soft QP (``stage_counts``).
  """

  n_stages = 2
  CERTIFY_MARGIN = 1e-3
  MAX_ESCALATIONS = 6

  def __init__(self, hard, soft, *, psi_rows: tuple[int, int], tol: float, linear_weight: float):
    self.stages = (hard, soft)
    self.backend = hard.backend
    a, b = psi_rows
    self._A = np.ascontiguousarray(hard.qp.A[a:b])
    self._rows = psi_rows
    self.tol = tol
    self.slack = soft.nz - 1
    self.base_weight = linear_weight
    self.escalations = 0
    self.setup()

  def setup(self) -> None:
    for stage in self.stages:
      stage.setup()
    self.weight = self.base_weight
    self.stages[1].set_linear_weight(self.slack, self.weight)
    self.escalations = 0

  def _rows_hold(self, hard) -> bool:
    if hard.exact:
      return True
    a, b = self._rows
    pred = np.dot(self._A, hard.z)
    return bool(np.all(pred <= hard.u[a:b] + self.tol) and np.all(pred >= hard.l[a:b] - self.tol))

  def solve(self, w: np.ndarray) -> QPResult:
    hard, soft = self.stages
    out = hard.solve(w)
    iters, spent = hard.iterations, hard.run_time
    if out in _STATUS and self._rows_hold(hard):
      z = np.zeros(soft.nz)
      z[: hard.nz] = hard.z
      return QPResult(z, _STATUS[out], 0, iters, spent)
    for _ in range(self.MAX_ESCALATIONS + 1):
      out = soft.solve(w)
      iters += soft.iterations
      spent += soft.run_time
      if out not in _STATUS:
        return QPResult(None, ControlStatus.FAILED, None, iters, spent)
      eps = float(soft.z[self.slack])
      margin = max(self.CERTIFY_MARGIN * eps, 10 * self.tol)
      if eps <= margin:
        return QPResult(soft.z.copy(), _STATUS[out], 1, iters, spent)
      check = hard.solve(w, relax=eps - margin)
      iters += hard.iterations
      spent += hard.run_time
      if check == Outcome.INFEASIBLE or (check in _STATUS and not self._rows_hold(hard)):
        return QPResult(soft.z.copy(), _STATUS[out], 1, iters, spent)  # certified
      if check not in _STATUS:  # the certificate itself failed: the answer stands unproven
        return QPResult(soft.z.copy(), ControlStatus.INACCURATE, 1, iters, spent)
      if self.escalations >= self.MAX_ESCALATIONS:
        break
      self.escalations += 1
      self.weight *= 10.0
      soft.set_linear_weight(self.slack, self.weight)
    return QPResult(soft.z.copy(), ControlStatus.INACCURATE, 1, iters, spent)
