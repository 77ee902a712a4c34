"""The largest delay at which a controller's unconstrained law is linearly stable on
every corner of the +-20 % box and on the robustness campaign's 200 robots.

Run from the repository root: ``.venv/bin/python examples/linear_delay_margin.py
[--controller tube] [--delays 0.05,0.08,0.09,0.1]``. For each delay it prints the
largest spectral radius of the law closed around each robot's ZOH model with that
delay (twsbr_mj.controllers.linear_law), the controller wrapped in the delay
predictor (compensate_delay). tests/test_examples.py runs it.
"""

import argparse

from twsbr_mj.campaign import episode, factors
from twsbr_mj.campaign import spec as specs
from twsbr_mj.controllers import catalog, linear_law, robust_gain
from twsbr_mj.robot.params import RobotParams


def robots(samples: int = 200) -> dict[str, list[RobotParams]]:
  """The box's 64 corners (the robust gain's design box, the robustness campaign's
  +-20 %) and the robustness campaign's first ``samples`` robots."""
  base = RobotParams()
  corners = robust_gain.box_robots(base, robust_gain.RobustGainSettings(n_random=0))
  spec = specs.load("robustness")
  cell = spec.cells[0]
  values = [episode.sample_values(spec, k, cell) for k in range(samples)]
  drawn = [factors.apply(v, base, cell.scenario)[0] for v in values]
  return {"corners": corners, "samples": drawn}


def margins(kind: str, delays, sets) -> list[dict]:
  """Per delay [s]: the largest spectral radius and the count above 1 in each set."""
  ctrl = catalog.build(kind, RobotParams(), {"compensate_delay": True})
  rows = []
  for d in delays:
    ctrl.bind_delay(d)
    row = {"delay": d}
    for name, group in sets.items():
      rho = [linear_law.spectral_radius(ctrl, p, delay=d) for p in group]
      row[name] = (max(rho), sum(r > 1 for r in rho))
    rows.append(row)
  return rows


def main(argv=None) -> list[dict]:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("--controller", default="tube", choices=catalog.KINDS)
  ap.add_argument("--delays", default="0.05,0.08,0.09,0.1")
  args = ap.parse_args(argv)
  delays = [float(d) for d in args.delays.split(",")]
  rows = margins(args.controller, delays, robots())
  for r in rows:
    (c, nc), (s, ns) = r["corners"], r["samples"]
    print(f"delay {r['delay']:g} s: corners max rho {c:.4f} ({nc} of 64 > 1); ", end="")
    print(f"200 robots max rho {s:.4f} ({ns} > 1)")
  return rows


if __name__ == "__main__":
  main()
