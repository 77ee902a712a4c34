"""`twsbr validate --range`: the checks at every corner of a campaign's box and
at its sampled robots, on a Dask cluster (issue 22).

The robots are checked against independent arithmetic (the corners are the
nominal values times 1 -+ spread, the samples are the robots a campaign
episode records in its own rows), the rows that come back from the cluster
against the same checks run in this process, and the sensitivity fit
against data made from known coefficients. The friction-cone option is held
to the mechanism it fixes: the pyramidal cone's soft tangential contact
slows the fast motor mode of small, strong-motor robots by more than 1 %,
the elliptic cone does not.
"""

import itertools
import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from twsbr_mj.campaign import episode, fidelity_box
from twsbr_mj.campaign import spec as specs
from twsbr_mj.campaign.factors import CampaignError
from twsbr_mj.fidelity.validate import validate
from twsbr_mj.robot.mjmodel import SimOptions
from twsbr_mj.robot.params import RobotParams

BOX = """
name = "box"
samples = 3
seed = 11
scenarios = [{name = "tilt", duration = 0.2, initial = {psi = 0.05}}]
[[controller]]
key = "lqr"
kind = "lqr"
[factors]
"robot.M" = {dist = "relative", spread = 0.2}
"robot.R" = {dist = "uniform", low = 0.036, high = 0.044}
"initial.psi" = {dist = "uniform", low = 0.01, high = 0.02}
"""


@pytest.fixture(scope="module")
def box_spec(tmp_path_factory):
  path = tmp_path_factory.mktemp("box") / "box.toml"
  path.write_text(BOX)
  return path, specs.load(path)


def test_the_corners_are_the_ends_of_every_robot_factor_and_the_samples_the_campaigns(box_spec):
  _, spec = box_spec
  names, ends, robots = fidelity_box.box_robots(spec, samples=3)
  assert names == ["robot.M", "robot.R"]  # initial.psi sets no robot parameter
  M = RobotParams().M
  assert ends == {"M": (pytest.approx(0.8 * M), pytest.approx(1.2 * M)), "R": (0.036, 0.044)}
  corners = [r.values for r in robots if r.kind == "corner"]
  want = [{"M": m, "R": r} for m, r in itertools.product((0.8 * M, 1.2 * M), (0.036, 0.044))]
  assert corners == [pytest.approx(w) for w in want]
  # the samples are the robots the campaign's episodes run: their own rows record them
  rows = episode.run_batch(spec.identity(), spec.digest(), range(spec.n_episodes))
  samples = [r.values for r in robots if r.kind == "sample"]
  assert samples == [{"M": row["robot_M"], "R": row["robot_R"]} for row in rows]
  assert [r.index for r in robots] == list(range(7))


def test_a_campaign_without_robot_factors_is_one_line(tmp_path):
  path = tmp_path / "none.toml"
  path.write_text(BOX.replace('"robot.M"', "#").replace('"robot.R"', "#"))
  with pytest.raises(CampaignError, match="samples no robot parameter"):
    fidelity_box.box_robots(specs.load(path), samples=1)


def test_sensitivity_recovers_known_coefficients():
  ends = {"a": (1.0, 3.0), "b": (10.0, 20.0)}
  rng = np.random.default_rng(0)
  rows = []
  for _ in range(12):
    a, b = rng.uniform(*ends["a"]), rng.uniform(*ends["b"])
    xa, xb = (a - 2.0) / 1.0, (b - 15.0) / 5.0
    rows.append({"a": a, "b": b, "value": 10 ** (-3 + 0.5 * xa - 0.25 * xb)})
  s = fidelity_box.sensitivity(rows, ["a", "b"], ends)
  assert s == {"a": pytest.approx(0.5), "b": pytest.approx(-0.25)}
  assert fidelity_box.sensitivity(rows[:3], ["a", "b"], ends) is None  # too few robots to fit


def test_the_elliptic_cone_removes_the_fast_mode_difference_at_a_strong_motor_corner():
  """The mechanism of the corner failures of 3a/3b (issue 22): with MuJoCo's
  pyramidal cone the soft tangential contact slows the fast motor mode of a
  robot with small wheels and a strong motor by more than the 1 % tolerance;
  the elliptic cone (impratio 100) brings it within 1e-4. Measured at
  implicitfast 0.5 ms, whose integration error in the fast mode is small (at
  RK4 2 ms, the default, that error is 8e-3 there: docs/fidelity.md)."""
  p = RobotParams().replace(R=0.032, K_t=0.3804, R_m=5.352, m=0.024, M=0.48, H=0.1728)
  worst = {}
  for cone in ("pyramidal", "elliptic"):
    options = SimOptions(
      timestep=0.0005, integrator="implicitfast", contact_timeconst=0.001, contact_cone=cone
    )
    report = validate(params=p, options=options, out=None, lines=["3"])
    worst[cone] = {c.id: c.value for c in report.checks}
  assert worst["pyramidal"]["3a"] > 0.01 and worst["pyramidal"]["3b"] > 0.01
  assert worst["elliptic"]["3a"] < 1e-4 and worst["elliptic"]["3b"] < 1e-4


@pytest.mark.slow
@pytest.mark.cluster
def test_cli_checks_every_robot_on_a_local_cluster(box_spec, tmp_path, cli_run):
  path, spec = box_spec
  out = tmp_path / "range"
  code, stdout, err = cli_run(
    [
      "validate",
      "--range",
      str(path),
      "--samples",
      "1",
      "--lines",
      "1,3",
      "--workers",
      "1",
      "--out",
      str(out),
    ]
  )
  assert code in (0, 1), err
  assert "Traceback" not in err
  table = pq.read_table(out / "rows.parquet").to_pylist()
  report = json.loads((out / "report.json").read_text())
  _, _, robots = fidelity_box.box_robots(spec, samples=1)
  assert report["robots"] == len(robots) == 5 and report["corners"] == 4
  assert report["left_out"] == ["initial.psi"]
  # every robot's rows equal the same checks run here, in this process
  for robot in robots:
    here = validate(params=RobotParams().replace(**robot.values), out=None, lines=["1", "3"])
    rows = [r for r in table if r["robot"] == robot.index]
    assert [r["check"] for r in rows] == [c.id for c in here.checks]
    for r, c in zip(rows, here.checks):
      assert r["status"] == c.status and r["M"] == robot.values["M"]
      assert r["value"] == pytest.approx(c.value, rel=1e-9, abs=1e-15)
  # the report's worst per check is the maximum over the rows
  for c in report["checks"]:
    values = [r["value"] for r in table if r["check"] == c["check"] and not math.isnan(r["value"])]
    assert c["worst"] == max(values)
    assert c["failed"] == sum(r["status"] == "fail" for r in table if r["check"] == c["check"])
  assert code == (1 if any(c["failed"] for c in report["checks"]) else 0)
  assert f"{report['corners']} corners + 1 samples" in stdout


@pytest.mark.parametrize(
  "argv, named",
  [
    (["validate", "--range", "no-such-campaign"], "no-such-campaign"),
    (["validate", "--range", "robustness", "--set", "M=0.7"], "--set"),
    (["validate", "--range", "robustness", "--workers", "1", "--scheduler", "tcp://x:1"], "--workers"),
    (["validate", "--samples", "3"], "--samples"),
    (["validate", "--workers", "2"], "--workers"),
    (["validate", "--range", "robustness", "--samples", "-1"], "--samples"),
    (["validate", "--contact-cone", "round"], "--contact-cone"),
  ],
)
def test_bad_range_input_is_one_line_and_exit_2(cli_run, argv, named, tmp_path, monkeypatch):
  monkeypatch.chdir(tmp_path)
  code, out, err = cli_run(argv)
  lines = err.strip().splitlines()
  assert code == 2 and "Traceback" not in err, err
  assert named in lines[-1], lines


def test_the_range_checks_the_campaigns_own_physics_with_the_options_given_over_it():
  import argparse

  from twsbr_mj.fidelity.cli import range_physics

  old = {
    "integrator": "implicitfast",
    "timestep": 0.0005,
    "contact_timeconst": 0.001,
    "contact_cone": "pyramidal",
  }
  physics = specs.from_dict(
    {
      "controller": [{"kind": "lqr"}],
      "factors": {"robot.M": {"dist": "relative", "spread": 0.1}},
      "physics": old,
    }
  ).physics
  none = argparse.Namespace(
    timestep=None, integrator=None, motor=None, contact_cone=None, contact_timeconst=None
  )
  assert range_physics(physics, none) == physics and physics["integrator"] == "implicitfast"
  given = argparse.Namespace(**{**vars(none), "contact_cone": "elliptic"})
  assert range_physics(physics, given) == {**physics, "contact_cone": "elliptic"}
  # and the rows are those physics': one robot checked by the task function and by hand
  robot = fidelity_box.BoxRobot(0, "corner", "corner +", {"M": 0.66})
  (row,) = [r for r in fidelity_box.check_robots([robot], ["3"], physics) if r["check"] == "3a"]
  here = validate(params=RobotParams(M=0.66), options=SimOptions(**physics), out=None, lines=["3"])
  assert row["value"] == next(c.value for c in here.checks if c.id == "3a")
