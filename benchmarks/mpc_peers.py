"""Our MPC against the tools a user would pick instead, on the same problem.

The paper's MPC (p = 10, m = 2, |u| <= 5 V, Q_y = I on y = [theta, psi, phi],
R_du = 0.1 I, velocity form: decision variables are the input moves du) is
solved over the states of one recorded closed-loop episode by

  (a) ours: ``twsbr_mj.controllers.mpc.MPCController`` (condensed QP, OSQP);
  (b) CVXPY with parameters (DPP), solver OSQP, the natural sparse form
      (augmented states as variables, dynamics as equality constraints);
  (c) do-mpc (CasADi + IPOPT), a discrete model of the augmented states;
  (d) python-control ``OptimalControlProblem.compute_mpc`` (the solver inside
      ``create_mpc_iosystem``; scipy SLSQP over the inputs, shooting).

Every solver gets, at each recorded step k, the same data: x(k), x(k-1),
u(k-1) (ours, as applied) and the reference over the horizon, so each solves
the same QP and no difference compounds. Each step's solvers are called one
after another (interleaved), each warm-started from its own previous solve.
Reported: median and p99 time per step (the whole call a user makes: setting
parameters and solving), setup time (construction and first solve), and the
largest difference of the first applied input from ours and from an exact
solution of the QP (active-set enumeration of our condensed QP, 4 variables).

What the peers cannot pose directly is modelled, and said so in the table:
do-mpc and python-control have no control horizon and no move (du) input,
so their input is du on a model that carries u(k-1) as a state and ignores
du after m moves (a time-varying mask); python-control's cost cannot depend
on time, so a step counter state picks the reference. The problem solved is
the same; the work each tool does for it is not.

Our MPC is a required part of the package and is imported directly; the
peers are optional (the ``bench`` extra): missing ones are reported and
skipped. ``python -m benchmarks.mpc_peers [--smoke]``
"""

from __future__ import annotations

import contextlib
import io
import itertools
import sys
import time
import warnings

import numpy as np

from benchmarks import _harness
from twsbr_mj.controllers.mpc import DEFAULT_QY, DEFAULT_R_DU, MPCController
from twsbr_mj.core.tables import format_table
from twsbr_mj.robot import analytic
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

NAME = "mpc_peers"
TARGETS = {"median_us": 50.0, "vs_cvxpy": 20.0, "vs_do_mpc": 40.0}
TOL_V = 1e-4  # expected agreement of the first applied input
PYTHON_CONTROL_STEPS = 40  # python-control takes ~0.5 s per solve: the first steps only


def paper_problem(params):
  """The paper's MPC settings and the velocity-form prediction model, built
  here from the analytic model (independently of the controller's code)."""
  settings = _harness.paper_mpc_settings()
  Ts = settings["Ts"]
  Ad, Bd, C = analytic.discretize(params, Ts)
  n, ny = analytic.NX, analytic.NY
  # x_a = [dx_m; y]: x_a(k+1) = Ae x_a(k) + Be du(k), y = Ce x_a
  Ae = np.block([[Ad, np.zeros((n, ny))], [C @ Ad, np.eye(ny)]])
  Be = np.vstack([Bd, C @ Bd])
  Ce = np.hstack([np.zeros((ny, n)), np.eye(ny)])
  return {
    "Ts": Ts,
    "p": settings["p"],
    "m": settings["m"],
    "Qy": DEFAULT_QY * np.eye(ny),
    "R_du": DEFAULT_R_DU * np.eye(analytic.NU),
    "u_limit": settings["u_limit"],
    "Ad": Ad,
    "Bd": Bd,
    "C": C,
    "Ae": Ae,
    "Be": Be,
    "Ce": Ce,
  }


def episode_scenario() -> scenarios.Scenario:
  """The paper-style pulse from a 0.15 rad tilt with two 1.5 N pushes, so that
  the 5 V bound is active at some steps (the plain pulse never reaches it)."""
  pushes = tuple(
    scenarios.Disturbance(kind="push", value=(f, 0.0), start=t0, duration=0.1)
    for t0, f in ((3.5, 1.5), (10.5, -1.5))
  )
  return scenarios.BUILTIN["pulse"].with_changes(
    name="pulse_tilt_push", initial=(0.0, 0.15, 0.0, 0.0, 0.0, 0.0), disturbances=pushes
  )


def record(robot: RobotModel, prob: dict, scenario: scenarios.Scenario, n_max: int | None):
  """Run our MPC in closed loop; return every step's QP data."""
  ctrl = MPCController(robot.params, Ts=prob["Ts"], p=prob["p"], m=prob["m"], u_limit=prob["u_limit"])
  ep = sim.run(robot, ctrl, scenario)
  n = ep.tc.size if n_max is None else min(n_max, ep.tc.size)
  p = prob["p"]
  ref = scenario.reference(prob["Ts"] * np.arange(ep.tc.size + p + 1), robot.params.R)
  X = ep.xc[:n]
  Xp = np.vstack([X[:1], X[:-1]])  # the controller takes x(-1) = x(0)
  U = ep.u_cmd[:n]
  Up = np.vstack([np.zeros((1, analytic.NU)), U[:-1]])
  R = np.stack([ref[k : k + p + 1] for k in range(n)])
  return {
    "status": ep.status.value,
    "X": X,
    "Xp": Xp,
    "Up": Up,
    "R": R,
    "U": U,
    "scenario": scenario.name,
    "n": n,
  }


# --- the solvers ---------------------------------------------------------------


class Ours:
  name = "ours (condensed QP, OSQP)"
  key = "ours"

  def __init__(self, params, prob):
    self.ctrl = MPCController(params, Ts=prob["Ts"], p=prob["p"], m=prob["m"], u_limit=prob["u_limit"])
    self.Ts = prob["Ts"]

  def reset(self):
    self.ctrl.reset()

  def solve(self, k, x, xp, up, ref):
    # the controller keeps x(k-1), u(k-1) itself; called in order it sees
    # exactly the recorded ones
    u, _ = self.ctrl(k * self.Ts, x, ref)
    return u


class CvxpyMPC:
  name = "CVXPY (DPP) + OSQP"
  key = "cvxpy"
  note = "sparse form: augmented states are variables"

  def __init__(self, params, prob, cp):
    self.cp = cp
    Ae, Be, Ce = prob["Ae"], prob["Be"], prob["Ce"]
    p, m, na = prob["p"], prob["m"], Ae.shape[0]
    self.xa0 = cp.Parameter(na)
    self.up = cp.Parameter(analytic.NU)
    self.r = cp.Parameter((p, analytic.NY))
    xa = cp.Variable((p + 1, na))
    du = cp.Variable((m, analytic.NU))
    cons = [xa[0] == self.xa0]
    Lq = np.linalg.cholesky(prob["Qy"]).T
    Lr = np.linalg.cholesky(prob["R_du"]).T
    cost = 0
    u = self.up
    for i in range(p):
      move = du[i] if i < m else 0
      cons.append(xa[i + 1] == Ae @ xa[i] + (Be @ move if i < m else 0))
      # sum_squares(L e) = e'Qe with Q = L'L: DPP (quad_form of a parameter-affine
      # expression is not)
      cost += cp.sum_squares(Lq @ (Ce @ xa[i + 1] - self.r[i]))
      if i < m:
        cost += cp.sum_squares(Lr @ du[i])
        u = u + du[i]
        cons += [u <= prob["u_limit"], u >= -prob["u_limit"]]
    self.du = du
    self.prob = cp.Problem(cp.Minimize(cost), cons)
    assert self.prob.is_dpp()
    self.C = prob["C"]
    # tighter than OSQP's default (1e-3) so that the answer is the QP's
    self.opts = {"eps_abs": 1e-6, "eps_rel": 1e-6, "polish": True}

  def reset(self):
    pass

  def solve(self, k, x, xp, up, ref):
    self.xa0.value = np.concatenate([x - xp, self.C @ x])
    self.up.value = up
    self.r.value = ref[1:]
    self.prob.solve(solver=self.cp.OSQP, warm_start=True, **self.opts)
    return up + self.du.value[0]


class CvxpyCondensed(CvxpyMPC):
  name = "CVXPY (DPP) + OSQP, condensed"
  key = "cvxpy_condensed"
  note = "condensed by hand: only the 4 moves are variables"

  def __init__(self, params, prob, cp):
    self.cp = cp
    F, Phi, S, T = prediction(prob)
    p, m, na = prob["p"], prob["m"], prob["Ae"].shape[0]
    self.xa0 = cp.Parameter(na)
    self.up = cp.Parameter(analytic.NU)
    self.r = cp.Parameter((p, analytic.NY))
    dU = cp.Variable(m * analytic.NU)
    Lq = np.kron(np.eye(p), np.linalg.cholesky(prob["Qy"]).T)
    Lr = np.kron(np.eye(m), np.linalg.cholesky(prob["R_du"]).T)
    err = Phi @ dU + F @ self.xa0 - cp.reshape(self.r, (p * analytic.NY,), order="C")
    u = T @ self.up + S @ dU
    self.prob = cp.Problem(
      cp.Minimize(cp.sum_squares(Lq @ err) + cp.sum_squares(Lr @ dU)),
      [u <= prob["u_limit"], u >= -prob["u_limit"]],
    )
    assert self.prob.is_dpp()
    self.dU = dU
    self.du = None
    self.C = prob["C"]
    self.opts = {"eps_abs": 1e-6, "eps_rel": 1e-6, "polish": True}

  def solve(self, k, x, xp, up, ref):
    self.xa0.value = np.concatenate([x - xp, self.C @ x])
    self.up.value = up
    self.r.value = ref[1:]
    self.prob.solve(solver=self.cp.OSQP, warm_start=True, **self.opts)
    return up + self.dU.value[: analytic.NU]


class DoMPC:
  name = "do-mpc (CasADi + IPOPT)"
  key = "do_mpc"
  note = "du input on a model carrying u(k-1); du masked after m moves"

  def __init__(self, params, prob, do_mpc):
    import casadi

    Ae, Be, Ce = prob["Ae"], prob["Be"], prob["Ce"]
    p, m, na = prob["p"], prob["m"], Ae.shape[0]
    model = do_mpc.model.Model("discrete")
    xa = model.set_variable("_x", "xa", shape=(na, 1))
    up = model.set_variable("_x", "up", shape=(analytic.NU, 1))
    du = model.set_variable("_u", "du", shape=(analytic.NU, 1))
    r = model.set_variable("_tvp", "r", shape=(analytic.NY, 1))  # r(k+i+1) at stage i
    mask = model.set_variable("_tvp", "mask", shape=(1, 1))  # 1 for the first m moves
    move = mask * du
    xa_next = casadi.DM(Ae) @ xa + casadi.DM(Be) @ move
    e = casadi.DM(Ce) @ xa_next - r  # y(k+i+1) - r(k+i+1)
    model.set_expression("track", e.T @ casadi.DM(prob["Qy"]) @ e)
    model.set_expression("moves", du.T @ casadi.DM(prob["R_du"]) @ du)
    model.set_rhs("xa", xa_next)
    model.set_rhs("up", up + move)
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = p
    mpc.settings.t_step = prob["Ts"]
    mpc.settings.store_full_solution = False
    mpc.settings.supress_ipopt_output()
    mpc.set_objective(lterm=model.aux["track"] + model.aux["moves"], mterm=casadi.DM(0.0))
    mpc.set_rterm(du=0.0)  # the moves are the input itself: their cost is in lterm
    mpc.bounds["lower", "_x", "up"] = -prob["u_limit"]  # u(k+i) = up at stage i+1
    mpc.bounds["upper", "_x", "up"] = prob["u_limit"]
    tvp = mpc.get_tvp_template()
    self._ref = np.zeros((p, analytic.NY))

    def tvp_fun(_t):
      for i in range(p + 1):
        tvp["_tvp", i, "r"] = self._ref[min(i, p - 1)]
        tvp["_tvp", i, "mask"] = 1.0 if i < m else 0.0
      return tvp

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    self.mpc = mpc
    self.C = prob["C"]
    self._started = False

  def reset(self):
    pass

  def solve(self, k, x, xp, up, ref):
    self._ref[:] = ref[1:]
    x0 = np.concatenate([x - xp, self.C @ x, up])[:, None]
    with warnings.catch_warnings():  # casadi's FutureWarning about numpy mode
      warnings.simplefilter("ignore", FutureWarning)
      if not self._started:
        self.mpc.x0 = x0
        self.mpc.set_initial_guess()
        self._started = True
      du = self.mpc.make_step(x0)
    return up + np.asarray(du).ravel()


class PythonControlMPC:
  name = "python-control compute_mpc (SLSQP)"
  key = "python_control"
  note = (
    "no du or control-horizon form, cost cannot see time: du input on a model carrying "
    "u(k-1) and a step counter; numerical gradients"
  )

  def __init__(self, params, prob, ct):
    import control.optimal as opt

    Ae, Be, Ce = prob["Ae"], prob["Be"], prob["Ce"]
    p, m, na = prob["p"], prob["m"], Ae.shape[0]
    nu, ny = analytic.NU, analytic.NY
    self._ref = np.zeros((p + 1, ny))
    Qy, R_du = prob["Qy"], prob["R_du"]

    def update(t, z, v, params={}):
      xa, up, tau = z[:na], z[na : na + nu], z[-1]
      move = v if tau < m - 0.5 else np.zeros(nu)
      return np.concatenate([Ae @ xa + Be @ move, up + move, [tau + 1.0]])

    def output(t, z, v, params={}):
      return z

    nz = na + nu + 1
    sys_ = ct.nlsys(update, output, states=nz, inputs=nu, outputs=nz, dt=prob["Ts"])

    def stage_cost(z, v):
      i = int(round(z[-1]))
      e = Ce @ z[:na] - self._ref[i]  # the i = 0 term is a constant
      return float(e @ Qy @ e + v @ R_du @ v)

    def terminal_cost(z, v):
      e = Ce @ z[:na] - self._ref[p]
      return float(e @ Qy @ e + v @ R_du @ v)  # v at the last point: driven to 0

    lb = np.full(nz, -np.inf)
    ub = np.full(nz, np.inf)
    lb[na : na + nu] = -prob["u_limit"]
    ub[na : na + nu] = prob["u_limit"]
    cons = [opt.state_range_constraint(sys_, lb, ub)]
    self.ocp = opt.OptimalControlProblem(
      sys_,
      np.arange(p + 1) * prob["Ts"],
      stage_cost,
      trajectory_constraints=cons,
      terminal_cost=terminal_cost,
      minimize_method="SLSQP",
      minimize_options={"ftol": 1e-10, "maxiter": 500},
    )
    self.C = prob["C"]
    self.nu = nu

  def reset(self):
    pass

  def solve(self, k, x, xp, up, ref):
    self._ref[:] = ref
    z0 = np.concatenate([x - xp, self.C @ x, up, [0.0]])
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
      warnings.simplefilter("ignore")  # compute_mpc prints a summary per solve
      v = self.ocp.compute_mpc(z0)
    # warm start: the plan shifted by one step (what create_mpc_iosystem does)
    guess = self.ocp.last_coeffs if hasattr(self.ocp, "last_coeffs") else None
    if guess is not None and np.all(np.isfinite(guess)):
      g = np.asarray(guess).reshape(self.nu, -1)
      self.ocp.initial_guess = np.hstack([g[:, 1:], g[:, -1:]]).reshape(-1)
    if v is None:
      return np.full(self.nu, np.nan)
    return up + np.asarray(v).ravel()


PEER_NAMES = {c.key: c.name for c in (CvxpyMPC, CvxpyCondensed, DoMPC, PythonControlMPC)}


# --- exact reference -------------------------------------------------------------


def prediction(prob):
  """Condensed prediction over the horizon: Y = F x_a + Phi dU (Y stacks
  y(k+1..k+p)), and u(k+i) = T u(k-1) + S dU for i = 0..m-1."""
  Ae, Be, Ce = prob["Ae"], prob["Be"], prob["Ce"]
  p, m, nu, ny = prob["p"], prob["m"], analytic.NU, analytic.NY
  F = np.vstack([Ce @ np.linalg.matrix_power(Ae, i) for i in range(1, p + 1)])
  Phi = np.zeros((p * ny, m * nu))
  for i in range(1, p + 1):
    for j in range(min(i, m)):
      Phi[(i - 1) * ny : i * ny, j * nu : (j + 1) * nu] = Ce @ np.linalg.matrix_power(Ae, i - 1 - j) @ Be
  S = np.kron(np.tril(np.ones((m, m))), np.eye(nu))
  T = np.tile(np.eye(nu), (m, 1))
  return F, Phi, S, T


def condensed(prob):
  """Our own condensation of the problem: min dU'H dU/2 + g'dU, l <= S dU <= u.

  Returns a function (x, x_prev, u_prev, ref) -> (H, g, S, l, u)."""
  F, Phi, S, T = prediction(prob)
  p, m, C = prob["p"], prob["m"], prob["C"]
  Qbar = np.kron(np.eye(p), prob["Qy"])
  H = 2 * (Phi.T @ Qbar @ Phi + np.kron(np.eye(m), prob["R_du"]))
  lim = prob["u_limit"]

  def make(x, xp, up, ref):
    xa = np.concatenate([x - xp, C @ x])
    g = 2 * Phi.T @ Qbar @ (F @ xa - ref[1:].ravel())
    return H, g, S, -lim - T @ up, lim - T @ up

  return make


def exact_solution(H, g, S, lo, hi) -> np.ndarray:
  """argmin z'Hz/2 + g'z s.t. lo <= Sz <= hi exactly, by enumerating active
  sets (tiny: 4 variables, 4 two-sided rows) and checking the KKT conditions."""
  nc, nz = S.shape
  for combo in itertools.product((0, -1, 1), repeat=nc):  # 0 free, -1 at lo, +1 at hi
    act = [i for i in range(nc) if combo[i]]
    b = np.array([lo[i] if combo[i] < 0 else hi[i] for i in act])
    K = np.block([[H, S[act].T], [S[act], np.zeros((len(act), len(act)))]])
    try:
      sol = np.linalg.solve(K, np.concatenate([-g, b]))
    except np.linalg.LinAlgError:
      continue
    z, lam = sol[:nz], sol[nz:]
    Sz = S @ z
    if np.any(Sz < lo - 1e-9) or np.any(Sz > hi + 1e-9):
      continue
    # Lagrangian z'Hz/2 + g'z + lam'(S_a z - b): lam >= 0 at an upper bound, <= 0 at a lower
    if any(combo[i] * lam[j] < -1e-9 for j, i in enumerate(act)):
      continue
    return z
  raise RuntimeError("no active set satisfies the KKT conditions")


def tolerance_diagnosis(params, prob, rec, make_qp, *, eps: float = 1e-7) -> dict:
  """Our controller with tighter OSQP tolerances: its distance from the exact
  solution (of the QP posed with its own previous input) and its speed."""
  ctrl = MPCController(
    params,
    Ts=prob["Ts"],
    p=prob["p"],
    m=prob["m"],
    u_limit=prob["u_limit"],
    osqp_settings={"eps_abs": eps, "eps_rel": eps},
  )
  errs, times = [], []
  for rep in range(2):
    ctrl.reset()
    up = np.zeros(analytic.NU)
    for k in range(rec["n"]):
      x, xp, r = rec["X"][k], rec["Xp"][k], rec["R"][k]
      t0 = time.perf_counter()
      u, _ = ctrl(k * prob["Ts"], x, r)
      times.append(time.perf_counter() - t0)
      if rep == 0:
        errs.append(float(np.abs(u - up - exact_solution(*make_qp(x, xp, up, r))[: analytic.NU]).max()))
      up = u.copy()
  return {"eps": eps, "max_err_V": max(errs), "median_us": 1e6 * float(np.median(times))}


# --- the benchmark ---------------------------------------------------------------


def _quiet_import(module: str):
  with warnings.catch_warnings():  # do-mpc warns about optional features at import
    warnings.simplefilter("ignore")
    return _harness.optional_import(module)


def _make_peers(params, prob, *, skip_python_control: bool):
  peers, missing = [], []
  cp = _harness.optional_import("cvxpy")
  for key, mod, make in (
    ("cvxpy", cp, lambda: CvxpyMPC(params, prob, cp)),
    ("cvxpy_condensed", cp, lambda: CvxpyCondensed(params, prob, cp)),
    ("do_mpc", _quiet_import("do_mpc"), None),
    ("python_control", _harness.optional_import("control"), None),
  ):
    if key == "do_mpc" and mod is not None:
      make = lambda mod=mod: DoMPC(params, prob, mod)
    if key == "python_control" and mod is not None:
      if skip_python_control:
        missing.append((key, "skipped in smoke mode (~0.5 s per solve)"))
        continue
      make = lambda mod=mod: PythonControlMPC(params, prob, mod)
    if mod is None:
      missing.append((key, "not installed (pip install 'twsbr-mj[bench]')"))
      continue
    peers.append((key, make))
  return peers, missing


def run(*, smoke: bool) -> dict:
  robot = RobotModel()
  prob = paper_problem(robot.params)
  n_max = 12 if smoke else None
  rec = record(robot, prob, episode_scenario(), n_max)
  n = rec["n"]
  X, Xp, Up, R = rec["X"], rec["Xp"], rec["Up"], rec["R"]
  passes = 1 if smoke else 3

  # setup = construction and the first solve (CVXPY compiles then)
  solvers = {}
  setup = {}
  t0 = time.perf_counter()
  ours = Ours(robot.params, prob)
  ours.reset()
  ours.solve(0, X[0], Xp[0], Up[0], R[0])
  setup["ours"] = time.perf_counter() - t0
  solvers["ours"] = ours
  peer_makers, missing = _make_peers(robot.params, prob, skip_python_control=smoke)
  names = {"ours": Ours.name}
  notes = {"ours": ""}
  errors = {}
  for key, make in peer_makers:
    try:
      with warnings.catch_warnings():  # casadi's FutureWarning about its numpy mode
        warnings.simplefilter("ignore", FutureWarning)
        t0 = time.perf_counter()
        s = make()
        s.solve(0, X[0], Xp[0], Up[0], R[0])
        setup[key] = time.perf_counter() - t0
      solvers[key] = s
      names[key], notes[key] = s.name, s.note
    except Exception as e:  # a peer that breaks is reported, not fatal
      errors[key] = repr(e)

  # exact solution of every step's QP (an independent condensation)
  make_qp = condensed(prob)
  exact = np.array(
    [up + exact_solution(*make_qp(x, xp, up, r))[: analytic.NU] for x, xp, r, up in zip(X, Xp, R, Up)]
  )
  n_active = int(np.sum(np.any(np.abs(exact) >= prob["u_limit"] - 1e-9, axis=1)))

  # Interleaved passes: each round runs every solver over the whole episode
  # (A, B, C, then C, B, A, ...). A pass keeps a solver's caches and warm
  # start as in a control loop; per-step alternation would make every call
  # of the fastest solver start cold after the slow ones.
  times = {k: [] for k in solvers}
  outputs = {k: np.full((n, analytic.NU), np.nan) for k in solvers}
  perf = time.perf_counter

  def one_pass(key: str, first: bool) -> None:
    s = solvers[key]
    s.reset()
    tt = times[key]
    for k in range(min(n, PYTHON_CONTROL_STEPS) if key == "python_control" else n):
      t0 = perf()
      try:
        u = s.solve(k, X[k], Xp[k], Up[k], R[k])
      except Exception as e:  # a failing step is counted, not fatal
        errors.setdefault(key, f"step {k}: {e!r}")
        u = np.full(analytic.NU, np.nan)
      tt.append(perf() - t0)
      if first:
        outputs[key][k] = u

  keys = list(solvers)
  for rep in range(passes):
    for key in keys if rep % 2 == 0 else keys[::-1]:
      if key == "python_control" and rep > 0:
        continue  # ~0.1 s per solve: one pass
      one_pass(key, rep == 0)

  ours_u = outputs["ours"]
  rows = []
  med_ours = float(np.median(times["ours"]))
  for key in solvers:
    tt = np.asarray(times[key])
    n_run = min(n, PYTHON_CONTROL_STEPS) if key == "python_control" else n
    out_k = outputs[key][:n_run]
    diff_ours = np.abs(out_k - ours_u[:n_run])
    diff_exact = np.abs(out_k - exact[:n_run])
    med = float(np.median(tt))
    rows.append(
      {
        "solver": names[key],
        "key": key,
        "steps": int(tt.size),
        "median_us": 1e6 * med,
        "p99_us": 1e6 * float(np.percentile(tt, 99)),
        "setup_ms": 1e3 * setup[key],
        "slower_than_ours": med / med_ours,
        "max_du_vs_ours_V": float(np.nanmax(diff_ours)) if key != "ours" else 0.0,
        "max_du_vs_exact_V": float(np.nanmax(diff_exact)),
        "failed_steps": int(np.sum(~np.all(np.isfinite(out_k), axis=1))),
        "note": notes.get(key, ""),
        "error": errors.get(key),
      }
    )
  for key, why in missing:
    rows.append({"solver": PEER_NAMES[key], "key": key, "note": why})
  for key, err in errors.items():
    if key not in solvers:
      rows.append({"solver": PEER_NAMES[key], "key": key, "note": f"failed: {err}"})

  by_key = {r["key"]: r for r in rows}
  checks = {
    "ours_median_us": med_ours * 1e6,
    "ours_median_ok": med_ours * 1e6 <= TARGETS["median_us"],
    "recorded_matches_ours": bool(np.array_equal(ours_u, rec["U"])),
  }
  # against the faster of the two CVXPY formulations
  cvx = [k for k in ("cvxpy", "cvxpy_condensed") if k in solvers]
  if cvx:
    best = min(cvx, key=lambda k: by_key[k]["slower_than_ours"])
    checks["cvxpy_best"] = best
    checks["cvxpy_speedup"] = by_key[best]["slower_than_ours"]
    checks["cvxpy_speedup_ok"] = by_key[best]["slower_than_ours"] >= TARGETS["vs_cvxpy"]
  for key, tgt in (("do_mpc", TARGETS["vs_do_mpc"]),):
    if key in solvers:
      checks[f"{key}_speedup"] = by_key[key]["slower_than_ours"]
      checks[f"{key}_speedup_ok"] = by_key[key]["slower_than_ours"] >= tgt
  table = format_table(
    rows,
    [
      ("solver", "solver", "s"),
      ("steps", "steps", "d"),
      ("median_us", "median [us]", ".1f"),
      ("p99_us", "p99 [us]", ".1f"),
      ("setup_ms", "setup [ms]", ".1f"),
      ("slower_than_ours", "x ours", ".1f"),
      ("max_du_vs_ours_V", "max|u-u_ours| [V]", ".1e"),
      ("max_du_vs_exact_V", "max|u-u_exact| [V]", ".1e"),
      ("failed_steps", "failed", "d"),
    ],
  )
  notes_txt = "\n".join(f"  {r['solver']}: {r['note']}" for r in rows if r.get("note"))
  worst = int(np.argmax(np.abs(ours_u - exact).max(axis=1)))
  err_ours = float(np.abs(ours_u - exact).max())
  checks["ours_vs_exact_V"] = err_ours
  checks["ours_vs_exact_ok"] = err_ours <= TOL_V
  if err_ours > TOL_V:
    peers_err = max(
      [
        r["max_du_vs_exact_V"]
        for r in rows
        if r.get("key") not in ("ours", None) and "max_du_vs_exact_V" in r
      ]
      or [np.nan]
    )
    peers_txt = f" while the peers are within {peers_err:.1e} V of it" if np.isfinite(peers_err) else ""
    diag = tolerance_diagnosis(robot.params, prob, rec, make_qp)
    checks["tight_tolerance"] = diag
    notes_txt += (
      f"\n  ours is {err_ours:.1e} V from the exact QP solution (worst at step {worst})"
      f"{peers_txt}: the difference is in our controller's solve, not in the problem "
      f"posed. With OSQP eps_abs = eps_rel = {diag['eps']:g} the same controller is "
      f"within {diag['max_err_V']:.1e} V of the exact solution (median "
      f"{diag['median_us']:.1f} us per step, measured right after)"
    )
  table += (
    f"\nepisode: {rec['scenario']} ({rec['status']}), {n} steps, 5 V bound active at "
    f"{n_active}; {passes} interleaved pass(es) (python-control: 1 pass over the first "
    f"{PYTHON_CONTROL_STEPS}); load "
    f"{_harness.loadavg()}\ntargets: ours median <= {TARGETS['median_us']:g} us, >= "
    f"{TARGETS['vs_cvxpy']:g}x CVXPY, >= {TARGETS['vs_do_mpc']:g}x do-mpc; "
    f"|u - u_ours| <= {TOL_V:g} V\n" + notes_txt
  )
  return {
    "problem": {k: prob[k] for k in ("Ts", "p", "m", "u_limit")},
    "episode": rec["scenario"],
    "steps": n,
    "steps_bound_active": n_active,
    "rows": rows,
    "checks": checks,
    "errors": errors,
    "table": table,
  }


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
