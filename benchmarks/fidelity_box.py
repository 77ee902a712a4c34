"""Physics settings at the corners of the robustness box (issue 22).

``twsbr validate --range robustness`` finds the checks that fail at the box's
corners; this benchmark measures, for a few physics settings, the checks'
figures on the robots that bound them and what each setting costs, side by
side in one run:

* robots: the nominal robot, and the corners where the errors peak (small
  wheels and a strong motor, -+-+-- and ---+-- in M, H, R_m, K_t, R, m; the
  tall, light body with small wheels, -+-+--; and the large-wheel corner +-+-++);
* settings: today's default (implicitfast, 0.5 ms, pyramidal cone), the
  elliptic cone at the same step, and RK4 with the elliptic cone at 1 ms and
  2 ms (contact time constant 2 dt);
* figures: the eigenvalue errors (lines 3a, 3b), max |dpsi| of the four
  trajectory cases (line 4), whether every check of lines 3 and 4 passes,
  and the cost: best-of-3 mj_step wall time while balancing, interleaved
  across settings, and per simulated millisecond.

``python -m benchmarks.fidelity_box [--smoke] [--out DIR]`` (smoke: the
nominal robot and the -+-+-- corner, the first two settings, line 3 only).
"""

from __future__ import annotations

import sys

from benchmarks import _harness
from twsbr_mj.core.tables import format_table
from twsbr_mj.fidelity.probes import step_cost_us
from twsbr_mj.fidelity.validate import validate
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions
from twsbr_mj.robot.params import RobotParams

NAME = "fidelity_box"
FACTORS = ("M", "H", "R_m", "K_t", "R", "m")
SPREAD = 0.2  # the robustness campaign's +-20 %
CORNERS = ("------", "-+-+--", "---+--", "+-+-++")
SETTINGS = {
  "implicitfast 0.5 ms, pyramidal (default)": SimOptions(),
  "implicitfast 0.5 ms, elliptic": SimOptions(contact_cone="elliptic"),
  "rk4 1 ms, elliptic": SimOptions(
    integrator="rk4", timestep=0.001, contact_timeconst=0.002, contact_cone="elliptic"
  ),
  "rk4 2 ms, elliptic": SimOptions(
    integrator="rk4", timestep=0.002, contact_timeconst=0.004, contact_cone="elliptic"
  ),
}
PSI_CASES = ("4a.psi", "4b.lqr.psi", "4b.mpc.psi", "4c.psi")


def corner(signs: str) -> RobotParams:
  """The robot at a corner of the box: one sign per factor of :data:`FACTORS`."""
  base = RobotParams()
  return base.replace(
    **{f: getattr(base, f) * (1 + SPREAD * (1 if s == "+" else -1)) for f, s in zip(FACTORS, signs)}
  )


def run(*, smoke: bool) -> dict:
  robots = {"nominal": RobotParams(), **{f"corner {c}": corner(c) for c in CORNERS}}
  settings = dict(SETTINGS)
  lines = ["3", "4"]
  if smoke:
    robots = {k: v for k, v in robots.items() if k in ("nominal", "corner -+-+--")}
    settings = dict(list(settings.items())[:2])
    lines = ["3"]
  rows = []
  for label, options in settings.items():
    for name, params in robots.items():
      report = validate(params=params, options=options, out=None, lines=lines)
      v = {c.id: c.value for c in report.checks}
      rows.append(
        {
          "setting": label,
          "robot": name,
          "eig_sagittal": v.get("3a"),
          "eig_yaw": v.get("3b"),
          **{k: v.get(k) for k in PSI_CASES},
          "passed": report.passed,
          "failures": [c.id for c in report.failures],
        }
      )
  # cost on the nominal robot: interleaved rounds, so a slow phase of the shared machine hits every setting
  models = {label: RobotModel(RobotParams(), o) for label, o in settings.items()}
  timings: dict[str, list[float]] = {label: [] for label in settings}
  for r in range(3):
    order = list(settings) if r % 2 == 0 else list(settings)[::-1]
    for label in order:
      timings[label].append(step_cost_us(models[label], repeats=1))
  cost = {
    label: {
      "us_per_step": min(t),
      "us_per_sim_ms": min(t) * 1e-3 / settings[label].timestep,
      "vs_default": (min(t) / settings[label].timestep)
      / (min(timings[next(iter(settings))]) / SimOptions().timestep),
    }
    for label, t in timings.items()
  }
  for row in rows:
    row.update(cost[row["setting"]])
  return {"rows": rows, "cost": cost, "table": _table(rows), "load": _harness.loadavg()}


def _table(rows: list[dict]) -> str:
  cols = [("setting", "setting", "<42s"), ("robot", "robot", "<14s")]
  cols += [("eig_sagittal", "3a", ".1e"), ("eig_yaw", "3b", ".1e")]
  cols += [(k, k.replace(".psi", " dpsi"), ".2e") for k in PSI_CASES]
  cols += [("ok", "3+4 pass", "s"), ("us_per_sim_ms", "us/sim-ms", ".1f"), ("vs_default", "x default", ".2f")]
  shown = [{**r, "ok": "yes" if r["passed"] else "no: " + ",".join(r["failures"])} for r in rows]
  return format_table(shown, cols)


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
