"""A controller of your own: discrete pole placement on the ZOH model.

Run from the repository root: ``.venv/bin/python examples/pole_placement.py``
(README "Your own controller"). tests/test_examples.py runs it too.
"""

import control

from twsbr_mj.controllers.base import ControlInfo, clip_input, reference_state
from twsbr_mj.robot import analytic
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios


class PolePlacement:
  """u = -K (x - x_ref), K placing the ZOH model's closed-loop poles."""

  name = "pole placement"  # optional: shown in tables and logs
  preview = 0  # reads ref[0] only: [theta, psi, phi] at t

  def __init__(self, params, Ts=0.1, poles=(0.6, 0.65, 0.7, 0.75, 0.8, 0.85), u_limit=None):
    self.Ts, self.u_limit = Ts, u_limit
    Ad, Bd, _ = analytic.discretize(params, Ts)
    self.K = control.place(Ad, Bd, poles)

  def reset(self):  # called by the runner before every episode
    pass

  def __call__(self, t, x, ref):
    u = -self.K @ (x - reference_state(ref[0]))
    u, clipped = clip_input(u, self.u_limit)
    return u, ControlInfo(saturated=clipped)


def main() -> dict:
  robot = RobotModel()  # default parameters; RobotModel(RobotParams().replace(M=0.7))
  ctrl = PolePlacement(robot.params, u_limit=5.0)
  results = {}
  for name in ("tilt", "pulse", "push"):
    ep = sim.run(robot, ctrl, scenarios.load(name))  # or a path to a TOML scenario
    m = ep.metrics()  # the run record's metrics (its controller's u_limit)
    results[name] = m
    print(
      f"{name:6s} {ep.status.value:10s} max|psi| {m['max_abs_psi']:.4f} rad  "
      f"max|u| {m['max_abs_u']:.2f} V  rms e_theta {m['rms_theta']:.3f} rad"
    )
  return results


if __name__ == "__main__":
  main()
