"""twsbr/Balance-v0 and twsbr/BalanceNXT-v0 against Gymnasium's checker and the runner they step."""

import functools
import subprocess
import sys

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import twsbr_mj.rl.envs  # noqa: E402, F401 - registers the environments
from twsbr_mj.controllers.lqr import LQRController  # noqa: E402
from twsbr_mj.controllers.policy import LinearPolicy, PolicyController  # noqa: E402
from twsbr_mj.rl.balance import RewardWeights  # noqa: E402
from twsbr_mj.rl.balance_nxt import ReadingsOnly  # noqa: E402
from twsbr_mj.sensing import profile as profiles  # noqa: E402
from twsbr_mj.sim import runner, scenarios  # noqa: E402
from twsbr_mj.sim.scenarios import Scenario  # noqa: E402

IDS = ("twsbr/Balance-v0", "twsbr/BalanceNXT-v0")


@functools.cache
def _gl() -> bool:
  """True if MuJoCo can make an offscreen GL context here (MUJOCO_GL=egl, a display...):
  asked in a child process, since a failed GL start-up may abort the process."""
  code = "import mujoco; mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 8, 8).close()"
  return subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120).returncode == 0


def _episode(env, policy, *, seed=0, options=None):
  obs, _ = env.reset(seed=seed, options=options)
  out = [obs]
  rewards = []
  while True:
    obs, r, terminated, truncated, info = env.step(policy(obs))
    out.append(obs)
    rewards.append(r)
    if terminated or truncated:
      return np.array(out), np.array(rewards), terminated, truncated, info


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasiums_env_checker_passes(env_id):
  env = gym.make(env_id, render_mode="rgb_array" if _gl() else None)
  check_env(env.unwrapped, skip_render_check=not _gl())
  env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_the_same_seed_gives_the_same_trajectory(env_id):
  env = gym.make(env_id, factors={"robot.M": {"dist": "relative", "spread": 0.2}})
  rng = np.random.default_rng(0)
  actions = rng.uniform(-0.3, 0.3, size=(50, 2))
  it = iter(actions)
  a = _episode(env, lambda obs: next(it), seed=7)
  it = iter(actions)
  b = _episode(env, lambda obs: next(it), seed=7)
  np.testing.assert_array_equal(a[0], b[0])
  np.testing.assert_array_equal(a[1], b[1])
  env.reset(seed=7)
  m7 = env.unwrapped.record.settings.scenario, env.unwrapped._episode["params"].M
  env.reset(seed=8)
  assert env.unwrapped._episode["params"].M != m7[1]  # another seed, another robot
  env.close()


def test_a_step_is_the_runner_loop_lqr_as_policy_bit_identical(robot):
  """The LQR gain as a policy through the environment, through `run` with the policy
  controller (the same closed loop: bit-identical) and the LQR itself (to 1e-9)."""
  lqr = LQRController(robot.params, Ts=0.1)
  policy = LinearPolicy.from_gain(lqr.K, v_supply=robot.params.v_supply)
  sc = scenarios.load("paper_case1")
  env = gym.make("twsbr/Balance-v0", scenario="paper_case1")
  obs, rewards, terminated, truncated, info = _episode(env, policy)
  rec_env = env.unwrapped.record
  assert truncated and not terminated and info["status"] == "completed"
  assert len(rewards) == 150  # 15 s of 0.1 s periods
  rec_pol = runner.run(robot, PolicyController(robot.params, policy=policy), sc)
  rec_lqr = runner.run(robot, lqr, sc)
  n = rec_pol.n_phys
  assert rec_env.n_phys == n == rec_lqr.n_phys
  for key in ("x", "u", "pos"):
    np.testing.assert_array_equal(rec_env.buffers[key][:n], rec_pol.buffers[key][:n])
  np.testing.assert_allclose(rec_env.buffers["x"][:n], rec_lqr.buffers["x"][:n], rtol=0, atol=1e-9)
  # the observation is the state the controller saw and the reference at each period
  np.testing.assert_array_equal(obs[:-1, :6], rec_pol.buffers["xc"][: rec_pol.n_ctrl])
  np.testing.assert_array_equal(obs[:-1, 6:], rec_pol.buffers["rc"][: rec_pol.n_ctrl])
  env.close()


def test_the_reward_is_the_documented_cost_and_a_fall_pays_the_periods_left():
  w = RewardWeights()
  env = gym.make("twsbr/Balance-v0", scenario="tilt")
  obs, rewards, terminated, truncated, info = _episode(env, lambda obs: np.array([0.1, -0.2]))
  rec = env.unwrapped.record
  assert terminated and not truncated and info["status"] == "fell"
  x, r = rec.buffers["x"], rec.buffers["r"]
  steps = rec.settings.n_steps
  a = np.array([0.1, -0.2])
  for k in range(len(rewards) - 1):
    i = (k + 1) * steps
    e = x[i] - np.array([r[i, 0], r[i, 1], 0, 0, r[i, 2], 0])
    want = -(np.dot(w.q, e**2) + w.r * np.dot(a, a))
    assert rewards[k] == pytest.approx(want, rel=1e-12)
  i = rec.n_phys - 1
  e = x[i] - np.array([r[i, 0], r[i, 1], 0, 0, r[i, 2], 0])
  periods_left = (5.0 - rec.buffers["t"][i]) / 0.1  # from the fall instant
  want = -(np.dot(w.q, e**2) + w.r * np.dot(a, a)) - w.fall_cost * periods_left
  assert rewards[-1] == pytest.approx(want, rel=1e-12)
  assert abs(x[i, 1]) > 1.0 or "floor" in info["message"]
  with pytest.raises(RuntimeError, match="reset"):
    env.unwrapped.step(np.zeros(2))
  env.close()


def test_reset_options_choose_the_scenario_and_the_robot():
  env = gym.make("twsbr/Balance-v0")
  short = Scenario(name="short", duration=0.35, initial=(0, 0.02, 0, 0, 0, 0))
  obs, _ = env.reset(seed=0, options={"scenario": short, "params": {"M": 0.7}})
  assert obs[1] == pytest.approx(0.02, abs=1e-12)
  assert env.unwrapped._episode["params"].M == 0.7
  n = 0
  while True:
    n += 1
    *_, terminated, truncated, info = env.step(np.zeros(2))
    if terminated or truncated:
      break
  assert truncated and n == 4 and info["t"] == pytest.approx(0.35)  # the last period cut short
  obs, _ = env.reset(seed=0)  # the options were for that episode only
  assert obs[1] == pytest.approx(0.1, abs=1e-12) and env.unwrapped._episode["params"].M != 0.7
  with pytest.raises(ValueError, match="unknown 'scenery'"):
    env.reset(options={"scenery": "tilt"})
  env.close()


@pytest.mark.slow  # a robot compiled per draw
def test_domain_randomisation_from_a_campaigns_factor_block():
  env = gym.make("twsbr/Balance-v0", factors="robustness")
  nominal = env.unwrapped.params
  draws = []
  for seed in range(3):
    env.reset(seed=seed)
    p = env.unwrapped._episode["params"]
    draws.append(p)
    for field in ("M", "H", "R_m", "K_t", "R", "m"):
      ratio = getattr(p, field) / getattr(nominal, field)
      assert 0.8 <= ratio <= 1.2, field
  assert len({d.M for d in draws}) == 3
  env.close()


def test_the_nxt_observation_is_the_runners_sensor_readings(robot):
  """The readings the environment gives are those `run --sensing nxt` records for the
  same inputs and noise seed (a second run, with a real estimator)."""
  env = gym.make("twsbr/BalanceNXT-v0", scenario="tilt", delay=0.01)
  actions = np.tile([0.05, 0.05], (3, 1))
  obs, _ = env.reset(seed=3)
  seen = [obs]
  for a in actions:
    obs, *_ = env.step(a)
    seen.append(obs)
  rec = env.unwrapped.record
  seed = rec.settings.sensing["seed"]
  assert rec.settings.sensing["delay"] == 0.01
  from twsbr_mj import estimators

  prof = profiles.load("nxt")
  it = iter([*actions, *np.zeros((100, 2))])
  ctrl = PolicyController(robot.params, policy=lambda o: next(it))
  ref = runner.run(
    robot,
    ctrl,
    scenarios.load("tilt").with_changes(duration=0.3),
    sensing=prof,
    estimator=estimators.make("complementary", robot.params, prof),
    delay=0.01,
    seed=seed,
  )
  n_meas = len(prof.measurements)
  np.testing.assert_array_equal(np.array(seen)[:3, :n_meas], ref.buffers["yc"][:3])
  assert isinstance(ReadingsOnly(0.004).update(None, None)[0], np.ndarray)
  env.close()


def test_a_vector_env_steps_every_copy_as_a_single_env_would():
  envs = gym.make_vec("twsbr/Balance-v0", num_envs=2)
  obs, _ = envs.reset(seed=[1, 2])
  assert obs.shape == (2, 9)
  single = gym.make("twsbr/Balance-v0")
  a = np.array([[0.2, 0.2], [-0.1, 0.3]])
  obs2, r2, *_ = envs.step(a)
  for j, seed in enumerate((1, 2)):
    o, _ = single.reset(seed=seed)
    np.testing.assert_array_equal(o, obs[j])
    o, r, *_ = single.step(a[j])
    np.testing.assert_array_equal(o, obs2[j])
    assert r == r2[j]
  envs.close()
  single.close()


def test_rgb_array_frames_come_from_mujocos_renderer():
  if not _gl():
    pytest.skip("no OpenGL context here (set MUJOCO_GL=egl where EGL exists)")
  env = gym.make("twsbr/Balance-v0", render_mode="rgb_array", width=64, height=48)
  env.reset(seed=0)
  f0 = env.render()
  for _ in range(2):
    env.step(np.full(2, 0.05))
  f1 = env.render()
  assert f0.shape == (48, 64, 3) and f0.dtype == np.uint8
  assert f0.std() > 0 and not np.array_equal(f0, f1)  # a scene, and it moved
  env.close()


def test_importing_twsbr_mj_registers_nothing_and_imports_neither_numpy_nor_gymnasium():
  code = (
    "import sys, twsbr_mj; "
    "assert not {'numpy', 'mujoco', 'gymnasium'} & set(sys.modules), sorted(sys.modules); "
    "import twsbr_mj.rl, twsbr_mj.rl.cli; assert not {'numpy', 'gymnasium'} & set(sys.modules); "
    "import twsbr_mj.rl.envs, gymnasium as gym; "
    "assert 'twsbr/Balance-v0' in gym.registry and 'twsbr/BalanceNXT-v0' in gym.registry"
  )
  subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_bad_settings_are_one_line_errors():
  with pytest.raises(ValueError, match="plant"):
    gym.make("twsbr/Balance-v0", plant="lego")
  with pytest.raises(ValueError, match="unknown factor 'robot.colour'"):
    gym.make("twsbr/Balance-v0", factors={"robot.colour": {"dist": "uniform", "low": 0, "high": 1}})
  with pytest.raises(ValueError, match="no sensors"):
    gym.make("twsbr/BalanceNXT-v0", sensing="ideal")
