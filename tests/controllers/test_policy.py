"""The policy controller: a learned policy run as `--controller policy`, against the LQR it can express."""

import json

import numpy as np
import pytest

from twsbr_mj.controllers import catalog
from twsbr_mj.controllers.base import DesignError
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.controllers.policy import LinearPolicy, PolicyController, observation, observation_size
from twsbr_mj.sim import runner, scenarios


@pytest.fixture(scope="module")
def lqr(robot):
  return LQRController(robot.params, Ts=0.1)


@pytest.fixture
def lqr_file(tmp_path, robot, lqr):
  return LinearPolicy.from_gain(lqr.K, v_supply=robot.params.v_supply).save(tmp_path / "lqr.npz")


def test_the_observation_is_the_state_then_the_reference_rows():
  x = np.arange(6.0)
  ref = np.arange(6.0).reshape(2, 3) + 10
  assert observation(x, ref).tolist() == [0, 1, 2, 3, 4, 5, 10, 11, 12, 13, 14, 15]
  assert observation_size(1) == 12


def test_a_linear_policy_from_a_gain_applies_the_lqr_voltage(robot, lqr):
  rng = np.random.default_rng(0)
  policy = PolicyController(
    robot.params, policy=LinearPolicy.from_gain(lqr.K, v_supply=robot.params.v_supply)
  )
  for _ in range(20):
    x = rng.normal(scale=0.05, size=6)
    ref = rng.normal(scale=0.5, size=(1, 3))
    u_lqr, _ = lqr(0.0, x, ref)
    u_pol, info = policy(0.0, x, ref)
    want = np.clip(u_lqr, -robot.params.v_supply, robot.params.v_supply)
    np.testing.assert_allclose(u_pol, want, rtol=1e-12, atol=1e-12)
    assert not info.saturated


def test_the_action_is_clipped_to_the_supply_and_then_to_u_limit(robot):
  c = PolicyController(robot.params, policy=lambda obs: np.array([3.0, -0.25]))
  u, _ = c(0.0, np.zeros(6), np.zeros((1, 3)))
  assert u.tolist() == [robot.params.v_supply, -0.25 * robot.params.v_supply]
  c = PolicyController(robot.params, policy=lambda obs: np.array([1.0, -1.0]), u_limit=5.0)
  u, info = c(0.0, np.zeros(6), np.zeros((1, 3)))
  assert u.tolist() == [5.0, -5.0] and info.saturated


def test_a_saved_policy_loads_to_the_same_numbers(tmp_path):
  rng = np.random.default_rng(1)
  p = LinearPolicy(
    rng.normal(size=(2, 12)), mean=rng.normal(size=12), std=rng.uniform(0.5, 2, 12), preview=1, Ts=0.05
  )
  q = LinearPolicy.load(p.save(tmp_path / "p.npz"))
  obs = rng.normal(size=12)
  assert q(obs).tolist() == p(obs).tolist()
  assert (q.preview, q.Ts) == (1, 0.05)
  # a controller built on it previews one period and runs at its Ts
  c = catalog.build("policy", _params(), {"policy": str(tmp_path / "p.npz"), "Ts": 0.05})
  assert (c.preview, c.Ts) == (1, 0.05)


def _params():
  from twsbr_mj.robot.params import RobotParams

  return RobotParams()


@pytest.mark.parametrize(
  "options, message",
  [
    ({}, "policy: missing"),
    ({"policy": "/no/such/file.npz"}, "policy = '/no/such/file.npz': no such file"),
    ({"policy": "BAD"}, "no such file"),
    ({"policy": 3}, "policy must be a file"),
  ],
)
def test_bad_policies_are_one_line_errors_naming_the_option(options, message):
  with pytest.raises(DesignError, match=message) as e:
    catalog.build("policy", _params(), options)
  assert "\n" not in str(e.value)


def test_a_file_that_is_no_policy_and_a_period_that_differs_are_refused(tmp_path, lqr_file):
  bad = tmp_path / "bad.npz"
  np.savez(bad, M=np.zeros((3, 3)))
  with pytest.raises(DesignError, match="not a linear policy"):
    catalog.build("policy", _params(), {"policy": str(bad)})
  np.savez(bad, M=np.zeros((2, 5)), mean=np.zeros(5), std=np.ones(5), preview=0, Ts=0.1)
  with pytest.raises(DesignError, match=r"policy M must have shape \(2, 9\)"):
    catalog.build("policy", _params(), {"policy": str(bad)})
  with pytest.raises(DesignError, match="Ts = 0.05 s differs from the policy's control period 0.1 s"):
    catalog.build("policy", _params(), {"policy": str(lqr_file), "Ts": 0.05})
  with pytest.raises(DesignError, match="Stable-Baselines3"):
    (tmp_path / "m.zip").write_bytes(b"PK")
    try:
      import stable_baselines3  # noqa: F401

      pytest.skip("Stable-Baselines3 is installed: the .zip is tried, not refused")
    except ImportError:
      pass
    catalog.build("policy", _params(), {"policy": str(tmp_path / "m.zip")})


def test_the_lqr_as_a_policy_runs_the_lqr_trajectory(robot, lqr, lqr_file):
  sc = scenarios.load("paper_case1")
  a = runner.run(robot, lqr, sc)
  b = runner.run(robot, catalog.build("policy", robot.params, {"policy": str(lqr_file)}), sc)
  assert a.status == b.status
  assert a.n_phys == b.n_phys
  np.testing.assert_allclose(b.buffers["x"][: b.n_phys], a.buffers["x"][: a.n_phys], rtol=0, atol=1e-9)


def test_run_controller_policy_on_the_command_line_matches_lqr(cli_run, lqr_file):
  code, out, err = cli_run(["run", "--scenario", "push", "--controller", "lqr", "--json"])
  assert code == 0, err
  code2, out2, err2 = cli_run(
    ["run", "--scenario", "push", "--controller", "policy", "--policy", str(lqr_file), "--json"]
  )
  assert code2 == 0, err2
  a, b = json.loads(out), json.loads(out2)
  assert a["status"] == b["status"] == "completed"
  for key in ("end_time", "max_abs_psi", "max_abs_u", "rms_theta", "final_pos_error_m"):
    assert b[key] == pytest.approx(a[key], rel=1e-9, abs=1e-12), key


@pytest.mark.parametrize(
  "argv, message",
  [
    (["--controller", "policy"], "--controller policy needs --policy FILE"),
    (["--controller", "lqr", "--policy", "x.npz"], "--policy applies to --controller policy only, not lqr"),
    (["--controller", "policy", "--policy", "/no/such.npz"], "policy = '/no/such.npz': no such file"),
  ],
)
def test_bad_policy_options_exit_2_with_one_line(cli_run, argv, message):
  code, out, err = cli_run(["run", "--scenario", "tilt", *argv])
  assert code == 2
  assert message in err and len(err.strip().splitlines()) == 1


def test_a_campaign_spec_runs_a_policy_beside_the_lqr(tmp_path, lqr_file):
  from twsbr_mj.campaign import episode
  from twsbr_mj.campaign import spec as specs

  text = f"""
name = "policy_vs_lqr"
samples = 2
seed = 3
[[scenario]]
name = "tilt2"
duration = 0.5
initial = {{psi = 0.05}}
[[controller]]
key = "lqr"
kind = "lqr"
[[controller]]
key = "pol"
kind = "policy"
policy = "{lqr_file}"
[factors]
"robot.M" = {{dist = "relative", spread = 0.2}}
"""
  path = tmp_path / "c.toml"
  path.write_text(text)
  spec = specs.load(path)
  rows = [episode.run_episode(spec, k) for k in range(spec.n_episodes)]
  by = {(r["sample"], r["controller"]): r for r in rows}
  for sample in range(2):
    a, b = by[(sample, "lqr")], by[(sample, "pol")]
    assert a["status"] == b["status"] == "completed"
    assert b["max_abs_psi"] == pytest.approx(a["max_abs_psi"], rel=1e-9)
    assert b["rms_theta"] == pytest.approx(a["rms_theta"], rel=1e-9)
  bad = text.replace(str(lqr_file), str(tmp_path / "none.npz"))
  path.write_text(bad)
  with pytest.raises(Exception, match="no such file"):
    specs.load(path)
