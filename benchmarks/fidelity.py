"""Simulation settings sweep: integrator x timestep x contact time constant.

For every setting, the MuJoCo robot runs the fidelity cases of
``twsbr validate`` -- (a) tilt recovery with LQR, (b) the paper's pulse
scenario with LQR and with MPC -- against the analytic model integrated
accurately (DOP853, rtol 1e-10, sampled every 0.25 ms, computed once per
case), and reports max |dpsi| and the theta, phi errors relative to their
peaks, whether the fidelity target holds (|dpsi| <= 5e-4 rad, theta and phi
within 1% of their peaks), whether it holds with a factor 2 to spare, whether
the setting survives stiffer and lighter robots (no MuJoCo divergence on the
"turn" and "push" scenarios for four parameter sets), and the cost: the
best-of-3 wall time of one mj_step (interleaved across settings) and that per
simulated millisecond.

The choice printed at the end is the cheapest setting per simulated second
that meets the target on the nominal robot with the factor 2 margin and is
robust: the rule that chose the previous default. SimOptions' defaults are
now chosen on the campaign's box instead (``benchmarks.fidelity_box``,
docs/fidelity.md), so the line "differs from the choice" is expected.

``python -m benchmarks.fidelity [--smoke] [--out DIR]`` (smoke: two
settings, case (a) only; CI runs it).
"""

from __future__ import annotations

import dataclasses
import sys

from benchmarks import _harness
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.core.tables import format_table
from twsbr_mj.fidelity.checks import ABSENT_PEAK, TOL_PEAK, TOL_PSI
from twsbr_mj.fidelity.probes import step_cost_us
from twsbr_mj.fidelity.trajectories import CONTROL_PERIOD, run_case, trajectory_cases
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios
from twsbr_mj.sim.plants import AnalyticPlant

NAME = "fidelity"
MARGIN = 2.0  # errors at most 1/MARGIN of the target for the choice
REF_DT = 0.00025  # s: the analytic reference's sampling (divides every dt)
INTEGRATORS = ("euler", "implicitfast", "implicit", "rk4")
TIMESTEPS = (0.00025, 0.0005, 0.001, 0.002)
TIMECONSTS = ("2dt", "5dt", 0.02)  # multiples of dt, or seconds (0.02: MuJoCo's default)
ROBUST_VARIANTS = ({}, {"m": 0.005}, {"R": 0.02}, {"J_m": 1e-6, "R_m": 2.0})
ROBUST_SCENARIOS = ("turn", "push")


def settings_grid(*, smoke: bool) -> list[SimOptions]:
  if smoke:  # the defaults and the project's first settings (Euler, 1 ms)
    grid = [SimOptions(), SimOptions(timestep=0.001, integrator="euler", contact_timeconst=0.002)]
    return list({_key(o): o for o in grid}.values())
  out = []
  for integ in INTEGRATORS:
    for dt in TIMESTEPS:
      for tc in TIMECONSTS:
        t = tc if isinstance(tc, float) else float(tc[:-2]) * dt
        out.append(SimOptions(timestep=dt, integrator=integ, contact_timeconst=t))
  return out


def _key(o: SimOptions) -> tuple:
  return (o.integrator, o.timestep, o.contact_timeconst)


def robust(options: SimOptions) -> tuple[bool, str]:
  """No MuJoCo divergence on the robustness scenarios for every parameter variant."""
  for variant in ROBUST_VARIANTS:
    p = RobotParams().replace(**variant)
    robot = RobotModel(p, options)
    controller = LQRController(p, Ts=CONTROL_PERIOD)
    for name in ROBUST_SCENARIOS:
      ep = sim.run(robot, controller, scenarios.BUILTIN[name])
      if ep.status is sim.EpisodeStatus.DIVERGED:
        return False, f"{name} with {variant or 'defaults'}: {ep.message}"
  return True, ""


def run(*, smoke: bool) -> dict:
  params = RobotParams()
  cases = [c for c in trajectory_cases() if c.fidelity]
  if smoke:
    cases = [c for c in cases if c.key == "4a"]
  available = [c for c in cases if c.make_controller is not None]
  ref_dt = 0.0005 if smoke else REF_DT
  references = {}
  ref_robot = RobotModel(params)
  for case in available:
    controller = case.make_controller(params)
    references[case.key] = sim.run(ref_robot, controller, case.scenario, plant=AnalyticPlant(params, ref_dt))
  grid = settings_grid(smoke=smoke)
  rows = []
  robots = {}
  for opts in grid:
    robot = RobotModel(params, opts)
    robots[_key(opts)] = robot
    row = {
      "integrator": opts.integrator,
      "dt_ms": 1e3 * opts.timestep,
      "timeconst_ms": 1e3 * opts.contact_timeconst,
    }
    worst_psi, worst_theta, worst_phi, problems = 0.0, 0.0, 0.0, []
    for case in available:
      res = run_case(case, robot, params, reference=references[case.key])
      if res.status:
        problems.append(f"{case.key}: {res.status}")
      e_theta, e_psi, e_phi = (float(v) for v in res.error)
      row[f"psi_{case.key}"] = e_psi
      worst_psi = max(worst_psi, e_psi)
      worst_theta = max(worst_theta, e_theta / res.peak[0])
      if res.peak[2] >= ABSENT_PEAK:
        worst_phi = max(worst_phi, e_phi / res.peak[2])
    row.update(
      {
        "worst_psi": worst_psi,
        "worst_theta_rel": worst_theta,
        "worst_phi_rel": worst_phi,
        "problems": "; ".join(problems),
      }
    )
    ok = not problems and worst_psi <= TOL_PSI and worst_theta <= TOL_PEAK and worst_phi <= TOL_PEAK
    spare = (
      ok
      and worst_psi <= TOL_PSI / MARGIN
      and worst_theta <= TOL_PEAK / MARGIN
      and worst_phi <= TOL_PEAK / MARGIN
    )
    row["meets_target"] = ok
    row["meets_with_margin"] = spare
    row["robust"], row["robust_detail"] = robust(opts) if (spare and not smoke) else (None, "")
    rows.append(row)
  # cost: interleaved rounds so that a slow phase of the shared machine hits every setting
  timings = {_key(o): [] for o in grid}
  for r in range(3):
    order = grid if r % 2 == 0 else grid[::-1]
    for opts in order:
      timings[_key(opts)].append(step_cost_us(robots[_key(opts)], repeats=1))
  for opts, row in zip(grid, rows):
    us = min(timings[_key(opts)])
    row["us_per_step"] = us
    row["us_per_sim_ms"] = us * 1e-3 / opts.timestep
  eligible = [r for r in rows if r["meets_with_margin"] and (r["robust"] or smoke)]
  choice = min(eligible, key=lambda r: r["us_per_sim_ms"]) if eligible else None
  cheapest_ok = min((r for r in rows if r["meets_target"]), key=lambda r: r["us_per_sim_ms"], default=None)
  default = SimOptions()
  d_row = next(
    (
      r
      for r in rows
      if (r["integrator"], r["dt_ms"], r["timeconst_ms"])
      == (default.integrator, 1e3 * default.timestep, 1e3 * default.contact_timeconst)
    ),
    None,
  )
  table = _table(rows, available)
  lines = [
    table,
    "",
    f"target: max |dpsi| <= {TOL_PSI:g} rad on "
    + ", ".join(c.key for c in available)
    + f"; theta, phi <= {100 * TOL_PEAK:g}% of peak. "
    + f"'margin': within 1/{MARGIN:g} of it. "
    + "robust: no divergence on turn/push for "
    + ", ".join(str(v or "defaults") for v in ROBUST_VARIANTS),
  ]
  missing = [c.key for c in cases if c.make_controller is None]
  if missing:
    lines.append(f"not available: {', '.join(missing)}")
  if cheapest_ok:
    lines.append("cheapest meeting the target: " + _name(cheapest_ok))
  lines.append(
    "choice (cheapest with margin"
    + ("" if smoke else ", robust")
    + "): "
    + (_name(choice) if choice else "none")
  )
  if d_row is not None:
    lines.append(
      "SimOptions() defaults: "
      + _name(d_row)
      + ("" if choice is None or d_row is choice else "  <- differs from the choice")
    )
  return {
    "rows": rows,
    "choice": choice,
    "cheapest_meeting_target": cheapest_ok,
    "defaults": dataclasses.asdict(default),
    "margin": MARGIN,
    "cases": [c.key for c in available],
    "not_available": missing,
    "table": "\n".join(lines),
  }


def _name(r: dict) -> str:
  return (
    f"{r['integrator']}, dt {r['dt_ms']:g} ms, contact timeconst {r['timeconst_ms']:g} ms "
    f"({r['worst_psi']:.2e} rad, theta {100 * r['worst_theta_rel']:.2f}%, "
    f"{r['us_per_step']:.1f} us/step = {r['us_per_sim_ms']:.1f} us per simulated ms)"
  )


def _table(rows: list[dict], cases) -> str:
  cols = [("integrator", "integrator", "s"), ("dt_ms", "dt[ms]", "g"), ("timeconst_ms", "tc[ms]", "g")]
  cols += [(f"psi_{c.key}", f"|dpsi| {c.key}", ".2e") for c in cases]
  cols += [
    ("theta_pct", "theta[%pk]", ".3f"),
    ("phi_pct", "phi[%pk]", ".3f"),
    ("target", "target", "s"),
    ("robust_s", "robust", "s"),
    ("us_per_step", "us/step", ".1f"),
    ("us_per_sim_ms", "us/sim-ms", ".1f"),
  ]
  shown = []
  for r in rows:
    s = dict(r)
    s["theta_pct"] = 100 * r["worst_theta_rel"]
    s["phi_pct"] = 100 * r["worst_phi_rel"]
    s["target"] = "margin" if r["meets_with_margin"] else ("yes" if r["meets_target"] else "no")
    s["robust_s"] = {True: "yes", False: "no", None: "-"}[r["robust"]]
    shown.append(s)
  return format_table(shown, cols)


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
