"""Campaign rows carry each sampled robot's fidelity verdict (issue 22).

The columns are held to the verdict computed here, in this process, on the
robot the row's own factor columns describe, and to the campaign's schema.
"""

import math

from twsbr_mj.campaign import episode
from twsbr_mj.campaign.schema import FIELD
from twsbr_mj.fidelity.verdict import verdict
from twsbr_mj.robot.params import RobotParams

COLUMNS = ("fidelity_eig_rel", "fidelity_psi_rad", "fidelity_ok")


def test_every_row_has_its_robots_verdict(tiny):
  _, spec, rows = tiny
  assert all(name in FIELD for name in COLUMNS)
  by_robot = {}
  for row in rows:
    assert row["status"] == "completed", row["message"]
    key = row["robot_M"]
    by_robot.setdefault(key, []).append(row)
  assert len(by_robot) == spec.samples
  for m, same in by_robot.items():
    v = verdict(RobotParams().replace(M=m))
    for row in same:  # both controllers of a sample: the same robot, the same verdict
      assert row["fidelity_eig_rel"] == v.eig_rel and row["fidelity_psi_rad"] == v.psi_rad
      assert row["fidelity_ok"] is v.ok is True  # M +-20 % alone: validate passes


def test_the_analytic_plant_is_its_own_model():
  row = {}
  episode._fidelity(row, None, "analytic")
  assert math.isnan(row["fidelity_eig_rel"]) and row["fidelity_ok"] is True
