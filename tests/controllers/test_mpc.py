"""The MPC against references built another way.

* Unconstrained: the closed-form minimiser of Wang's condensed problem, built
  here from matrix powers (not the controller's recursion).
* Constrained: the same optimal-control problem written in absolute inputs
  with the plant model driven by the velocity form's implied state
  disturbance d = x(k) - A x(k-1) - B u(k-1); its cost is obtained by
  probing the cost function (no matrices shared with the controller), solved
  with scipy.s trust-constr, and the controller's answer is also certified by the
  KKT conditions of this independent problem (scipy.optimize.nnls multipliers).
* Closed loop: integral action against a constant input disturbance (LQR has
  an offset), hard bounds never exceeded, solver failures survived and counted.
* The public API: ``solve(state, x, ref)`` is the controller call with its
  memory passed in, and the settings record rebuilds the settings.
"""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
from scipy import optimize

from twsbr_mj.controllers.base import ControlStatus
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.controllers.mpc import MPCController, MPCSettings, MPCState, MPCStep
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim.scenarios import Disturbance, Reference, Scenario

P = RobotParams()
TS = 0.1
TIGHT = {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 100000, "polishing": True}


@pytest.fixture(scope="module")
def robot():
  return RobotModel(P)


def _random_case(rng, p, *, big=False, u_max=4.0):
  """x_prev, x (6,), u_prev (2,), ref (p + 1, 3).

  u_prev within +-u_max: the controller's own last input always is within
  its bound.
  """
  scale = np.array([1.0, 0.02, 2.0, 0.2, 0.5, 1.0])
  x_prev = rng.normal(size=6) * scale
  x = x_prev + rng.normal(size=6) * 0.1 * scale
  u_prev = rng.uniform(-u_max, u_max, size=2)
  ref = np.zeros((p + 1, 3))
  ref[:, 0] = rng.normal() * (20.0 if big else 2.0)
  ref[:, 2] = rng.normal() * (3.0 if big else 0.5)
  k = rng.integers(0, p)
  ref[k:, 0] += rng.normal() * 5.0  # a step inside the horizon
  return x_prev, x, u_prev, ref


def _call_at(c: MPCController, x_prev, x, u_prev, ref) -> MPCStep:
  """Solve at x as if the previous call had been at x_prev and had applied
  u_prev (the velocity form's memory, passed in), from fresh solver stages."""
  c.reset()
  return c.solve(MPCState(x_prev=x_prev, u_prev=u_prev), x, ref)


# --- the independent problem -------------------------------------------------


class AbsoluteInputProblem:
  """min over z = [u_0 .. u_{m-1} (2m), eps] of the MPC cost, written with
  absolute inputs and the model x_{i+1} = A x_i + B u_i + d, x_0 = x(k)."""

  def __init__(
    self, Ad, Bd, C, *, p, m, Qy, Rdu, Ru, u_target, u_limit, psi_limit, weights, x_prev, x, u_prev, ref
  ):
    self.Ad, self.Bd, self.C = Ad, Bd, C
    self.p, self.m = p, m
    self.Qy, self.Rdu, self.Ru, self.ut = Qy, Rdu, Ru, u_target
    self.u_limit, self.psi_limit, self.weights = u_limit, psi_limit, weights
    self.x, self.u_prev, self.ref = x, u_prev, ref
    self.d = x - Ad @ x_prev - Bd @ u_prev
    self.soft = psi_limit is not None
    self.n = 2 * m + (1 if self.soft else 0)
    # the cost is quadratic: probe it for its Hessian and gradient at 0
    J0 = self.cost(np.zeros(self.n))
    E = np.eye(self.n)
    Ji = np.array([self.cost(E[i]) for i in range(self.n)])
    Jm = np.array([self.cost(-E[i]) for i in range(self.n)])
    self.g = (Ji - Jm) / 2
    H = np.empty((self.n, self.n))
    for i in range(self.n):
      for j in range(self.n):
        H[i, j] = self.cost(E[i] + E[j]) - Ji[i] - Ji[j] + J0 if i != j else Ji[i] + Jm[i] - 2 * J0
    self.H = (H + H.T) / 2
    self.J0 = J0

  def inputs(self, z):
    u = z[: 2 * self.m].reshape(self.m, 2)
    return np.vstack([u, np.repeat(u[-1:], self.p - self.m, axis=0)])  # (p, 2)

  def states(self, z):
    u = self.inputs(z)
    xs, xi = [], self.x
    for i in range(self.p):
      xi = self.Ad @ xi + self.Bd @ u[i] + self.d
      xs.append(xi)
    return np.array(xs)  # x_1 .. x_p

  def cost(self, z):
    u = self.inputs(z)
    xs = self.states(z)
    J = 0.0
    for i in range(self.p):
      e = self.C @ xs[i] - self.ref[i + 1]
      J += e @ self.Qy @ e
      du = u[i] - (self.u_prev if i == 0 else u[i - 1])
      if i < self.m:
        J += du @ self.Rdu @ du
      v = u[i] - self.ut
      J += v @ self.Ru @ v
    if self.soft:
      eps = z[-1]
      J += self.weights[0] * eps + self.weights[1] * eps**2
    return J

  def constraints(self, z):
    """g(z) >= 0 for every inequality, shape (k,)."""
    out = []
    if self.u_limit is not None:
      u = z[: 2 * self.m]
      out += [self.u_limit - u, self.u_limit + u]
    if self.soft:
      psi = self.states(z)[:, 1]
      eps = z[-1]
      out += [self.psi_limit + eps - psi, self.psi_limit + eps + psi, [eps]]
    return np.concatenate(out) if out else np.zeros(0)

  def solve_reference(self, z0):
    """trust-constr on this problem; G z + g0 >= 0 are its affine constraints (probed).

    The solver needs the problem well scaled (the pitch rows grow 2.1x per
    step of the horizon): it solves for v = L' z (H = L L') with unit rows.
    """
    g0 = self.constraints(np.zeros(self.n))
    G = np.array([self.constraints(e) - g0 for e in np.eye(self.n)]).T
    L = np.linalg.cholesky(self.H)
    T = np.linalg.inv(L.T)  # z = T v
    Gv = G @ T
    nrm = np.linalg.norm(Gv, axis=1)
    Gv, gv0 = Gv / nrm[:, None], g0 / nrm
    gv = T.T @ self.g
    res = optimize.minimize(
      lambda v: 0.5 * v @ v + gv @ v,
      np.zeros(self.n),
      jac=lambda v: v + gv,
      hess=lambda v: np.eye(self.n),
      method="trust-constr",
      constraints=[optimize.LinearConstraint(Gv, -gv0, np.inf)],
      options={"gtol": 1e-13, "xtol": 1e-15, "barrier_tol": 1e-13, "maxiter": 5000},
    )
    return T @ res.x, G, g0

  def kkt_residual(self, z, G, g0, *, active_tol=1e-7):
    """Largest violation of primal feasibility and stationarity at z (NNLS multipliers)."""
    gz = G @ z + g0
    feas = max(0.0, float(-gz.min())) if gz.size else 0.0
    grad = self.H @ z + self.g
    act = np.flatnonzero(gz <= active_tol * (1 + np.abs(g0)))
    if act.size:
      lam, _ = optimize.nnls(G[act].T, grad)
      stat = grad - G[act].T @ lam
    else:
      stat = grad
    return feas, float(np.abs(stat).max() / max(1.0, np.abs(grad).max()))


def _problem_for(c: MPCController, x_prev, x, u_prev, ref):
  cfg = c.config
  return AbsoluteInputProblem(
    c.Ad,
    c.Bd,
    c.C,
    p=cfg.p,
    m=cfg.m,
    Qy=np.array(cfg.Qy),
    Rdu=np.array(cfg.R_du),
    Ru=np.array(cfg.R_u),
    u_target=np.array(cfg.u_target),
    u_limit=cfg.u_limit,
    psi_limit=cfg.psi_limit,
    weights=_exact_weights(c),
    x_prev=x_prev,
    x=x,
    u_prev=u_prev,
    ref=ref,
  )


def _exact_weights(c: MPCController):
  """The soft weights the controller's exact-penalty solver ended the last
  solve with (its linear weight grows tenfold where a smaller violation was
  found feasible: the configured one was not exact there)."""
  lin = getattr(c.qp_solver, "weight", c.config.soft_weights[0])
  return (lin, c.config.soft_weights[1])


def _absolute(c: MPCController, z_du, u_prev):
  """Controller's z = [dU, eps] -> [u_0 .. u_{m-1}, eps]."""
  du = z_du[: 2 * c.m].reshape(c.m, 2)
  u = u_prev + np.cumsum(du, axis=0)
  return np.concatenate([u.ravel(), z_du[2 * c.m :]])


# --- unconstrained -------------------------------------------------------------


def _wang_closed_form(Ad, Bd, C, p, m, Qy, Rdu, x_prev, x, ref):
  """Wang (2009) eq. 1.18-1.25: dU = (Phi'Q Phi + R)^-1 Phi'Q (Rs - F x_a)."""
  n, ny = 6, 3
  Ae = np.block([[Ad, np.zeros((n, ny))], [C @ Ad, np.eye(ny)]])
  Be = np.vstack([Bd, C @ Bd])
  Ce = np.hstack([np.zeros((ny, n)), np.eye(ny)])
  F = np.vstack([Ce @ np.linalg.matrix_power(Ae, i) for i in range(1, p + 1)])
  Phi = np.zeros((p * ny, 2 * m))
  for i in range(1, p + 1):
    for j in range(m):
      if i - 1 - j >= 0:
        Phi[(i - 1) * ny : i * ny, 2 * j : 2 * j + 2] = Ce @ np.linalg.matrix_power(Ae, i - 1 - j) @ Be
  Q = np.kron(np.eye(p), Qy)
  R = np.kron(np.eye(m), Rdu)
  xa = np.concatenate([x - x_prev, C @ x])
  Rs = ref[1:].ravel()
  return np.linalg.solve(Phi.T @ Q @ Phi + R, Phi.T @ Q @ (Rs - F @ xa))


@pytest.mark.parametrize("p,m", [(10, 2), (5, 1), (15, 5)])
def test_unconstrained_equals_closed_form(p, m):
  rng = np.random.default_rng(p * 10 + m)
  auto = MPCController(P, Ts=TS, p=p, m=m)
  forced = MPCController(P, Ts=TS, p=p, m=m, solver="osqp", osqp_settings=TIGHT)
  assert auto.closed_form and not forced.closed_form
  Ad, Bd, C = analytic.discretize(P, TS)
  for _ in range(5):
    x_prev, x, u_prev, ref = _random_case(rng, p)
    want = _wang_closed_form(Ad, Bd, C, p, m, np.eye(3), 0.1 * np.eye(2), x_prev, x, ref)
    a = _call_at(auto, x_prev, x, u_prev, ref)
    f = _call_at(forced, x_prev, x, u_prev, ref)
    assert a.info.status is ControlStatus.OK and f.info.status is ControlStatus.OK
    # both sides solve with the same Hessian: its condition number (5e4 at
    # p = 10, m = 2; 1e8 at p = 15, m = 5) bounds the agreement
    rel = max(1e-9, 10 * np.linalg.cond(auto.qp.P) * np.finfo(float).eps)
    scale = max(1.0, np.abs(want).max())
    np.testing.assert_allclose(a.plan.ravel(), want, atol=rel * scale, rtol=0)
    np.testing.assert_allclose(f.plan.ravel(), want, atol=max(1e-6, rel) * scale, rtol=0)
    np.testing.assert_allclose(a.u, u_prev + want[:2], atol=rel * scale, rtol=0)


def test_unconstrained_with_input_weight_equals_independent_problem():
  rng = np.random.default_rng(7)
  c = MPCController(P, Ts=TS, R_u=(0.3, 0.5), u_target=(0.2, -0.1))
  for _ in range(4):
    x_prev, x, u_prev, ref = _random_case(rng, c.p)
    step = _call_at(c, x_prev, x, u_prev, ref)
    prob = _problem_for(c, x_prev, x, u_prev, ref)
    want = np.linalg.solve(prob.H, -prob.g)  # absolute inputs
    got = _absolute(c, step.z, u_prev)
    np.testing.assert_allclose(got, want, atol=1e-7 * max(1.0, np.abs(want).max()), rtol=0)


# --- constrained -------------------------------------------------------------------

CONSTRAINED = [
  dict(u_limit=5.0),
  dict(u_limit=5.0, psi_limit=0.01),
  dict(u_limit=3.0, psi_limit=0.02, p=15, m=3),
]


@pytest.mark.parametrize("cfg", CONSTRAINED, ids=lambda c: "-".join(f"{k}{v}" for k, v in c.items()))
def test_constrained_equals_independent_formulation(cfg):
  rng = np.random.default_rng(len(str(cfg)))
  c = MPCController(P, Ts=TS, osqp_settings=TIGHT, **cfg)
  n_active = n_soft = 0
  for trial in range(8):
    x_prev, x, u_prev, ref = _random_case(rng, c.p, big=trial % 2 == 1, u_max=0.9 * c.u_limit)
    step = _call_at(c, x_prev, x, u_prev, ref)
    u = step.u
    assert step.info.status is ControlStatus.OK, step.info
    prob = _problem_for(c, x_prev, x, u_prev, ref)
    got = _absolute(c, step.z, u_prev)
    z_ref, G, g0 = prob.solve_reference(got + 0.01)
    scale = max(1.0, np.abs(z_ref[: 2 * c.m]).max())
    np.testing.assert_allclose(got[: 2 * c.m], z_ref[: 2 * c.m], atol=1e-5 * scale, rtol=0)
    if prob.soft:
      assert abs(got[-1] - z_ref[-1]) <= 1e-7
      n_soft += got[-1] > 1e-9
    feas, stat = prob.kkt_residual(got, G, g0)
    assert feas <= 1e-8 and stat <= 1e-6, (feas, stat)
    n_active += bool(np.any(G @ got + g0 <= 1e-7 * (1 + np.abs(g0))))
    # the applied input is the first move, within the bound
    assert np.all(np.abs(u) <= c.u_limit)
    np.testing.assert_allclose(u, np.clip(got[:2], -c.u_limit, c.u_limit), atol=1e-12)
  assert n_active >= 4  # the test exercised the constraints
  if c.psi_limit is not None:
    assert n_soft >= 1  # and at least one case where the pitch bound cannot hold


def test_soft_bound_is_exact_when_feasible():
  """A state from which the bound can be met: eps = 0 and the result equals
  the hard-bounded QP's (solved independently with trust-constr)."""
  c = MPCController(P, Ts=TS, u_limit=5.0, psi_limit=0.01, osqp_settings=TIGHT)
  x = np.zeros(6)
  ref = np.zeros((c.p + 1, 3))
  ref[:, 0] = 5.0  # 0.2 m ahead: the unconstrained move would tilt far beyond 0.01 rad
  z = _call_at(c, x, x, np.zeros(2), ref).z
  assert z[-1] <= 1e-12
  hard = _problem_for(MPCController(P, Ts=TS, u_limit=5.0, psi_limit=0.01), x, x, np.zeros(2), ref)
  z_ref, G, g0 = hard.solve_reference(_absolute(c, z, np.zeros(2)) + 0.01)
  np.testing.assert_allclose(_absolute(c, z, np.zeros(2))[:4], z_ref[:4], atol=1e-5)
  psi_pred = hard.states(_absolute(c, z, np.zeros(2)))[:, 1]
  assert np.abs(psi_pred).max() <= 0.01 + 1e-9
  assert np.abs(psi_pred).max() >= 0.01 - 1e-6  # active: the bound is what limits the move


def test_osqp_public_api_path_gives_the_same_inputs():
  rng = np.random.default_rng(3)
  fast = MPCController(P, u_limit=5.0, psi_limit=0.01, solver="osqp")
  slow = MPCController(P, u_limit=5.0, psi_limit=0.01, solver="osqp", osqp_extension=False)
  osqp_stage = 0  # the hard-bounded QP's OSQP stage; stage 1 is the soft one
  assert fast.qp_solver.stages[osqp_stage].ext is not None
  assert slow.qp_solver.stages[osqp_stage].ext is None  # the wrapper's update()/solve()
  x = np.zeros(6)
  for k in range(30):
    ref = np.zeros((11, 3))
    ref[:, 0] = 3.0
    x = x + rng.normal(size=6) * 1e-3
    u1, i1 = fast(0.1 * k, x, ref)
    u2, i2 = slow(0.1 * k, x, ref)
    np.testing.assert_allclose(u1, u2, atol=1e-9)
    assert i1.iterations == i2.iterations


# --- closed loop ------------------------------------------------------------------


def test_input_disturbance_no_steady_state_error_unlike_lqr(robot):
  sc = Scenario(
    name="dist",
    duration=12.0,
    references=(Reference("position", "step", 0.1, 1.0), Reference("phi", "step", 0.5, 1.0)),
    disturbances=(Disturbance("voltage", (0.3, 0.0), 0.0, 1e9),),
  )
  tail = slice(-2000, None)  # the last 2 s
  errs = {}
  for name, c in (("mpc", MPCController(P)), ("lqr", LQRController(P))):
    ep = sim.run(robot, c, sc)
    assert ep.status is sim.EpisodeStatus.COMPLETED
    e_th = np.abs(ep.x[tail, 0] - ep.r[tail, 0]).max()
    e_ph = np.abs(ep.x[tail, 4] - ep.r[tail, 2]).max()
    errs[name] = (e_th, e_ph)
  assert errs["mpc"][0] < 2e-3 and errs["mpc"][1] < 2e-3, errs
  # LQR has no integral action: a clear offset on both
  assert errs["lqr"][0] > 0.05 and errs["lqr"][1] > 0.05, errs


def test_hard_bounds_never_exceeded(robot):
  sc = Scenario(
    name="big",
    duration=4.0,
    references=(Reference("position", "step", 0.3, 0.5), Reference("phi", "step", 2.0, 0.5)),
  )
  c = MPCController(P, u_limit=4.0, du_limit=1.5)
  ep = sim.run(robot, c, sc)
  assert np.abs(ep.u_cmd).max() <= 4.0
  du = np.diff(np.vstack([np.zeros(2), ep.u_cmd]), axis=0)
  assert np.abs(du).max() <= 1.5 + 1e-12
  assert np.abs(ep.u_cmd).max() >= 4.0 - 1e-9 or np.abs(du).max() >= 1.5 - 1e-9  # bounds bind


def test_solver_failure_keeps_run_alive_and_is_counted(robot):
  c = MPCController(P, u_limit=5.0, solver="osqp", osqp_settings={"max_iter": 1})
  sc = Scenario(name="tilt", duration=2.0, initial=(0.0, 0.02, 0.0, 0.0, 0.0, 0.0))
  ep = sim.run(robot, c, sc)
  assert ep.status in (sim.EpisodeStatus.FELL, sim.EpisodeStatus.COMPLETED)
  m = ep.metrics()
  assert m["solver_failures"] == ep.tc.size > 0
  # no plan was ever accepted: the fallback holds the last input (0 V)
  np.testing.assert_array_equal(ep.u_cmd, 0.0)


def test_failure_applies_the_next_move_of_the_previous_plan():
  good = MPCController(P, u_limit=5.0, m=3)
  # the same MPC whose every solve fails: one OSQP iteration, from cold
  bad = MPCController(P, u_limit=5.0, m=3, solver="osqp", osqp_settings={"max_iter": 1})
  x = np.zeros(6)
  ref = np.zeros((good.p + 1, 3))
  ref[:, 0] = 1.0
  s0 = good.solve(MPCState(), x, ref)
  assert s0.info.status is ControlStatus.OK and s0.plan.shape == (3, 2)
  plan = s0.plan
  assert np.abs(plan[1:]).max() > 1e-3  # later moves that show whether they are applied
  x1 = x + np.array([0.0, 0.05, 0.0, 0.3, 0.0, 0.0])
  s1 = bad.solve(s0.state, x1, 3 * ref)
  s2 = bad.solve(s1.state, 2 * x1, -ref)
  s3 = bad.solve(s2.state, -x1, ref)
  assert [s.info.status for s in (s1, s2, s3)] == [ControlStatus.FAILED] * 3
  assert s1.z is None and s1.stage is None and s1.plan is plan
  np.testing.assert_allclose(s1.u, np.clip(s0.u + plan[1], -5, 5))
  np.testing.assert_allclose(s2.u, np.clip(s1.u + plan[2], -5, 5))
  np.testing.assert_allclose(s3.u, s2.u)  # plan used up: hold


def test_first_failure_holds_zero_input():
  bad = MPCController(P, u_limit=5.0, solver="osqp", osqp_settings={"max_iter": 1})
  x = np.array([0.0, 0.05, 0.0, 0.3, 0.0, 0.0])
  step = bad.solve(MPCState(), x, np.ones((bad.p + 1, 3)))
  assert step.info.status is ControlStatus.FAILED and step.plan is None
  np.testing.assert_array_equal(step.u, 0.0)


def test_reset_makes_runs_repeatable(robot):
  c = MPCController(P, u_limit=5.0, psi_limit=0.01)
  sc = Scenario(name="p", duration=2.0, references=(Reference("position", "step", 0.2, 0.2),))
  a = sim.run(robot, c, sc)
  b = sim.run(robot, c, sc)
  np.testing.assert_array_equal(a.u_cmd, b.u_cmd)


# --- the public API: solve(), settings ---------------------------------------------------


@pytest.mark.parametrize(
  "kw",
  [
    {},
    {"u_limit": 5.0},
    {"u_limit": 5.0, "solver": "osqp"},
    {"u_limit": 5.0, "psi_limit": 0.01},
    {"u_limit": 5.0, "psi_limit": 0.01, "formulation": "prestabilised", "p": 30, "m": 30},
  ],
  ids=["closed-form", "u", "u-osqp", "u-psi", "u-psi-prestabilised"],
)
def test_calls_equal_solve_chained_through_the_returned_state(kw):
  """controller(t, x, ref) is solve() with the memory kept: the same inputs
  bit for bit (both controllers' solver stages see the same sequence)."""
  called, solved = MPCController(P, **kw), MPCController(P, **kw)
  state = MPCState()
  x = np.array([0.0, 0.03, 0.0, 0.1, 0.0, 0.0])
  Ad, Bd, _ = analytic.discretize(P, TS)
  u_max, n_sat, n_failed = 0.0, 0, 0
  for k in range(25):
    ref = np.zeros((called.p + 1, 3))
    ref[:, 0] = 12.5 if k >= 3 else 0.0  # drives the 5 V and the pitch bound
    u, info = called(0.1 * k, x, ref)
    before = solved.state
    step = solved.solve(state, x, ref)
    assert solved.state is before  # solve() leaves the controller's memory alone
    np.testing.assert_array_equal(u, step.u)
    assert dataclasses.replace(step.info, solve_time=info.solve_time) == info  # all but timing
    np.testing.assert_array_equal(called.plan(), step.plan)
    np.testing.assert_array_equal(called.last_input, step.state.u_prev)
    np.testing.assert_array_equal(step.state.x_prev, x)
    state = step.state
    u_max, n_sat = max(u_max, float(np.abs(u).max())), n_sat + info.saturated
    n_failed += info.status is ControlStatus.FAILED
    x = Ad @ x + Bd @ u
  # what each case exercised (measured: 12 V unbounded; with OSQP 6 clipped
  # periods and 8 failures, the fallback; the soft stage at least once)
  if not kw:
    assert u_max > 5.0
  elif "psi_limit" not in kw:
    assert n_sat > 0 and (n_failed > 0) == (kw.get("solver") == "osqp")
  elif "formulation" not in kw:
    assert called.stage_counts[1] >= 1 and sum(called.stage_counts) == 25
  else:  # the long horizon keeps the bound feasible: the hard QP every period
    assert called.stage_counts == [25, 0]


def test_solve_is_a_function_of_its_arguments():
  c = MPCController(P)  # closed form: no solver state at all
  x_prev, x, u_prev, ref = _random_case(np.random.default_rng(11), c.p)
  state = MPCState(x_prev=x_prev, u_prev=u_prev)
  a = c.solve(state, x, ref)
  c(0.0, -x, 2 * ref)  # the controller's own memory changes ...
  b = c.solve(state, x, ref)  # ... not what solve() gives
  np.testing.assert_array_equal(a.u, b.u)
  np.testing.assert_array_equal(a.z, b.z)
  # x_prev = None is the first call after reset(): dx_m = 0
  first = c.solve(MPCState(), x, ref)
  same = c.solve(MPCState(x_prev=x, u_prev=np.zeros(2)), x, ref)
  np.testing.assert_array_equal(first.u, same.u)
  assert not np.array_equal(first.u, a.u)


def test_settings_record_is_json_and_rebuilds_the_settings():
  c = MPCController(P, u_limit=5.0, psi_limit=0.01, Qy=(1.0, 2.0, 3.0), osqp_settings={"eps_abs": 1e-6})
  rec = c.settings()
  assert json.loads(json.dumps(rec)) == rec
  fields = {f.name for f in dataclasses.fields(MPCSettings)}
  assert set(rec) == fields | {"type", "solved_by", "hessian_condition"}
  assert rec["type"] == "mpc" and rec["solved_by"] == "daqp + exact soft bound"
  assert rec["Qy"] == [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]]
  assert rec["osqp_settings"]["eps_abs"] == 1e-6 and rec["osqp_settings"]["rho"] == 3.0
  assert MPCSettings(**{k: rec[k] for k in fields}) == c.config
  assert MPCController(P).settings()["solved_by"] == "closed form"
  assert MPCController(P, solver="osqp").settings()["solved_by"] == "osqp"
  assert MPCController(P, u_limit=5.0).settings()["solved_by"] == "daqp"


def test_settings_are_frozen_and_revalidated_on_replace():
  cfg = MPCSettings(u_limit=5)
  assert cfg.u_limit == 5.0 and cfg.R_du == ((0.1, 0.0), (0.0, 0.1))
  with pytest.raises(dataclasses.FrozenInstanceError):
    cfg.p = 3
  with pytest.raises(TypeError):
    cfg.osqp_settings["rho"] = 1.0  # read-only view of the complete settings
  with pytest.raises(InputError, match="^m must"):
    dataclasses.replace(cfg, m=0)
  # a config and keyword options: the options replace its fields
  c = MPCController(P, config=cfg, p=15, m=3)
  assert (c.p, c.m, c.u_limit, c.preview) == (15, 3, 5.0, 15)
  assert c.qp.nv == 6


# --- input checks ---------------------------------------------------------------------


@pytest.mark.parametrize(
  "kwargs,word",
  [
    (dict(p=0), "p"),
    (dict(m=3, p=2), "control horizon m"),
    (dict(p=2.5), "p"),
    (dict(m=True), "m"),
    (dict(u_limit=-1.0), "u_limit"),
    (dict(psi_limit=0.0), "psi_limit"),
    (dict(du_limit=float("nan")), "du_limit"),
    (dict(R_du=0.0), "R_du"),
    (dict(Qy=(1, 2)), "Qy"),
    (dict(R_u="big"), "R_u"),
    (dict(u_target=(1.0,)), "u_target"),
    (dict(u_target=(1.0, float("inf"))), "u_target[1]"),
    (dict(solver="cvx"), "solver"),
    (dict(osqp_settings={"eps": 1}), "osqp_settings"),
    (dict(osqp_settings=3), "osqp_settings"),
    (dict(soft_weights=(1.0, 0.0)), "soft_weights[1]"),
    (dict(soft_weights=(-1.0, 1.0)), "soft_weights[0]"),
    (dict(soft_weights=1.0), "soft_weights"),
    (dict(inaccurate_tol=0), "inaccurate_tol"),
    (dict(Ts=0.0), "Ts"),
    (dict(model=(np.eye(6), np.zeros((6, 1)))), "model"),
    (dict(formulation="dual"), "formulation"),
    (dict(psi_backoff=1.0), "psi_backoff"),
    (dict(psi_backoff=-0.1), "psi_backoff"),
    (dict(terminal_cost="yes"), "terminal_cost"),
    (dict(daqp_settings={"tol": 1}), "daqp_settings"),
    (dict(max_condition=0), "max_condition"),
    (dict(solver="quadprog"), "solver"),
  ],
)
def test_bad_options_raise_naming_the_argument(kwargs, word):
  # the message starts with the option's name (one line for the CLI)
  with pytest.raises(InputError, match=rf"^{re.escape(word)}(?!\w)"):
    MPCController(P, **kwargs)


def test_bad_reference_shape_raises():
  c = MPCController(P)
  with pytest.raises(ValueError, match="ref must have shape"):
    c(0.0, np.zeros(6), np.zeros((3, 3)))


def test_a_horizon_beyond_double_precision_is_refused_clearly():
  """At p = 30 the unstable mode makes the velocity form's condensed Hessian
  numerically indefinite (cond ~1e18): construction must say so, naming p,
  the number and the remedy."""
  with pytest.raises(
    ValueError,
    match=r"p = 30, m = 2: the velocity QP's Hessian has "
    r"condition number .* formulation='prestabilised'",
  ):
    MPCController(p=30, u_limit=5.0)


@pytest.mark.parametrize(
  "Ts, why", [(10.0, "the predictions over the horizon overflow"), (1.0, "condition number")]
)
def test_a_period_the_horizon_cannot_hold_is_refused_without_warnings(Ts, why):
  """`twsbr run --controller mpc --Ts 10` printed RuntimeWarnings (overflow in
  the prediction matrices) and then ended in controller_error with u = NaN."""
  import warnings

  from twsbr_mj.core.errors import InputError

  with warnings.catch_warnings():
    warnings.simplefilter("error")
    with pytest.raises(InputError, match=why):
      MPCController(P, Ts=Ts)
