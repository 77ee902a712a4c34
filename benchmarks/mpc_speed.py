"""MPC compute per control period, with all Python glue, and OSQP settings.

Part 1, episodes: each MPC configuration runs the paper's case on the MuJoCo
robot (``twsbr_mj.bench.CASES``); the runner times every controller call
(``Episode.compute_time``: the whole ``controller(t, x, ref)`` call). Then the
same (x, ref) sequence is replayed through a fresh controller in a tight
loop (no physics in between), timed per call. LQR beside as the floor of
glue. Medians and p99 over the episode; target: median <= 50 us.

Part 2, OSQP settings (skipped with --smoke): the recorded case-2 sequence is
replayed with one setting changed at a time; each applied input is compared
with the exact minimiser of the same QP (clarabel, an interior-point solver,
at 1e-10 if installed; else the controller's own active-set solver), giving
accuracy vs time. Also: the condensed QP without the preconditioning, and
the public OSQP wrapper instead of its extension object.

``python -m benchmarks.mpc_speed [--smoke] [--out DIR]``
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import time

import numpy as np

from benchmarks import _harness
from twsbr_mj import bench, sim
from twsbr_mj.tables import format_table
from twsbr_mj.controllers.base import ControlStatus
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.controllers.mpc import DEFAULT_OSQP_SETTINGS, MPCController
from twsbr_mj.controllers.mpc_formulation import soft_feasible_point
from twsbr_mj.controllers.qp import ActiveSetStage
from twsbr_mj.mjmodel import RobotModel

NAME = "mpc_speed"
TARGET_MEDIAN_US = 50.0

CONFIGS = [
    # label, MPCController kwargs, case
    ("LQR (floor)", None, "case2"),
    ("MPC closed form", {}, "case2"),
    ("MPC via OSQP, unconstrained", {"solver": "osqp"}, "case2"),
    ("MPC |u|<=5V (case 1: bound inactive)", {"u_limit": bench.U_LIMIT}, "case1"),
    ("MPC |u|<=5V |psi|<=0.01", {"u_limit": bench.U_LIMIT, "psi_limit": bench.PSI_BOUND}, "case2"),
]


def _make(params, kw):
  return LQRController(params) if kw is None else MPCController(params, **kw)


def _replay(controller, ep, refs, *, repeats: int = 1) -> np.ndarray:
  """Per-call times [s] of the episode's (x, ref) sequence, median over repeats."""
  preview = int(getattr(controller, "preview", 0))
  times = np.empty((repeats, ep.tc.size))
  perf = time.perf_counter
  for r in range(repeats):
    controller.reset()
    for k in range(ep.tc.size):
      ref = _preview(refs, k, preview)
      t0 = perf()
      controller(ep.tc[k], ep.xc[k], ref)
      times[r, k] = perf() - t0
  return np.median(times, axis=0)


def _preview(refs, k, preview):
  return refs[k:k + preview + 1]


def _stats(times: np.ndarray) -> dict:
  us = np.asarray(times) * 1e6
  return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
          "max_us": float(us.max())}


def _episode(robot, kw, case):
  """(controller, its run record, the reference at every control instant
  and the preview beyond, (periods + preview + 1, 3), as the runner builds it)."""
  c = _make(robot.params, kw)
  sc = bench.CASES[case]
  ep = sim.run(robot, c, sc)
  refs = sc.reference(c.Ts * np.arange(ep.tc.size + c.preview + 1), robot.params.R)
  return c, ep, refs


def part1(robot, *, smoke: bool) -> tuple[list[dict], dict]:
  rows, episodes = [], {}
  for label, kw, case in CONFIGS:
    c, ep, refs = _episode(robot, kw, case)
    episodes[label] = (kw, case, ep, refs)
    rep = _replay(_make(robot.params, kw), ep, refs, repeats=1 if smoke else 5)
    run = _stats(ep.compute_time)
    rp = _stats(rep)
    rows.append({"config": label, "case": case, "status": ep.status.value,
                 "periods": int(ep.tc.size),
                 "episode_median_us": run["median_us"], "episode_p99_us": run["p99_us"],
                 "replay_median_us": rp["median_us"], "replay_p99_us": rp["p99_us"],
                 "solver_us": float(np.median(ep.solve_time) * 1e6),
                 "iter_median": float(np.median(ep.iterations)),
                 "iter_p99": float(np.percentile(ep.iterations, 99)),
                 "failures": int(np.sum(ep.ctrl_status == ControlStatus.FAILED)),
                 "meets_target": bool(kw is None or rp["median_us"] <= TARGET_MEDIAN_US)})
  return rows, episodes


# --- part 2 --------------------------------------------------------------------------

@contextlib.contextmanager
def _quiet_stdout():
  """OSQP's polishing prints to the C stdout even with verbose off."""
  sys.stdout.flush()
  fd = os.dup(1)
  with open(os.devnull, "w") as null:
    os.dup2(null.fileno(), 1)
    try:
      yield
    finally:
      sys.stdout.flush()
      os.dup2(fd, 1)
      os.close(fd)


def _reference_solver():
  return "clarabel" if _harness.optional_import("clarabel") is not None else "active-set"


def _exact_du0(c: MPCController, w: np.ndarray, how: str) -> np.ndarray:
  """The exact first move of the controller's (soft) QP at w."""
  qp = c.qp
  if qp.A.shape[0] == 0:  # unconstrained: the closed form
    return np.linalg.solve(qp.P, -(qp.Gq @ w))[:2]
  if how == "clarabel":
    import clarabel
    import scipy.sparse as sp
    l, u = qp.Gl @ w, qp.Gu @ w
    fu, fl = u < 1e29, l > -1e29
    A = np.vstack([qp.A[fu], -qp.A[fl]])
    b = np.concatenate([u[fu], -l[fl]])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-10
    solver = clarabel.DefaultSolver(sp.csc_matrix(np.triu(qp.P)), qp.Gq @ w, sp.csc_matrix(A), b,
                                    [clarabel.NonnegativeConeT(b.size)], s)
    return np.asarray(solver.solve().x)[:2]
  if c.psi_limit is not None:
    start = functools.partial(soft_feasible_point, qp, u_limit=c.u_limit, psi_limit=c.psi_limit)
  else:
    start = lambda w: np.zeros(qp.nz)  # noqa: E731 (only the input bound: 0 is feasible)
  st = ActiveSetStage(qp, start)
  st.solve(w)
  return st.z[:2].copy()


def _replay_with(robot, kw, ep, refs, *, settings=None, precondition=True, public_api=False,
                 how="clarabel", repeats=3):
  """Replay ep's states; per call: time, iterations, |u - u_exact|."""
  # the measurement knobs of the OSQP stages: condensed QP as it stands, or
  # the wrapper's update()/solve() instead of its extension object
  c = MPCController(robot.params, osqp_settings=settings, precondition=precondition,
                    osqp_extension=not public_api, **kw)
  times = np.empty((repeats, ep.tc.size))
  its = np.zeros(ep.tc.size)
  err = np.zeros(ep.tc.size)
  fails = 0
  perf = time.perf_counter
  for r in range(repeats):
    c.reset()
    for k in range(ep.tc.size):
      ref = _preview(refs, k, c.preview)
      w_before = None
      if r == 0:
        up = c.last_input
        xp = ep.xc[k] if k == 0 else ep.xc[k - 1]
        w_before = np.concatenate([ep.xc[k], xp, ref[1:].ravel(), up, [1.0]])
      t0 = perf()
      u, info = c(ep.tc[k], ep.xc[k], ref)
      times[r, k] = perf() - t0
      if r == 0:
        its[k] = info.iterations
        fails += info.status == ControlStatus.FAILED
        du = _exact_du0(c, w_before, how)
        u_exact = np.clip(w_before[-3:-1] + du, -c.u_limit, c.u_limit)
        err[k] = float(np.abs(u - u_exact).max())
  t = np.median(times, axis=0) * 1e6
  return {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
          "iter_median": float(np.median(its)), "iter_p99": float(np.percentile(its, 99)),
          "err_median_V": float(np.median(err)), "err_max_V": float(err.max()),
          "failures": fails}


def part2(robot, episodes) -> list[dict]:
  how = _reference_solver()
  _, _, ep, refs = episodes["MPC |u|<=5V |psi|<=0.01"]
  variants = [("defaults", {}, True, False)]
  for eps in (1e-3, 1e-4, 1e-6):
    variants.append((f"eps {eps:g}", {"eps_abs": eps, "eps_rel": eps}, True, False))
  for chk in (5, 10):
    variants.append((f"check_termination {chk}", {"check_termination": chk}, True, False))
  for rho in (0.1, 1.0):
    variants.append((f"rho {rho:g}", {"rho": rho}, True, False))
  variants += [("polishing", {"polishing": True}, True, False),
               ("no scaling", {"scaling": 0}, True, False),
               ("no adaptive rho", {"adaptive_rho": False}, True, False),
               ("no preconditioning", {}, False, False),
               ("public OSQP API", {}, True, True)]
  rows = []
  for cfg_label, kw in (("|u|<=5V |psi|<=0.01", {"u_limit": bench.U_LIMIT,
                                                  "psi_limit": bench.PSI_BOUND}),
                        ("|u|<=5V", {"u_limit": bench.U_LIMIT})):
    for label, settings, pre, public in variants:
      with _quiet_stdout():
        res = _replay_with(robot, kw, ep, refs, settings=settings, precondition=pre,
                           public_api=public, how=how)
      rows.append({"config": cfg_label, "variant": label, **res})
  return rows, how


COLUMNS1 = [("config", "configuration", "s"), ("case", "case", "s"), ("status", "status", "s"),
            ("periods", "periods", "d"), ("episode_median_us", "run med[us]", ".1f"),
            ("episode_p99_us", "run p99[us]", ".1f"), ("replay_median_us", "replay med[us]", ".1f"),
            ("replay_p99_us", "replay p99[us]", ".1f"), ("solver_us", "in OSQP med[us]", ".1f"),
            ("iter_median", "iter med", ".0f"), ("iter_p99", "iter p99", ".0f"),
            ("failures", "fails", "d")]
COLUMNS2 = [("config", "MPC", "s"), ("variant", "OSQP setting", "s"),
            ("median_us", "med[us]", ".1f"), ("p99_us", "p99[us]", ".1f"),
            ("iter_median", "iter med", ".0f"), ("iter_p99", "iter p99", ".0f"),
            ("err_median_V", "|u-u*| med[V]", ".1e"), ("err_max_V", "|u-u*| max[V]", ".1e"),
            ("failures", "fails", "d")]


def run(*, smoke: bool) -> dict:
  robot = RobotModel()
  rows1, episodes = part1(robot, smoke=smoke)
  table = ("per-period controller call incl. Python glue (MuJoCo episode; replay = same "
           "states, calls back to back)\n" + format_table(rows1, COLUMNS1))
  out = {"target_median_us": TARGET_MEDIAN_US, "default_osqp_settings": DEFAULT_OSQP_SETTINGS,
         "episodes": rows1}
  if not smoke:
    rows2, how = part2(robot, episodes)
    table += (f"\n\nOSQP settings on the case-2 states (reference: {how}; one change at a time "
              "from the defaults)\n" + format_table(rows2, COLUMNS2))
    out["settings"] = rows2
    out["reference_solver"] = how
  out["table"] = table
  return out


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
