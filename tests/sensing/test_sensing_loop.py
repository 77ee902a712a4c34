"""The runner with sensors, an estimator and a delay: the applied input shifts by
exactly the delay, the same seed gives the same episode bit for bit, the seed
and the profile are in the settings and the log, bad combinations name themselves."""

import numpy as np
import pytest

from twsbr_mj import estimators, sensing
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot.mjmodel import SimOptions
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim.scenarios import Scenario

NXT = sensing.load("nxt")
SHORT = Scenario(name="short_tilt", duration=1.5, initial=(0.0, 0.05, 0.0, 0.0, 0.0, 0.0))


def _sensed(robot, *, seed=0, scenario=SHORT, delay=0.0, estimator="kf", plant="mujoco"):
  est = estimators.make(estimator, robot.params, NXT)
  return sim.run(
    robot,
    LQRController(robot.params),
    scenario,
    sensing=NXT,
    estimator=est,
    seed=seed,
    delay=delay,
    plant=sim.make_plant(robot, plant),
  )


@pytest.mark.parametrize("delay", [0.0, SimOptions().timestep, 0.03, 0.1])  # 0, one physics step, ...
def test_delay_shifts_the_applied_input_exactly(robot, delay):
  """Physics row i of period k holds u_cmd[k] from delay/dt steps into the period
  on, u_cmd[k - 1] before (0 V before the first command)."""
  rec = sim.run(robot, LQRController(robot.params), SHORT, delay=delay)
  assert rec.status is sim.EpisodeStatus.COMPLETED or delay == 0.1
  n, nd = rec.settings.n_steps, round(delay / rec.dt)
  i = np.arange(rec.n_phys - 1)
  k, j = i // n, i % n
  cmd = np.vstack([np.zeros((1, 2)), rec.u_cmd])  # cmd[k + 1] = u_cmd[k]
  expected = np.where((j < nd)[:, None], cmd[k], cmd[k + 1])
  expected = np.clip(expected, -rec.settings.v_supply, rec.settings.v_supply)
  np.testing.assert_array_equal(rec.u[:-1], expected)
  assert rec.settings.sensing["delay"] == delay


def test_delay_zero_is_the_default_run(robot):
  """delay=0 is the run without a delay, bit for bit; a delay of one period
  is not (so the option reaches the loop and the equality is no accident)."""
  a = sim.run(robot, LQRController(robot.params), SHORT)
  b = sim.run(robot, LQRController(robot.params), SHORT, delay=0.0)
  np.testing.assert_array_equal(a.x, b.x)
  np.testing.assert_array_equal(a.u, b.u)
  c = sim.run(robot, LQRController(robot.params), SHORT, delay=0.1)
  assert not np.array_equal(a.u, c.u)


def test_ideal_record_has_no_sensing_columns(robot):
  rec = sim.run(robot, LQRController(robot.params), SHORT)
  assert "yc" not in rec.buffers and "bias_c" not in rec.buffers
  assert rec.settings.n_meas == 0 and rec.settings.sensing["profile"]["name"] == "ideal"
  assert rec.settings.sensing["seed"] is None


def test_same_seed_bit_identical_different_seed_differs(robot):
  a = _sensed(robot, seed=4)
  b = _sensed(robot, seed=4)
  c = _sensed(robot, seed=5)
  for name in ("x", "u", "xc", "yc", "bias_c", "u_cmd"):
    np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
  assert not np.array_equal(a.yc[:, 2], c.yc[:, 2])  # the gyro noise differs
  assert a.settings.sensing["seed"] == 4 and c.settings.sensing["seed"] == 5
  assert a.settings.sensing["profile"] == NXT.as_dict()
  assert a.settings.sensing["estimator"]["estimator"] == "kf"


def test_controller_sees_the_estimate(robot):
  rec = _sensed(robot)
  n = rec.settings.n_steps
  true = rec.x[np.arange(rec.n_ctrl) * n]
  np.testing.assert_array_equal(rec.xc[0], SHORT.x0)  # the prior at t = 0
  assert not np.array_equal(rec.xc[1:], true[1:])  # an estimate, not the state
  # ... a good one: within a few mrad of the true pitch
  assert np.abs(rec.xc[:, 1] - true[:, 1]).max() < 1e-2
  # readings at the call instants: the encoders within a count of the true hinge angles
  il, ir = robot.idx.wheel_qpos
  q = rec.qpos[np.arange(rec.n_ctrl) * n]
  assert np.abs(rec.yc[:, 0] - q[:, il]).max() <= np.pi / 360 + 1e-12
  assert np.abs(rec.yc[:, 1] - q[:, ir]).max() <= np.pi / 360 + 1e-12


def test_analytic_plant_with_sensors(robot):
  rec = _sensed(robot, plant="analytic", estimator="complementary")
  assert rec.status is sim.EpisodeStatus.COMPLETED and rec.settings.plant == "analytic"
  assert rec.yc.shape == (rec.n_ctrl, 3)


def test_sensed_run_round_trips_through_the_log(robot, tmp_path):
  from twsbr_mj.log.reader import read_record
  from twsbr_mj.log.writer import McapLogger

  est = estimators.make("kf", robot.params, NXT)
  logger = McapLogger(tmp_path / "s.mcap", robot=robot)
  rec = sim.run(
    robot, LQRController(robot.params), SHORT, sensing=NXT, estimator=est, seed=7, observers=[logger]
  )
  logger.close()
  back = read_record(tmp_path / "s.mcap")
  assert back.settings == rec.settings and back.settings.sensing["seed"] == 7
  for name in ("x", "xc", "yc", "bias_c"):
    np.testing.assert_array_equal(getattr(back, name), getattr(rec, name), err_msg=name)


@pytest.mark.parametrize(
  "kwargs, words",
  [
    ({"estimator": "kf-on-ideal"}, ["an estimator needs sensors"]),
    ({"sensing": NXT}, ["choose an estimator"]),
    ({"delay": 0.00025}, ["delay", "0.00025", "integer multiple"]),
    ({"delay": 0.2}, ["delay", "0.2"]),
    ({"delay": -0.01}, ["delay", "-0.01"]),
  ],
)
def test_bad_loops_name_themselves(robot, kwargs, words):
  if kwargs.get("estimator") == "kf-on-ideal":
    kwargs = {"estimator": estimators.make("kf", robot.params, NXT)}
  with pytest.raises(InputError) as e:
    sim.run(robot, LQRController(robot.params), SHORT, **kwargs)
  for w in words:
    assert w in str(e.value)


def test_sample_period_must_divide_the_control_period(robot):
  odd = sensing.SensingProfile(name="odd", rate=300.0, encoder=sensing.Channel(), gyro=sensing.Channel())
  est = estimators.make("complementary", robot.params, odd)
  with pytest.raises(InputError, match="odd.*1/rate"):
    sim.run(robot, LQRController(robot.params), SHORT, sensing=odd, estimator=est)
  slow = sensing.SensingProfile(name="slow", rate=125.0, encoder=sensing.Channel(), gyro=sensing.Channel())
  est = estimators.make("complementary", robot.params, slow)
  with pytest.raises(InputError, match="not an integer multiple of the sample period"):
    sim.run(robot, LQRController(robot.params), SHORT, sensing=slow, estimator=est)


def test_broken_estimator_is_a_status(robot):
  class Broken:
    h = 1 / 250

    def reset(self, x0):
      pass

    def update(self, y, u):
      raise RuntimeError("boom")

  rec = sim.run(robot, LQRController(robot.params), SHORT, sensing=NXT, estimator=Broken())
  assert rec.status is sim.EpisodeStatus.CONTROLLER_ERROR and "boom" in rec.message
  assert rec.n_ctrl == 1


def test_bench_rows_are_labelled_with_the_sensing(robot):
  from twsbr_mj.paper import study as bench
  from twsbr_mj.paper.study import ControllerSpec

  spec = ControllerSpec("lqr", "LQR", lambda p: LQRController(p))
  loop = {"sensing": NXT, "estimator": estimators.make("kf", robot.params, NXT), "seed": 0, "delay": 0.0}
  res = bench.run_case("case1", robot=robot, plants=("mujoco",), specs=[spec], loop=loop)
  (row,) = res["rows"]
  assert row["label"] == "LQR [nxt+kf]" and row["sensing"] == "nxt+kf"
  assert row["status"] == "completed" and 0 < row["psi_est_rms"] < 2e-3
  ep = res["episodes"][("lqr", "mujoco")]
  assert ep.settings.sensing["seed"] == 0 and ep.yc.shape[1] == 3
  # without a loop the same call gives the ideal row, unlabelled
  (ideal,) = bench.run_case("case1", robot=robot, plants=("mujoco",), specs=[spec])["rows"]
  assert ideal["label"] == "LQR" and "psi_est_rms" not in ideal


def test_a_profile_with_an_accelerometer_records_it(robot):
  prof = sensing.SensingProfile(
    name="acc",
    rate=250.0,
    encoder=sensing.Channel(),
    gyro=sensing.Channel(),
    accelerometer=sensing.Channel(noise=0.01),
  )
  est = estimators.make("kf", robot.params, prof)
  rec = sim.run(robot, LQRController(robot.params), SHORT, sensing=prof, estimator=est)
  assert rec.status is sim.EpisodeStatus.COMPLETED and rec.yc.shape == (rec.n_ctrl, 5)
  # specific force about +g along the body z axis while balancing
  assert np.abs(rec.yc[:, 4] - robot.params.g).max() < 0.5
  with pytest.raises(InputError, match="analytic plant measures"):
    sim.run(
      robot,
      LQRController(robot.params),
      SHORT,
      sensing=prof,
      estimator=est,
      plant=sim.make_plant(robot, "analytic"),
    )
