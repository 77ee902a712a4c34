"""MPC compute per control period, with all Python glue, for both QP backends
(DAQP, OSQP) on both formulations (the paper's velocity form, the
prestabilised one).

Part 1, episodes: each configuration runs its paper case on the MuJoCo robot
(``twsbr_mj.paper.study.CASES``); the runner times every controller call (the whole
``controller(t, x, ref)`` call). Then every configuration's recorded
(x, ref) sequence is replayed through a fresh controller, the configurations
interleaved round by round (so machine load hits them alike), timed per call.
LQR beside as the floor of glue. Medians and p99 over the episode; targets:
the prestabilised N = 30 controller with both bounds median <= 50 us and
p99 <= 200 us; the paper preset no slower with the default backend than
with OSQP (the backend of the previous version). The run's median over the
replay's is the cost of calling inside the episode, where 200 physics steps
between calls leave the caches cold (issue 24's target <= 2 for N = 30).

Part 2, accuracy (skipped with --smoke): the same replay, every applied
input compared with the exact minimiser of the same QP at that state
(clarabel, an interior-point solver, at 1e-10 if installed; else OSQP at
1e-10 with polishing).

``python -m benchmarks.mpc_speed [--smoke] [--out DIR]``
"""

from __future__ import annotations

import sys
import time

import numpy as np

from benchmarks import _harness
from twsbr_mj.controllers.base import ControlStatus
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.controllers.mpc import MPCController
from twsbr_mj.controllers.qp import DEFAULT_BACKEND, DEFAULT_DAQP_SETTINGS, DEFAULT_OSQP_SETTINGS
from twsbr_mj.controllers.tube import TubeController
from twsbr_mj.core.tables import format_table
from twsbr_mj.paper import study as bench
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.sim import runner as sim

NAME = "mpc_speed"
TARGET_MEDIAN_US = 50.0
TARGET_P99_US = 200.0
BOUNDS = {"u_limit": bench.U_LIMIT, "psi_limit": bench.PSI_BOUND}
PRESTAB30 = {"formulation": "prestabilised", "p": 30, "m": 30, "psi_backoff": 0.05, **BOUNDS}
TARGET_CONFIG = "prestabilised N=30 |u| |psi| (daqp)"
TUBE_CONFIG = "tube MPC N=30 (robust gain, daqp)"

CONFIGS = [
  # label, MPCController kwargs (None: LQR), case
  ("LQR (floor)", None, "case2"),
  ("paper MPC, closed form", {}, "case2"),
  ("paper MPC |u| (daqp)", {"u_limit": bench.U_LIMIT, "solver": "daqp"}, "case1"),
  ("paper MPC |u| (osqp)", {"u_limit": bench.U_LIMIT, "solver": "osqp"}, "case1"),
  ("paper MPC |u| |psi| (daqp)", {**BOUNDS, "solver": "daqp"}, "case2"),
  ("paper MPC |u| |psi| (osqp)", {**BOUNDS, "solver": "osqp"}, "case2"),
  (TARGET_CONFIG, {**PRESTAB30, "solver": "daqp"}, "case2"),
  ("prestabilised N=30 |u| |psi| (osqp)", {**PRESTAB30, "solver": "osqp"}, "case2"),
  ("prestabilised N=60 |u| |psi| (daqp)", {**PRESTAB30, "p": 60, "m": 60, "solver": "daqp"}, "case2"),
  # the tube MPC with its defaults (twsbr_mj.controllers.tube): kind "tube", not MPCController kwargs
  (TUBE_CONFIG, "tube", "case2"),
]
SMOKE_CONFIGS = (
  "LQR (floor)",
  "paper MPC |u| |psi| (daqp)",
  "paper MPC |u| |psi| (osqp)",
  TARGET_CONFIG,
  TUBE_CONFIG,
)
TUBE_TARGET_LQR_CALLS = 12.0  # issue 20: a tube call costs at most 12 LQR calls
TARGET_EPISODE_OVER_REPLAY = 2.0  # issue 24: the N = 30 call in the episode over its replay


def _make(params, kw):
  if kw == "tube":
    return TubeController(params)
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
  return refs[k : k + preview + 1]


def _stats(times: np.ndarray) -> dict:
  us = np.asarray(times) * 1e6
  return {
    "median_us": float(np.median(us)),
    "p99_us": float(np.percentile(us, 99)),
    "max_us": float(us.max()),
  }


def _episode(robot, kw, case):
  """(controller, its run record, the reference at every control instant
  and the preview beyond, (periods + preview + 1, 3), as the runner builds it)."""
  c = _make(robot.params, kw)
  sc = bench.CASES[case]
  ep = sim.run(robot, c, sc)
  refs = sc.reference(c.Ts * np.arange(ep.tc.size + c.preview + 1), robot.params.R)
  return c, ep, refs


def part1(robot, *, smoke: bool) -> tuple[list[dict], dict]:
  configs = [c for c in CONFIGS if not smoke or c[0] in SMOKE_CONFIGS]
  episodes = {}
  for label, kw, case in configs:
    _, ep, refs = _episode(robot, kw, case)
    episodes[label] = (kw, case, ep, refs)
  # replays interleaved: one repeat of every configuration per round
  rounds = 1 if smoke else 7
  replays = {label: [] for label, _, _ in configs}
  for _ in range(rounds):
    for label, kw, _ in configs:
      _, _, ep, refs = episodes[label]
      replays[label].append(_replay(_make(robot.params, kw), ep, refs))
  rows = []
  for label, kw, case in configs:
    _, _, ep, refs = episodes[label]
    run, rp = _stats(ep.compute_time), _stats(np.median(replays[label], axis=0))
    rows.append(
      {
        "config": label,
        "case": case,
        "status": ep.status.value,
        "periods": int(ep.tc.size),
        "episode_median_us": run["median_us"],
        "episode_p99_us": run["p99_us"],
        "replay_median_us": rp["median_us"],
        "replay_p99_us": rp["p99_us"],
        "solver_us": float(np.median(ep.solve_time) * 1e6),
        "iter_median": float(np.median(ep.iterations)),
        "iter_p99": float(np.percentile(ep.iterations, 99)),
        "failures": int(np.sum(ep.ctrl_status == ControlStatus.FAILED)),
      }
    )
  by = {r["config"]: r for r in rows}
  t = by[TARGET_CONFIG]
  summary = {
    "target": TARGET_CONFIG,
    "median_us": t["replay_median_us"],
    "p99_us": t["replay_p99_us"],
    "meets_target": bool(t["replay_median_us"] <= TARGET_MEDIAN_US and t["replay_p99_us"] <= TARGET_P99_US),
    # the paper preset with both bounds: default backend over OSQP (paired replay)
    "paper_preset_default_over_osqp": (
      by[f"paper MPC |u| |psi| ({DEFAULT_BACKEND})"]["replay_median_us"]
      / by["paper MPC |u| |psi| (osqp)"]["replay_median_us"]
    ),
    # a tube call in LQR calls (paired replay medians); target TUBE_TARGET_LQR_CALLS
    "tube_over_lqr": by[TUBE_CONFIG]["replay_median_us"] / by["LQR (floor)"]["replay_median_us"],
    "tube_target_lqr_calls": TUBE_TARGET_LQR_CALLS,
    # the call inside the episode (caches cold after 200 physics steps) over its replay
    # (back to back), same run; issue 24's target TARGET_EPISODE_OVER_REPLAY
    "episode_over_replay": t["episode_median_us"] / t["replay_median_us"],
    "lqr_episode_over_replay": by["LQR (floor)"]["episode_median_us"] / by["LQR (floor)"]["replay_median_us"],
    "target_episode_over_replay": TARGET_EPISODE_OVER_REPLAY,
  }
  return rows, episodes, summary


# --- part 2 --------------------------------------------------------------------------

TIGHT_OSQP = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polishing": True}


def _reference_solver():
  return "clarabel" if _harness.optional_import("clarabel") is not None else "osqp 1e-10"


class _Infeasible(Exception):
  pass


def _exact_z(qp, w: np.ndarray, how: str) -> np.ndarray:
  """The exact minimiser of the QP at w (clarabel, or OSQP at 1e-10);
  raises _Infeasible if the QP has none."""
  if qp.A.shape[0] == 0:  # unconstrained: the closed form
    return np.linalg.solve(qp.P, -(qp.Gq @ w))
  import scipy.sparse as sp

  l, u = qp.Gl @ w, qp.Gu @ w
  if how == "clarabel":
    import clarabel

    fu, fl = u < 1e29, l > -1e29
    A = np.vstack([qp.A[fu], -qp.A[fl]])
    b = np.concatenate([u[fu], -l[fl]])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-10
    sol = clarabel.DefaultSolver(
      sp.csc_matrix(np.triu(qp.P)), qp.Gq @ w, sp.csc_matrix(A), b, [clarabel.NonnegativeConeT(b.size)], s
    ).solve()
    if "Infeasible" in str(sol.status):
      raise _Infeasible
    return np.asarray(sol.x)
  import osqp

  prob = osqp.OSQP()
  prob.setup(sp.csc_matrix(np.triu(qp.P)), qp.Gq @ w, sp.csc_matrix(qp.A), l, u, verbose=False, **TIGHT_OSQP)
  res = prob.solve(raise_error=False)
  if "infeasible" in str(res.info.status).lower():
    raise _Infeasible
  return np.asarray(res.x)


def _exact_soft_z(c, w: np.ndarray, how: str) -> np.ndarray:
  """The exact soft QP's minimiser: the hard-bounded QP's where it is
  feasible (eps = 0), else the soft QP's with the weight the controller's
  certificate settled on."""
  if c.psi_limit is not None:
    hard = c.hard_qp
    try:
      z = _exact_z(hard, w, how)
      return np.concatenate([z, [0.0]])
    except _Infeasible:
      pass
  return _exact_z(_qp_as_solved(c), w, how)


def _accuracy(robot, kw, ep, refs, how) -> dict:
  """Replay ep's states; per call |u - u_exact| with u_exact from the exact
  minimiser of the controller's exact soft QP (:func:`_exact_soft_z`)."""
  c = MPCController(robot.params, **kw)
  err = np.zeros(ep.tc.size)
  for k in range(ep.tc.size):
    ref = _preview(refs, k, c.preview)
    u, _ = c(ep.tc[k], ep.xc[k], ref)
    z = _exact_soft_z(c, c._w, how)
    du = c.qp.M0 @ c._w + c.qp.Mv @ z[: c.qp.nv]
    u_exact = np.clip(c._w[c.qp.layout.u_prev] + du, -c.u_limit, c.u_limit)
    err[k] = float(np.abs(u - u_exact).max())
  return {"err_median_V": float(np.median(err)), "err_max_V": float(err.max())}


def _qp_as_solved(c):
  """The controller's soft QP with the linear slack weight its solver holds now."""
  import dataclasses

  weight = getattr(c.qp_solver, "weight", None)
  if weight is None or not c.qp.soft:
    return c.qp
  Gq = c.qp.Gq.copy()
  Gq[c.qp.nv, c.qp.layout.one] = weight
  return dataclasses.replace(c.qp, Gq=Gq)


def part2(robot, episodes) -> tuple[list[dict], str]:
  how = _reference_solver()
  rows = []
  for label, (kw, case, ep, refs) in episodes.items():
    if kw is None or not kw or isinstance(kw, str):  # LQR, closed form, the tube: no QP to check
      continue
    rows.append({"config": label, "case": case, **_accuracy(robot, kw, ep, refs, how)})
  return rows, how


COLUMNS1 = [
  ("config", "configuration", "s"),
  ("case", "case", "s"),
  ("status", "status", "s"),
  ("periods", "periods", "d"),
  ("episode_median_us", "run med[us]", ".1f"),
  ("episode_p99_us", "run p99[us]", ".1f"),
  ("replay_median_us", "replay med[us]", ".1f"),
  ("replay_p99_us", "replay p99[us]", ".1f"),
  ("solver_us", "in solver med[us]", ".1f"),
  ("iter_median", "iter med", ".0f"),
  ("iter_p99", "iter p99", ".0f"),
  ("failures", "fails", "d"),
]
COLUMNS2 = [
  ("config", "configuration", "s"),
  ("case", "case", "s"),
  ("err_median_V", "|u-u*| med[V]", ".1e"),
  ("err_max_V", "|u-u*| max[V]", ".1e"),
]


def run(*, smoke: bool) -> dict:
  robot = RobotModel()
  rows1, episodes, summary = part1(robot, smoke=smoke)
  table = (
    "per-period controller call incl. Python glue (MuJoCo episode; replay = same "
    "states, calls back to back, configurations interleaved)\n"
    + format_table(rows1, COLUMNS1)
    + f"\n{TARGET_CONFIG}: median {summary['median_us']:.1f} us, p99 "
    f"{summary['p99_us']:.1f} us (targets {TARGET_MEDIAN_US:g} / {TARGET_P99_US:g}); "
    f"paper preset {DEFAULT_BACKEND}/osqp "
    f"{summary['paper_preset_default_over_osqp']:.2f}x; a tube call = "
    f"{summary['tube_over_lqr']:.1f} LQR calls (target <= {TUBE_TARGET_LQR_CALLS:g})"
    f"\nin the episode / replay (medians): {TARGET_CONFIG} {summary['episode_over_replay']:.2f}x "
    f"(target <= {TARGET_EPISODE_OVER_REPLAY:g}), LQR {summary['lqr_episode_over_replay']:.2f}x; "
    f"load {_harness.loadavg()}"
  )
  out = {
    "target_median_us": TARGET_MEDIAN_US,
    "target_p99_us": TARGET_P99_US,
    "default_backend": DEFAULT_BACKEND,
    "default_osqp_settings": DEFAULT_OSQP_SETTINGS,
    "default_daqp_settings": DEFAULT_DAQP_SETTINGS,
    "episodes": rows1,
    "summary": summary,
  }
  if not smoke:
    rows2, how = part2(robot, episodes)
    table += f"\n\naccuracy of the applied input on the recorded states (reference: {how})\n" + format_table(
      rows2, COLUMNS2
    )
    out["accuracy"] = rows2
    out["reference_solver"] = how
  out["table"] = table
  return out


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
