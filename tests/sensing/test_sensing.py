"""Sensing profiles (TOML schema, errors naming the field) and the sensor models'
statistics against their specification over long seeded samples."""

import math
import textwrap

import numpy as np
import pytest

from twsbr_mj import sensing
from twsbr_mj.sensing import Channel, SensingError, SensingProfile
from twsbr_mj.sensing.models import SensorSuite, analytic_sensors

DEG = math.pi / 180.0
N = 200_000  # samples per statistical test


def _write(tmp_path, text: str, name="p.toml"):
  f = tmp_path / name
  f.write_text(textwrap.dedent(text))
  return f


def _profile(rate=250.0, **gyro) -> SensingProfile:
  """Exact encoders and a gyro with the given model (the channel under test)."""
  return SensingProfile(name="test", rate=rate, encoder=Channel(), gyro=Channel(**gyro))


def _gyro(profile, true, seed=3) -> np.ndarray:
  """Gyro readings of a true rate signal (n,) through one SensorSuite.read."""
  suite = SensorSuite(profile, seed=seed)
  block = np.zeros((true.size, 3))
  block[:, 2] = true
  return suite.read(block)[:, 2]


# --- profiles -------------------------------------------------------------------


def test_builtin_profiles():
  ideal = sensing.load("ideal")
  assert (
    ideal.ideal
    and ideal.measurements == ()
    and ideal == sensing.IDEAL.__class__(name="ideal", description=ideal.description)
  )
  nxt = sensing.load("NXT")  # any case
  assert not nxt.ideal and nxt.rate == 250.0 and nxt.accelerometer is None
  assert nxt.measurements == ("encoder_l", "encoder_r", "gyro")
  # the README's figures, derived here independently of the file
  assert nxt.encoder.resolution == pytest.approx(2 * math.pi / 360, rel=1e-15)
  assert nxt.gyro.resolution == pytest.approx(DEG, rel=1e-15)
  assert nxt.gyro.range == pytest.approx(360 * DEG, rel=1e-15)
  assert nxt.gyro.noise == pytest.approx(0.5 * DEG, rel=1e-15)
  assert nxt.gyro.bias_std == pytest.approx(0.25 * DEG, rel=1e-15)
  assert nxt.gyro.bias_walk * math.sqrt(600) / DEG == pytest.approx(2.0, rel=1e-3)
  # the schema as a dict rebuilds the same profile
  assert sensing.from_dict(nxt.as_dict()) == nxt


def test_profile_file(tmp_path):
  f = _write(
    tmp_path,
    """
      name = "mine"
      rate = 500.0
      [encoder]
      resolution = 0.01
      [gyro]
      noise = 0.02
      bias_walk = 1e-3
      range = inf
      [accelerometer]
      noise = 0.05
  """,
  )
  p = sensing.load(f)
  assert p.name == "mine" and p.rate == 500.0 and p.gyro.range == math.inf
  assert p.measurements == ("encoder_l", "encoder_r", "gyro", "accel_x", "accel_z")
  assert p.channels()[3] is p.accelerometer
  # no sensor tables: ideal
  assert sensing.load(_write(tmp_path, 'name = "none"\n', "n.toml")).ideal


@pytest.mark.parametrize(
  "text, words",
  [
    ("rate = 250\nbogus = 1\n[encoder]\n[gyro]\n", ["unknown field 'bogus'", "allowed"]),
    ("rate = 250\n[encoder]\n[gyro]\nnosie = 0.1\n", ["gyro", "unknown field 'nosie'"]),
    ("rate = 250\n[encoder]\n[gyro]\nnoise = -0.1\n", ["gyro.noise", "-0.1"]),
    ('rate = 250\n[encoder]\nresolution = "1 deg"\n[gyro]\n', ["encoder.resolution", "1 deg"]),
    ("rate = 250\n[encoder]\n[gyro]\nrange = 0\n", ["gyro.range", "0"]),
    ("rate = 250\n[encoder]\n[gyro]\nbias = nan\n", ["gyro.bias", "nan"]),
    ("rate = -4\n[encoder]\n[gyro]\n", ["rate", "-4"]),
    ("[encoder]\n[gyro]\n", ["missing field 'rate'"]),
    ("rate = 250\n[encoder]\n", ["missing table [gyro]"]),
    ("rate = 250\ngyro = 3\n[encoder]\n", ["gyro must be a table", "3"]),
    ("rate = 250\n[encoder\n", ["not valid TOML"]),
  ],
)
def test_profile_errors_name_the_field(tmp_path, text, words):
  f = _write(tmp_path, text)
  with pytest.raises(SensingError) as e:
    sensing.load(f)
  msg = str(e.value)
  assert "\n" not in msg
  for w in words:
    assert w in msg


def test_unknown_profile_and_missing_file(tmp_path):
  with pytest.raises(SensingError, match="unknown sensing profile 'nope'.*ideal, nxt"):
    sensing.load("nope")
  with pytest.raises(SensingError, match="does not exist"):
    sensing.load(tmp_path / "absent.toml")


def test_cli_sensing_error_is_one_line(cli_run, tmp_path):
  f = _write(tmp_path, "rate = 250\n[encoder]\n[gyro]\nnoise = -1\n")
  code, out, err = cli_run(["run", "--sensing", str(f)])
  assert code == 2 and out == ""
  assert err.count("\n") == 1 and "gyro.noise" in err and "Traceback" not in err


# --- sensor model statistics ----------------------------------------------------------


def test_white_noise_mean_and_variance():
  sigma, bias = 0.02, 0.013
  true = np.linspace(-1.0, 1.0, N)
  err = _gyro(_profile(noise=sigma, bias=bias), true) - true
  # sample mean within 5 standard errors of the bias; variance within 5 standard
  # errors of sigma^2 (the variance estimate's relative standard error is sqrt(2/N))
  assert abs(err.mean() - bias) < 5 * sigma / math.sqrt(N)
  assert abs(err.var() / sigma**2 - 1) < 5 * math.sqrt(2 / N)
  # white: no correlation between neighbouring samples
  e = err - err.mean()
  assert abs(np.dot(e[1:], e[:-1]) / np.dot(e, e)) < 5 / math.sqrt(N)


def test_quantisation_step_and_error():
  step = DEG
  true = np.linspace(-3.0, 3.0, N) + 0.1234 * step  # moves over many steps
  y = _gyro(_profile(resolution=step), true)
  counts = y / step
  np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-9)  # on the grid
  assert set(np.unique(np.round(np.diff(counts)))) <= {0.0, 1.0}  # one count at a time
  err = y - true
  assert np.abs(err).max() <= step / 2 * (1 + 1e-12)
  # a uniform error on +-step/2: mean 0, variance step^2/12
  assert abs(err.mean()) < 5 * step / math.sqrt(12 * N)
  assert abs(err.var() / (step**2 / 12) - 1) < 0.01
  assert _profile(resolution=step).gyro.variance == pytest.approx(step**2 / 12)


def test_quantised_noise_variance_adds():
  """White noise of one step RMS, then quantised: variance noise^2 + step^2/12
  (Sheppard's correction, exact to < 1e-4 at this noise level)."""
  step = DEG
  ch = Channel(resolution=step, noise=step)
  true = np.full(N, 0.3 * step)
  err = _gyro(_profile(resolution=step, noise=step), true) - true
  assert abs(err.var() / ch.variance - 1) < 5 * math.sqrt(2 / N) + 1e-3
  assert abs(err.mean()) < 5 * math.sqrt(ch.variance / N)


def test_bias_random_walk():
  """Offset increments per sample: independent, variance bias_walk^2 h."""
  q, rate = 0.01, 250.0
  h = 1 / rate
  y = _gyro(_profile(rate=rate, bias_walk=q), np.zeros(N))
  inc = np.diff(y)
  assert abs(inc.mean()) < 5 * q * math.sqrt(h / N)
  assert abs(inc.var() / (q**2 * h) - 1) < 5 * math.sqrt(2 / N)
  d = inc - inc.mean()
  assert abs(np.dot(d[1:], d[:-1]) / np.dot(d, d)) < 5 / math.sqrt(N)


def test_bias_walk_carries_over_blocks():
  """Read in blocks of 25, the walk continues: across 8000 block boundaries the
  jump from one block's last reading to the next one's first is one increment."""
  q, h = 0.01, 1 / 250
  suite = SensorSuite(_profile(bias_walk=q), seed=5)
  jumps = []
  last = None
  for _ in range(8000):
    y = suite.read(np.zeros((25, 3)))[:, 2]
    if last is not None:
      jumps.append(y[0] - last)
    last = y[-1]
  jumps = np.array(jumps)
  assert abs(jumps.var() / (q**2 * h) - 1) < 5 * math.sqrt(2 / jumps.size)


def test_initial_offset_spread_over_seeds():
  """bias + bias_std * N(0, 1), one draw per run: over 4000 seeds, mean and std."""
  bias, spread = 0.01, 0.004
  p = _profile(bias=bias, bias_std=spread)
  first = np.array([_gyro(p, np.zeros(1), seed=s)[0] for s in range(4000)])
  assert abs(first.mean() - bias) < 5 * spread / math.sqrt(first.size)
  assert abs(first.std() / spread - 1) < 5 * math.sqrt(1 / (2 * first.size))
  # constant within a run when the offset does not walk
  y = _gyro(p, np.zeros(1000), seed=9)
  assert np.all(y == y[0])


def test_saturation():
  rng = 360 * DEG
  true = np.linspace(-3 * rng, 3 * rng, 1001)
  y = _gyro(_profile(resolution=DEG, range=rng), true)
  assert y.max() == rng and y.min() == -rng
  inside = np.abs(true) < rng - DEG
  assert np.all(np.abs(y[inside] - true[inside]) <= DEG / 2 + 1e-12)


def test_seed_reproducible_and_distinct():
  p = sensing.load("nxt")
  true = np.tile([0.1, -0.2, 0.05], (500, 1))
  a = SensorSuite(p, seed=11).read(true)
  b = SensorSuite(p, seed=11).read(true)
  c = SensorSuite(p, seed=12).read(true)
  assert np.array_equal(a, b)
  assert not np.array_equal(a[:, 2], c[:, 2])
  s = SensorSuite(p, seed=11)
  s.read(true)
  s.reset()  # restarts from the seed
  assert np.array_equal(s.read(true), a)


# --- true sensor values: MuJoCo's sensors and the analytic expressions ---------------


@pytest.mark.parametrize("x", [[0.3, 0.1, 0.5, -0.4, 0.7, 0.2], [-1.0, -0.3, 0.0, 1.2, -2.5, -0.6]])
def test_mujoco_sensors_equal_analytic(robot, x):
  """MuJoCo's jointpos encoders and gyro (at the placed state) equal the analytic
  expressions of the same state: the two plants measure the same quantities."""
  from twsbr_mj.sim.plants import MuJoCoPlant

  plant = MuJoCoPlant(robot)
  plant.use_sensors(("encoder_l", "encoder_r", "gyro"))
  plant.reset(np.array(x))
  np.testing.assert_allclose(
    plant.sense(), analytic_sensors(robot.params, np.array([x]))[0], rtol=0, atol=1e-12
  )


def test_block_sensors_are_pre_step(robot):
  """Block.sensors row j is MuJoCo's sensordata of step j: the state before it
  (row 0 = the block's start state), checked on the hinge angles."""
  from twsbr_mj.sim.plants import MuJoCoPlant

  plant = MuJoCoPlant(robot)
  plant.use_sensors(("encoder_l", "encoder_r", "gyro"))
  x0 = np.array([0.0, 0.05, 0.0, 0.3, 0.0, 0.2])
  plant.reset(x0)
  start = plant.sense()
  block = plant.advance(np.full((8, 2), 1.0), None)
  il, ir = robot.idx.wheel_qpos
  np.testing.assert_array_equal(block.sensors[0], start)
  np.testing.assert_allclose(block.sensors[1:, 0], block.qpos[:-1, il], rtol=0, atol=1e-15)
  np.testing.assert_allclose(block.sensors[1:, 1], block.qpos[:-1, ir], rtol=0, atol=1e-15)
  np.testing.assert_allclose(plant.sense()[0], block.qpos[-1, il], rtol=0, atol=1e-15)


def test_sensing_layout_plots_existing_channels():
  """The Foxglove layout with psi true vs estimated names only fields the
  viewer channels have (twsbr_mj.log.encoding, derived from record.COLUMNS)."""
  import json
  import re
  from importlib import resources

  from twsbr_mj.log import encoding

  layout = json.loads(resources.files("twsbr_mj.log").joinpath("foxglove_layout_sensing.json").read_text())
  fields = {
    "/state": {f.name for f in encoding.STATE.fields},
    "/control": {f.name for f in encoding.CONTROL.fields},
  }
  paths = [p["value"] for panel in layout["configById"].values() for p in panel["paths"]]
  assert "/state.psi" in paths and "/control.state[1]" in paths
  for path in paths:
    topic, field = re.fullmatch(r"(/\w+)\.(\w+)(?:\[\d+\])?", path).groups()
    assert field in fields[topic], path


def test_cli_choices_match_the_estimators():
  from twsbr_mj import estimators
  from twsbr_mj.cli import options as cli_args

  assert cli_args.ESTIMATORS == estimators.ESTIMATORS


def test_cli_run_json_reports_sensing(cli_run):
  code, out, err = cli_run(["run", "--sensing", "nxt", "--scenario", "tilt", "--seed", "3", "--json"])
  import json

  m = json.loads(out)
  assert code == 0 and m["status"] == "completed"
  assert (m["sensing"], m["estimator"], m["seed"]) == ("nxt", "kf", 3)
  # the figures are this seed's run's: the same run made in Python gives them
  from twsbr_mj import estimators
  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.robot.mjmodel import RobotModel
  from twsbr_mj.sensing import quality
  from twsbr_mj.sim import runner, scenarios

  robot = RobotModel()
  profile = sensing.load("nxt")
  plant = runner.make_plant(robot, "mujoco")
  plant.use_sensors(profile.measurements)
  rec = runner.run(
    robot,
    LQRController(robot.params),
    scenarios.load("tilt"),
    plant=plant,
    sensing=profile,
    estimator=estimators.make("kf", robot.params, profile),
    seed=3,
  )
  e = quality.estimation_error(rec)
  assert (m["psi_est_rms"], m["psi_est_max"]) == (e["psi_est_rms"], e["psi_est_max"])
  # plausible: the after-1-s error is a few mrad (the 2e-3 rad RMS target of
  # validate's line 8a is for its pulse run at seed 0; on tilt seeds 0-5 give
  # 1.1e-3 to 2.4e-3 under both physics settings)
  assert 0 < m["psi_est_rms"] < 3e-3 and m["psi_est_max"] < 1e-2


def test_accelerometer_at_rest_reads_gravity(robot):
  """Upright at rest (on the floor, in contact) the accelerometer's specific
  force is +g along the body z axis and 0 forward."""
  from twsbr_mj.sim.plants import MuJoCoPlant

  plant = MuJoCoPlant(robot)
  plant.use_sensors(("encoder_l", "encoder_r", "gyro", "accel_x", "accel_z"))
  plant.reset(np.zeros(6))
  y = plant.sense()
  assert y[3] == pytest.approx(0.0, abs=1e-6)
  assert y[4] == pytest.approx(robot.params.g, rel=1e-4)
