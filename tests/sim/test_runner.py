"""The closed-loop runner: periods, statuses, records, disturbances, LQR cost.

Independent references: the analytic plant (a second formulation of the same
robot, integrated by DOP853) for the push response and the fall time, and
the Riccati solution x0' S x0 for the closed-loop cost (the dm_control
lqr_test idea), computed by simulating the loop, not read off the runner.
"""

import numpy as np
import pytest

from twsbr_mj.controllers.base import ControlInfo
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.robot import analytic
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios
from twsbr_mj.sim.runner import EpisodeStatus
from twsbr_mj.sim.scenarios import Disturbance, Scenario

PHYSICS_ROWS = ("t", "x", "u", "r", "pos", "qpos")
CONTROL_ROWS = (
  "tc",
  "xc",
  "rc",
  "u_cmd",
  "u_applied",
  "ctrl_status",
  "compute_time",
  "solve_time",
  "iterations",
  "saturated",
)


@pytest.fixture(scope="module")
def robot() -> RobotModel:
  # the record counts below are written for a 1 ms physics step
  return RobotModel(options=SimOptions(timestep=0.001, contact_timeconst=0.002))


@pytest.fixture(scope="module")
def lqr(robot) -> LQRController:
  return LQRController(robot.params, Ts=0.1)


class Fixed:
  """A controller that returns one fixed input, or misbehaves on cue."""

  preview = 0

  def __init__(self, u=(0.0, 0.0), *, Ts=0.1, fail_at=None, fail_with=None):
    self.Ts = Ts
    self.u = u
    self.fail_at, self.fail_with = fail_at, fail_with
    self.calls = 0

  def reset(self):
    self.calls = 0

  def __call__(self, t, x, ref):
    k = self.calls
    self.calls += 1
    if self.fail_at is not None and k >= self.fail_at:
      if isinstance(self.fail_with, Exception):
        raise self.fail_with
      return self.fail_with, ControlInfo()
    return np.array(self.u, dtype=float), ControlInfo()


def _assert_consistent(ep, n_phys: int, n_ctrl: int, nq: int | None = 9):
  for name in PHYSICS_ROWS:
    a = getattr(ep, name)
    if name == "qpos" and nq is None:
      assert a is None
      continue
    assert a.shape[0] == n_phys, name
  for name in CONTROL_ROWS:
    assert getattr(ep, name).shape[0] == n_ctrl, name
  assert ep.x.shape[1:] == (6,) and ep.u.shape[1:] == (2,) and ep.r.shape[1:] == (3,)
  assert ep.pos.shape[1:] == (2,) and ep.xc.shape[1:] == (6,) and ep.rc.shape[1:] == (3,)
  assert ep.u_cmd.shape[1:] == (2,) and ep.u_applied.shape[1:] == (2,)
  if nq is not None:
    assert ep.qpos.shape[1:] == (nq,)
  assert ep.end_time == pytest.approx(ep.t[-1], abs=1e-12)
  assert np.all(np.isfinite(ep.x)) and np.all(np.isfinite(ep.pos))


# --- the period ------------------------------------------------------------------


@pytest.mark.parametrize(
  "Ts, dt, n",
  [(0.1, 0.001, 100), (0.01, 0.001, 10), (0.002, 0.002, 1), (0.1, 0.0005, 200), (0.3, 0.001, 300)],
)
def test_compute_n_steps_accepts_multiples(Ts, dt, n):
  assert sim.compute_n_steps(Ts, dt) == n


@pytest.mark.parametrize("Ts, dt", [(0.0015, 0.001), (0.1005, 0.001), (0.0005, 0.001), (0.1, 0.003)])
def test_compute_n_steps_refuses_non_multiples(Ts, dt):
  with pytest.raises(ValueError) as e:
    sim.compute_n_steps(Ts, dt)
  msg = str(e.value)
  assert "not an integer multiple" in msg and repr(Ts) in msg and repr(dt) in msg


@pytest.mark.parametrize("Ts", [0.0, -0.1, float("nan"), True, "0.1"])
def test_compute_n_steps_refuses_bad_values(Ts):
  with pytest.raises(ValueError, match="Ts"):
    sim.compute_n_steps(Ts, 0.001)


def test_run_refuses_a_period_that_is_no_multiple(robot):
  with pytest.raises(ValueError, match="not an integer multiple"):
    sim.run(robot, Fixed(Ts=0.0015), Scenario(name="s", duration=1.0))


# --- the acceptance runs ---------------------------------------------------------


def test_lqr_recovers_from_tilt(robot, lqr):
  ep = sim.run(robot, lqr, scenarios.BUILTIN["tilt"])
  assert ep.status is EpisodeStatus.COMPLETED, ep.message
  assert ep.x[0, 1] == pytest.approx(0.1, abs=1e-12)
  late = ep.t >= 3.0 - 1e-9
  assert np.max(np.abs(ep.x[late, 1])) < 1e-3  # measured 2.3e-4 rad
  _assert_consistent(ep, 5001, 50)


def test_pulse_completes(robot, lqr):
  sc = scenarios.BUILTIN["pulse"]
  ep = sim.run(robot, lqr, sc)
  assert ep.status is EpisodeStatus.COMPLETED, ep.message
  assert ep.end_time == pytest.approx(sc.duration)
  # the references were tracked: position reached, yaw reached
  R = robot.params.R
  i_pos, i_yaw = np.searchsorted(ep.t, 6.9), np.searchsorted(ep.t, 13.9)
  assert ep.x[i_pos, 0] * R == pytest.approx(0.1, abs=0.01)
  assert ep.x[i_yaw, 4] == pytest.approx(0.5, abs=0.05)


# --- statuses --------------------------------------------------------------------


def test_uncontrolled_robot_falls_without_exception(robot):
  sc = scenarios.BUILTIN["tilt"]
  ep = sim.run(robot, Fixed(), sc)
  assert ep.status is EpisodeStatus.FELL and ep.fell
  assert 0 < ep.end_time < sc.duration and "fell at t =" in ep.message
  n = ep.t.shape[0]
  _assert_consistent(ep, n, int(np.ceil((n - 1) / 100)))
  # it ends at the first sample beyond the limit
  assert abs(ep.x[-1, 1]) > sim.DEFAULT_PSI_LIMIT
  assert np.all(np.abs(ep.x[:-1, 1]) <= sim.DEFAULT_PSI_LIMIT)
  # the analytic model falls at the same time (measured 0.394 vs 0.395 s)
  ea = sim.run(robot, Fixed(), sc, plant=sim.make_plant(robot, "analytic"))
  assert ea.status is EpisodeStatus.FELL
  assert ep.end_time == pytest.approx(ea.end_time, abs=0.01)
  _assert_consistent(ea, ea.t.shape[0], int(np.ceil((ea.t.shape[0] - 1) / 100)), nq=None)
  # a tighter limit ends earlier
  early = sim.run(robot, Fixed(), sc, psi_limit=0.3)
  assert early.status is EpisodeStatus.FELL and early.end_time < ep.end_time
  assert abs(early.x[-1, 1]) > 0.3


@pytest.mark.parametrize(
  "bad",
  [np.array([np.nan, 0.0]), np.array([np.inf, 1.0]), np.zeros(3), RuntimeError("solver exploded")],
  ids=["nan", "inf", "shape", "raises"],
)
def test_controller_error_is_a_status(robot, bad):
  ep = sim.run(robot, Fixed(fail_at=3, fail_with=bad), Scenario(name="s", duration=1.0))
  assert ep.status is EpisodeStatus.CONTROLLER_ERROR
  if isinstance(bad, Exception):
    assert "solver exploded" in ep.message
  else:
    assert "expected 2 finite volts" in ep.message
  # it stops at the failing call: 3 good periods recorded
  _assert_consistent(ep, 301, 3)
  assert ep.end_time == pytest.approx(0.3)


def test_controller_error_on_the_first_call(robot):
  ep = sim.run(robot, Fixed(fail_at=0, fail_with=ValueError("no")), Scenario(name="s", duration=1.0))
  assert ep.status is EpisodeStatus.CONTROLLER_ERROR
  _assert_consistent(ep, 1, 0)


def test_stop_interrupts(robot, lqr):
  calls = []
  ep = sim.run(robot, lqr, Scenario(name="s", duration=2.0), stop=lambda: calls.append(1) or len(calls) >= 4)
  assert ep.status is EpisodeStatus.INTERRUPTED
  _assert_consistent(ep, 401, 4)


def test_bad_psi_limit_refused(robot, lqr):
  with pytest.raises(ValueError, match="psi_limit"):
    sim.run(robot, lqr, Scenario(name="s", duration=1.0), psi_limit=0.0)


# --- records -----------------------------------------------------------------------


def test_record_shapes_and_timing(robot, lqr):
  sc = Scenario(
    name="s",
    duration=1.0,
    initial=(0.0, 0.05, 0.0, 0.0, 0.2, 0.0),
    references=(scenarios.Reference(signal="phi", shape="step", amplitude=0.3, start=0.5),),
  )
  ep = sim.run(robot, lqr, sc)
  assert ep.status is EpisodeStatus.COMPLETED
  _assert_consistent(ep, 1001, 10)
  np.testing.assert_allclose(ep.t, 0.001 * np.arange(1001), atol=1e-12)
  np.testing.assert_allclose(ep.tc, 0.1 * np.arange(10), atol=1e-12)
  # control-rate samples are the physics-rate samples at t = k Ts
  np.testing.assert_array_equal(ep.xc, ep.x[::100][:10])
  # the voltage is held over each period (ZOH), and it is -K (x_k - x_r)
  for k in range(10):
    np.testing.assert_array_equal(ep.u[100 * k : 100 * (k + 1)], np.tile(ep.u_applied[k], (100, 1)))
    x_r = np.array([0, 0, 0, 0, ep.rc[k, 2], 0])
    np.testing.assert_allclose(ep.u_cmd[k], -lqr.K @ (ep.xc[k] - x_r), rtol=1e-12, atol=1e-15)
  np.testing.assert_array_equal(ep.u[-1], ep.u[-2])
  # the reference at both rates
  assert np.all(ep.r[ep.t < 0.5 - 1e-9, 2] == 0) and np.all(ep.r[ep.t >= 0.5, 2] == 0.3)
  np.testing.assert_array_equal(ep.rc[:, 2], np.where(ep.tc >= 0.5 - 1e-9, 0.3, 0.0))
  # qpos agrees with x through the state map, and starts where x0 says
  np.testing.assert_allclose(
    robot.states(ep.qpos, np.zeros((1001, robot.model.nv)), phi_ref=0.2)[:, [0, 1, 4]],
    ep.x[:, [0, 1, 4]],
    atol=1e-12,
  )
  np.testing.assert_allclose(ep.x[0], sc.x0, atol=1e-12)
  assert ep.meta["Ts"] == 0.1 and ep.meta["dt"] == 0.001 and ep.meta["plant"] == "mujoco"


def test_observers_see_every_period(robot, lqr):
  """Observers get the record itself and, per period, the rows that became final:
  together they cover every row but the last exactly once, and what an observer
  copies at that moment is what the record holds at the end."""

  class Count:
    def __init__(self):
      self.started, self.periods, self.finished, self.seen = 0, [], None, {}

    def start(self, rec):
      self.started += 1
      self.seen["x0"] = rec.x.copy()

    def period(self, rec, period):
      self.periods.append((period.k, period.rows.start, period.rows.stop))
      self.seen[period.k] = (rec.u[period.rows].copy(), rec.x[period.rows].copy())

    def finish(self, rec):
      self.finished = rec

  obs = Count()
  ep = sim.run(robot, lqr, Scenario(name="s", duration=0.5), observers=[obs])
  assert obs.started == 1 and obs.finished is ep
  assert obs.periods == [(k, 100 * k, 100 * (k + 1)) for k in range(5)]
  assert ep.n_phys == 501 and ep.n_ctrl == 5
  for k in range(5):
    u, x = obs.seen[k]
    np.testing.assert_array_equal(u, ep.u[100 * k : 100 * (k + 1)])
    np.testing.assert_array_equal(x, ep.x[100 * k : 100 * (k + 1)])
  np.testing.assert_array_equal(obs.seen["x0"], ep.x[:1])


def test_observer_rows_end_at_a_fall(robot):
  """A fall inside a period: that period's rows stop at the fall row, which is
  the record's last row (final only at finish)."""
  from twsbr_mj.controllers.base import ControlInfo

  class Push:
    Ts, preview = 0.1, 0

    def reset(self):
      pass

    def __call__(self, t, x, ref):
      return np.array([8.0, 8.0]), ControlInfo()

  class Rows:
    def __init__(self):
      self.rows = []

    def start(self, rec):
      pass

    def period(self, rec, period):
      self.rows.append((period.rows.start, period.rows.stop))

    def finish(self, rec):
      self.n = rec.n_phys

  obs = Rows()
  ep = sim.run(
    robot, Push(), Scenario(name="s", duration=5.0, initial=(0.0, 0.3, 0.0, 0.0, 0.0, 0.0)), observers=[obs]
  )
  assert ep.status is EpisodeStatus.FELL
  starts = [a for a, _ in obs.rows]
  assert starts == [100 * k for k in range(len(obs.rows))]
  assert obs.rows[-1][1] == ep.n_phys - 1 == obs.n - 1
  assert obs.rows[-1][1] % 100 != 0  # cut inside the period


# --- disturbances -----------------------------------------------------------------


def _push(duration=3.0):
  return Scenario(
    name="push",
    duration=duration,
    disturbances=(Disturbance(kind="push", value=(1.0, 0.0), start=1.0, duration=0.1),),
  )


def test_push_moves_the_robot(robot, lqr):
  quiet = sim.run(robot, lqr, Scenario(name="quiet", duration=3.0))
  pushed = sim.run(robot, lqr, _push())
  assert quiet.status is pushed.status is EpisodeStatus.COMPLETED
  # at rest without it; identical until the push starts
  assert np.max(np.abs(quiet.x)) < 1e-9
  before = pushed.t <= 1.0 + 1e-9
  np.testing.assert_array_equal(pushed.x[before], quiet.x[before])
  # a forward push at the COM tips the body forward, and the robot moves
  i = np.searchsorted(pushed.t, 1.1)
  assert pushed.x[i, 1] > 0.03 and np.max(np.abs(pushed.x[:, 0])) > 0.5
  # the same push on the analytic model (generalised forces, not xfrc_applied)
  ana = sim.run(robot, lqr, _push(), plant=sim.make_plant(robot, "analytic"))
  assert pushed.x[i, 1] == pytest.approx(ana.x[i, 1], rel=0.05)  # measured 1%
  assert np.max(np.abs(pushed.x[:, 1])) == pytest.approx(np.max(np.abs(ana.x[:, 1])), rel=0.1)


def test_voltage_offset_is_applied(robot, lqr):
  offset = (0.3, -0.2)
  sc = Scenario(
    name="offset",
    duration=2.0,
    disturbances=(Disturbance(kind="voltage", value=offset, start=0.5, duration=1.0),),
  )
  ep = sim.run(robot, lqr, sc)
  assert ep.status is EpisodeStatus.COMPLETED
  on = (ep.tc >= 0.5 - 1e-9) & (ep.tc < 1.5 - 1e-9)
  np.testing.assert_allclose(ep.u_applied[on] - ep.u_cmd[on], np.tile(offset, (on.sum(), 1)), atol=1e-12)
  np.testing.assert_array_equal(ep.u_applied[~on], ep.u_cmd[~on])
  # before it, the robot is at rest; with it, right slower than left turns clockwise
  assert np.max(np.abs(ep.x[ep.t <= 0.5 + 1e-9])) < 1e-9
  assert ep.x[np.searchsorted(ep.t, 1.5), 4] < -0.05


def test_offset_and_command_are_clipped_to_the_supply(robot):
  v = robot.params.v_supply
  sc = Scenario(
    name="offset",
    duration=0.2,
    disturbances=(Disturbance(kind="voltage", value=(3.0, -3.0), start=0.0, duration=1.0),),
  )
  ep = sim.run(robot, Fixed(u=(v - 1.0, -(v - 1.0))), sc)
  np.testing.assert_allclose(ep.u_applied, [[v, -v]] * ep.u_applied.shape[0])


# --- LQR: measured cost = Riccati prediction ----------------------------------------


def _cost(x, u, Q, R) -> float:
  return float(np.einsum("ki,ij,kj->", x, Q, x) + np.einsum("ki,ij,kj->", u, R, u))


def test_lqr_cost_of_the_linear_loop_is_the_riccati_value(robot, lqr):
  p = robot.params
  Ad, Bd, _ = analytic.discretize(p, 0.1)
  d = lqr.design
  rng = np.random.default_rng(0)
  for _ in range(3):
    x0 = rng.normal(size=6) * [0.5, 0.05, 0.1, 0.1, 0.5, 0.1]
    xs, us = [], []
    x = x0
    for _ in range(400):
      u = -lqr.K @ x
      xs.append(x)
      us.append(u)
      x = Ad @ x + Bd @ u
    assert _cost(np.array(xs), np.array(us), d.Q, d.R) == pytest.approx(x0 @ d.S @ x0, rel=1e-9)
    # and the gain is optimal: the paper's continuous design, applied at Ts, costs more
    Kc = LQRController(p, Ts=0.1, continuous=True).K
    xs, us, x = [], [], x0
    for _ in range(400):
      u = -Kc @ x
      xs.append(x)
      us.append(u)
      x = Ad @ x + Bd @ u
    assert _cost(np.array(xs), np.array(us), d.Q, d.R) > x0 @ d.S @ x0


@pytest.mark.parametrize("plant, rel", [("analytic", 1e-5), ("mujoco", 0.02)])
def test_lqr_cost_on_the_plants_matches_riccati(robot, lqr, plant, rel):
  # from a small tilt, the sampled non-linear loop costs what the Riccati
  # equation of the ZOH model predicts (analytic: measured 6e-7 relative;
  # MuJoCo, a different formulation with soft contacts: measured 0.5%)
  sc = Scenario(name="small", duration=10.0, initial=(0.0, 1e-3, 0.0, 0.0, 0.0, 0.0))
  ep = sim.run(robot, lqr, sc, plant=sim.make_plant(robot, plant))
  assert ep.status is EpisodeStatus.COMPLETED
  d = lqr.design
  assert np.max(np.abs(ep.xc[-1])) < 1e-6  # the tail of the sum is negligible
  assert _cost(ep.xc, ep.u_cmd, d.Q, d.R) == pytest.approx(sc.x0 @ d.S @ sc.x0, rel=rel)


def test_diverging_simulation_ends_with_status_diverged_and_keeps_only_physics(tmp_path, monkeypatch, capfd):
  """A huge voltage makes MuJoCo unstable; MuJoCo then resets its data, and
  the runner must end with DIVERGED and drop the rows after the reset.
  MuJoCo's warning text goes into the message, nothing to stdout/stderr and
  no MUJOCO_LOG.TXT in the working directory."""
  monkeypatch.chdir(tmp_path)
  from twsbr_mj.controllers.base import ControlInfo
  from twsbr_mj.robot.mjmodel import RobotModel
  from twsbr_mj.robot.params import RobotParams
  from twsbr_mj.sim import runner as sim
  from twsbr_mj.sim import scenarios

  robot = RobotModel(RobotParams(v_supply=1e12))

  class Huge:
    Ts, preview = 0.1, 0

    def reset(self):
      pass

    def __call__(self, t, x, ref):
      return np.array([1e12, -1e12]), ControlInfo()

  ep = sim.run(robot, Huge(), scenarios.BUILTIN["balance"])
  assert capfd.readouterr() == ("", "")
  assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
  assert ep.status is sim.EpisodeStatus.DIVERGED
  assert "instability" in ep.message and "huge value in CTRL" in ep.message
  assert ep.end_time < 0.1
  assert np.all(np.diff(ep.t) > 0) and ep.x.shape[0] == ep.t.shape[0]
  assert np.all(np.isfinite(ep.x))
