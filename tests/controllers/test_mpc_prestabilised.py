"""The prestabilised (dual-mode) MPC, the exact soft pitch bound, the
conditioning guard and the two QP backends, against references built
another way:

* the Riccati solution on the controllable subspace against the cost of a
  long simulation of its own closed loop, and against the DARE's residual;
* the prestabilised form against the paper's velocity form where both are
  well conditioned (the map from perturbations to moves is one-to-one);
* with a terminal cost and a constant reference the optimal perturbation is
  0 (the LQR is optimal for the infinite horizon): a closed-form answer;
* the soft bound's slack against the least violation found by an LP
  (scipy's HiGHS), and the soft answer against the hard-bounded QP solved by
  the other backend where that QP is feasible;
* DAQP against OSQP at tight tolerances.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.linalg
from scipy import optimize

from twsbr_mj.controllers.base import ControlStatus
from twsbr_mj.controllers.dare import controllable_basis, controllable_dare
from twsbr_mj.controllers.mpc import MPCController, MPCState
from twsbr_mj.controllers.mpc_prediction import augmented_model
from twsbr_mj.core.errors import InputError
from twsbr_mj.paper import study as bench
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import runner as sim

P = RobotParams()
TS = 0.1
TIGHT_OSQP = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polishing": True}


def _velocity_lqr_problem():
  Ad, Bd, C = analytic.discretize(P, TS)
  Ae, Be, Ce = augmented_model(Ad, Bd, C)
  return Ae, Be, Ce.T @ Ce, 0.1 * np.eye(2)


def _random_case(rng, p, *, scale_ref=2.0):
  scale = np.array([1.0, 0.01, 1.0, 0.1, 0.5, 1.0])
  x_prev = rng.normal(size=6) * scale
  x = x_prev + rng.normal(size=6) * 0.1 * scale
  u_prev = rng.uniform(-3.0, 3.0, size=2)
  ref = np.zeros((p + 1, 3))
  ref[:, 0] = rng.normal() * scale_ref
  ref[:, 2] = rng.normal() * 0.5
  ref[rng.integers(1, p) :, 0] += rng.normal() * scale_ref
  return x_prev, x, u_prev, ref


def _at(c, x_prev, x, u_prev, ref):
  c.reset()
  return c.solve(MPCState(x_prev=x_prev, u_prev=u_prev), x, ref)


# --- the Riccati equation on the controllable subspace --------------------------------


def test_velocity_form_has_one_uncontrollable_mode_at_one():
  Ae, Be, Q, R = _velocity_lqr_problem()
  assert controllable_basis(Ae, Be).shape[1] == Ae.shape[0] - 1
  # the left eigenvector no input moves: v' A = v', v' B = 0
  _, s, Vt = np.linalg.svd(np.hstack([Ae - np.eye(9), Be]).T)
  v = Vt[-1]
  assert s[-1] < 1e-12
  np.testing.assert_allclose(v @ Ae, v, atol=1e-12)
  np.testing.assert_allclose(v @ Be, 0.0, atol=1e-12)
  # scipy's DARE on the full model returns no solution of it (residual ~1)
  Pf = scipy.linalg.solve_discrete_are(Ae, Be, Q, R)
  res = Ae.T @ Pf @ Ae - Pf - Ae.T @ Pf @ Be @ np.linalg.solve(R + Be.T @ Pf @ Be, Be.T @ Pf @ Ae) + Q
  assert np.abs(res).max() > 1e-3


def test_subspace_dare_solves_the_riccati_equation_and_stabilises():
  Ae, Be, Q, R = _velocity_lqr_problem()
  sol = controllable_dare(Ae, Be, Q, R)
  T = sol.basis
  Ac, Bc, Qc, Pc = T.T @ Ae @ T, T.T @ Be, T.T @ Q @ T, T.T @ sol.P @ T
  res = Ac.T @ Pc @ Ac - Pc - Ac.T @ Pc @ Bc @ np.linalg.solve(R + Bc.T @ Pc @ Bc, Bc.T @ Pc @ Ac) + Qc
  assert np.abs(res).max() <= 1e-9 * np.abs(Pc).max()
  eig = np.abs(np.linalg.eigvals(Ac - Bc @ (sol.K @ T)))
  assert sol.radius == pytest.approx(eig.max()) and sol.radius < 0.75  # measured 0.70


def test_subspace_cost_to_go_equals_a_long_simulation():
  """x' P x is the summed stage cost of the closed loop u = -K x from x."""
  Ae, Be, Q, R = _velocity_lqr_problem()
  sol = controllable_dare(Ae, Be, Q, R)
  rng = np.random.default_rng(0)
  for _ in range(5):
    x0 = sol.basis @ rng.normal(size=sol.basis.shape[1])  # in the controllable subspace
    x, cost = x0.copy(), 0.0
    for _ in range(400):  # radius 0.70: 0.7^400 ~ 1e-62
      u = -sol.K @ x
      cost += x @ Q @ x + u @ R @ u
      x = Ae @ x + Be @ u
    assert x0 @ sol.P @ x0 == pytest.approx(cost, rel=1e-6)


# --- the prestabilised form against the velocity form and closed forms ---------------


@pytest.mark.parametrize("kw", [{}, {"u_limit": 4.0}], ids=["unconstrained", "u-bound"])
def test_prestabilised_equals_velocity_form_where_both_are_well_conditioned(kw):
  """p = m = N and no terminal cost: the same problem, decided in c or in du."""
  rng = np.random.default_rng(1)
  N = 10
  vel = MPCController(P, p=N, m=N, **kw)
  pre = MPCController(P, p=N, m=N, formulation="prestabilised", terminal_cost=False, **kw)
  # measured 6.2e4 and 5.4e2 (the terminal cost, left out here, brings it to 5.4)
  assert vel.condition > 1e4 > 1e3 > pre.condition
  n_bound = 0
  for _ in range(8):
    case = _random_case(rng, N, scale_ref=10.0)
    a, b = _at(vel, *case), _at(pre, *case)
    assert a.info.status is b.info.status is ControlStatus.OK
    np.testing.assert_allclose(b.u, a.u, atol=1e-6, rtol=0)
    n_bound += bool(kw) and bool(np.any(np.abs(a.u) >= 4.0 - 1e-9))
  assert n_bound >= 1 or not kw


def test_terminal_cost_makes_the_lqr_optimal_for_a_constant_reference():
  """Unconstrained, r constant over the horizon: the finite horizon plus the
  LQR's cost-to-go is the infinite-horizon problem, whose optimum is the LQR
  itself: c* = 0 and du = -K (x_a - [0; r]). This holds for states the model
  can produce (x = A x_prev + B u_prev): for those the velocity form's
  uncontrollable invariant is 0, so the cost-to-go is finite and is P's."""
  rng = np.random.default_rng(2)
  c = MPCController(P, p=15, m=15, formulation="prestabilised")
  K = c.prediction.gain
  for _ in range(5):
    x_prev, _, u_prev, ref = _random_case(rng, 15)
    x = c.Ad @ x_prev + c.Bd @ u_prev
    ref[:] = ref[0]
    step = _at(c, x_prev, x, u_prev, ref)
    np.testing.assert_allclose(step.z, 0.0, atol=1e-9)
    xa = np.concatenate([x - x_prev, c.C @ x - ref[1]])
    np.testing.assert_allclose(step.u, u_prev - K @ xa, atol=1e-9)


def test_long_horizons_are_accepted_and_well_conditioned():
  for N in (10, 30, 60):
    c = MPCController(P, p=N, m=N, formulation="prestabilised", u_limit=5.0, psi_limit=0.01)
    assert c.condition < 10.0  # measured 5.37 at every N


# --- the conditioning guard -------------------------------------------------------------


def test_guard_refuses_ill_conditioned_velocity_horizons_with_the_number_and_remedy():
  with pytest.raises(
    InputError,
    match=r"p = 20, m = 2: the velocity QP's Hessian has condition "
    r"number 1\.\de\+11 .*formulation='prestabilised'",
  ):
    MPCController(P, p=20, m=2, u_limit=5.0)
  # the paper preset is accepted as the paper states it, and records its number
  c = MPCController(P, u_limit=5.0, psi_limit=0.01)
  assert (c.p, c.m) == (10, 2) and 5e4 < c.settings()["hessian_condition"] < 6e4
  # a user who accepts the risk can raise the limit
  assert MPCController(P, p=20, m=2, max_condition=1e12).condition > 1e11


# --- the exact soft bound ------------------------------------------------------------------


def _least_violation(hard, w, rows) -> float:
  """min eps s.t. the hard rows with the pitch rows widened by eps (HiGHS LP)."""
  a, b = rows
  A, l, u = hard.A, hard.Gl @ w, hard.Gu @ w
  widen = np.zeros(A.shape[0])
  widen[a:b] = 1.0
  nz = hard.nz
  cost = np.zeros(nz + 1)
  cost[-1] = 1.0
  A_ub = np.vstack([np.hstack([A, -widen[:, None]]), np.hstack([-A, -widen[:, None]])])
  b_ub = np.concatenate([u, -l])
  for method in ("highs-ds", "highs-ipm"):  # HiGHS's simplex once gave up "not set" at N = 60
    res = optimize.linprog(
      cost, A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * nz + [(0, None)], method=method
    )
    if res.status == 0:
      return float(res.x[-1])
  raise AssertionError(res.message)


@functools.cache
def _case2_run(items):
  """The case-2 run of MPCController(**dict(items)) on the MuJoCo robot: its
  record and the reference the runner gave each call."""
  from twsbr_mj.robot.mjmodel import RobotModel

  c = MPCController(P, **dict(items))
  sc = bench.CASES["case2"]
  ep = sim.run(RobotModel(P), c, sc)
  return ep, sc.reference(TS * np.arange(ep.tc.size + c.preview + 1), P.R), c.preview


def _case2_states(controller_kw, n=40):
  """(x_prev, x, u_prev, ref) along a case-2 run of the controller,
  every other one perturbed so that some pitch bounds cannot be met."""
  ep, refs, preview = _case2_run(tuple(sorted(controller_kw.items())))
  rng = np.random.default_rng(5)
  out = []
  for k in np.linspace(1, ep.tc.size - 1, n).astype(int):
    x = ep.xc[k].copy()
    if len(out) % 2:  # tilted and falling: the bound cannot be met at once
      sign = rng.choice([-1, 1])
      x[1] += sign * rng.uniform(0.01, 0.08)
      x[3] += sign * rng.uniform(0.1, 0.8)
    out.append((ep.xc[k - 1], x, ep.u_cmd[k - 1], refs[k : k + preview + 1]))
  return out


@pytest.mark.parametrize("N", [10, 30, 60])
def test_soft_bound_is_exact_at_every_horizon(N):
  """Where the hard-bounded QP is feasible the soft answer is its minimiser
  (solved again by OSQP at 1e-10); where it is not, the slack is the least
  achievable violation (an LP)."""
  kw = dict(p=N, m=N, formulation="prestabilised", u_limit=5.0, psi_limit=0.01)
  c = MPCController(P, **kw)
  ref_solver = MPCController(P, solver="osqp", osqp_settings=TIGHT_OSQP, **kw)
  hard = c.hard_qp
  rows = hard.rows["psi"]
  n_feasible = n_infeasible = 0
  for x_prev, x, u_prev, ref in _case2_states(kw, n=16 if N == 60 else 24):
    step = _at(c, x_prev, x, u_prev, ref)
    assert step.info.status is ControlStatus.OK
    w = c._w.copy()  # the parameter vector of that solve
    eps_min = _least_violation(hard, w, rows)
    eps = float(step.z[-1])
    if eps_min <= 1e-9:
      n_feasible += 1
      assert eps <= 1e-9
      other = _at(ref_solver, x_prev, x, u_prev, ref)
      np.testing.assert_allclose(step.u, other.u, atol=1e-6, rtol=0)
    else:
      n_infeasible += 1
      assert eps == pytest.approx(eps_min, rel=2e-3, abs=1e-8)
  assert n_feasible >= 3 and n_infeasible >= 3  # both sides exercised


def test_fixed_penalty_is_not_exact_at_long_horizons_so_the_solver_raises_it():
  """The failure the certificate exists for: with the linear weight fixed at
  1e5 the N = 30 soft QP exceeds the least violation; the solver detects it,
  raises the weight and lands on the LP's figure."""
  kw = dict(p=30, m=30, formulation="prestabilised", u_limit=5.0, psi_limit=0.01)
  c = MPCController(P, **kw)
  raised = 0
  for x_prev, x, u_prev, ref in _case2_states(kw, n=24)[1::2]:
    _at(c, x_prev, x, u_prev, ref)
    raised += c.penalty_escalations > 0
  assert raised >= 1


# --- backends -------------------------------------------------------------------------


@pytest.mark.parametrize(
  "kw",
  [
    dict(u_limit=5.0, psi_limit=0.01),
    dict(p=30, m=30, formulation="prestabilised", u_limit=5.0, psi_limit=0.01, psi_backoff=0.05),
  ],
  ids=["paper-preset", "prestabilised-30"],
)
def test_daqp_and_osqp_agree_on_the_first_move(kw):
  d = MPCController(P, solver="daqp", **kw)
  o = MPCController(P, solver="osqp", osqp_settings=TIGHT_OSQP, **kw)
  worst = 0.0
  for case in _case2_states(kw, n=20):
    a, b = _at(d, *case), _at(o, *case)
    assert a.info.status is ControlStatus.OK and b.info.status is ControlStatus.OK
    worst = max(worst, float(np.abs(a.u - b.u).max()))
  assert worst <= 1e-6


def test_prestabilised_fallback_is_the_feedback_plus_the_shifted_plan():
  kw = dict(p=10, m=10, formulation="prestabilised", u_limit=5.0)
  good = MPCController(P, **kw)
  bad = MPCController(P, solver="osqp", osqp_settings={"max_iter": 1}, **kw)
  x = np.zeros(6)
  ref = np.zeros((11, 3))
  ref[:, 0] = 1.0
  s0 = good.solve(MPCState(), x, ref)
  x1 = x + np.array([0.0, 0.01, 0.0, 0.05, 0.0, 0.0])
  s1 = bad.solve(s0.state, x1, ref)
  assert s1.info.status is ControlStatus.FAILED and s1.plan is s0.plan
  # what the prediction says the move is for c = the plan shifted by one
  c_shift = np.concatenate([s0.plan[1:].ravel(), np.zeros(2)])
  w = bad._w
  du = bad.qp.M0 @ w + bad.qp.Mv @ c_shift
  np.testing.assert_allclose(s1.u, np.clip(s0.u + du, -5, 5), atol=1e-12)


# --- the bound between control instants ------------------------------------------------------


def test_backoff_tightens_the_predicted_bound_only():
  c = MPCController(P, u_limit=5.0, psi_limit=0.01, psi_backoff=0.05)
  assert c.psi_limit == 0.01 and c.config.predicted_psi_limit == pytest.approx(0.0095)
  hard = c.hard_qp
  a, _ = hard.rows["psi"]
  # the constant column of the upper pitch rows is the predicted bound
  assert hard.Gu[a, -1] == pytest.approx(0.0095)


# --- the command line -----------------------------------------------------------------------


def test_cli_runs_the_prestabilised_mpc_and_refuses_what_the_guard_refuses(cli_run):
  code, out, err = cli_run(
    [
      "run",
      "--controller",
      "mpc",
      "--formulation",
      "prestabilised",
      "--u-limit",
      "5",
      "--psi-limit",
      "0.01",
      "--psi-backoff",
      "0.05",
      "--scenario",
      "tilt",
      "--json",
    ]
  )
  assert code == 0, err
  import json

  m = json.loads(out)
  assert m["controller"].startswith("MPC pre-stabilised N=30") and m["status"] == "completed"
  code, _, err = cli_run(["run", "--controller", "mpc", "--horizon", "25"])
  assert code == 2 and "condition number" in err and "prestabilised" in err
  assert len(err.strip().splitlines()) == 1
  code, _, err = cli_run(["run", "--controller", "lqr", "--horizon", "3"])
  assert code == 2 and "--horizon applies to --controller mpc only" in err
