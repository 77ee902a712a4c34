"""The runner's edges: each test names the defect it pins."""

import numpy as np
import pytest

from twsbr_mj.controllers.base import ControlInfo
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim.record import EpisodeStatus
from twsbr_mj.sim.scenarios import Scenario

DT = SimOptions().timestep  # [s] the default physics step


class _Returns:
  """A controller returning whatever it is given."""

  Ts, preview, name = 0.1, 0, "returns"

  def __init__(self, value):
    self.value = value

  def reset(self):
    pass

  def __call__(self, t, x, ref):
    return self.value


@pytest.mark.parametrize(
  "value, why",
  [
    ((np.zeros(2), None), "expected a twsbr_mj.controllers.base.ControlInfo"),
    ((np.zeros(2), {}), "expected a twsbr_mj.controllers.base.ControlInfo"),
    (np.zeros(2), "expected a tuple (u, ControlInfo)"),
    ((np.zeros(3), ControlInfo()), "expected 2 finite volts"),
    (("a", ControlInfo()), "expected 2 finite volts"),
    ((np.zeros(2), ControlInfo(status=7)), "expected a ControlStatus"),
  ],
)
def test_a_misbehaving_controller_ends_with_controller_error(robot, value, why):
  """#8: (u, None) / (u, {}) raised AttributeError out of sim.run; a bare u was
  unpacked into two scalars and reported as 'returned array(0.)'."""
  rec = sim.run(robot, _Returns(value), Scenario(name="s", duration=0.5))
  assert rec.status is EpisodeStatus.CONTROLLER_ERROR
  assert why in rec.message
  assert rec.n_ctrl == 0 and rec.n_phys == 1  # nothing was applied


@pytest.mark.parametrize(
  "duration, Ts, t_end, periods",
  [
    (5.05, 0.1, 5.05, 51),  # the last period cut to half its physics steps
    (5.0, 0.3, 5.0, 17),  # Ts = 0.3 on tilt: 16 whole periods and a third of one
    (1.4 * DT, 0.1, DT, 1),  # one physics step: the run ends at the last whole step
  ],
)
def test_the_run_stops_at_the_scenario_duration(robot, duration, Ts, t_end, periods):
  """#12: the episode ran on to the next multiple of Ts past the duration."""
  lqr = LQRController(robot.params, Ts=Ts)
  rec = sim.run(robot, lqr, Scenario(name="s", duration=duration, initial=(0.0, 0.05, 0.0, 0.0, 0.0, 0.0)))
  assert rec.status is EpisodeStatus.COMPLETED
  assert rec.end_time == pytest.approx(t_end, abs=1e-12)
  assert rec.end_time <= duration + 1e-12
  assert rec.n_ctrl == periods
  # the held input of the cut period covers exactly the steps that remain
  k = rec.n_ctrl - 1
  i0 = round(k * Ts / robot.timestep)
  np.testing.assert_array_equal(rec.u[i0:], np.tile(rec.u_applied[k], (rec.n_phys - i0, 1)))


def test_a_duration_under_one_physics_step_is_refused(robot):
  with pytest.raises(InputError, match=r"duration = 1e-09 s is shorter than one physics step"):
    sim.run(robot, LQRController(robot.params), Scenario(name="s", duration=1e-9))


def test_an_initial_pitch_beyond_the_fall_limit_is_refused(robot):
  """#14: psi0 = 1.5 was accepted and 'fell' at t = 0.0005. A scenario refuses
  an initial pitch beyond the default limit itself (tests/sim/test_scenarios_bad_input.py);
  the runner refuses one beyond the limit it is given."""
  sc = Scenario(name="s", duration=1.0, initial=(0.0, 0.5, 0.0, 0.0, 0.0, 0.0))
  with pytest.raises(InputError, match=r"initial psi = 0.5 rad is beyond the fall limit 0.4 rad"):
    sim.run(robot, LQRController(robot.params), sc, psi_limit=0.4)
  # inside the default limit it runs (the LQR even recovers from 0.5 rad)
  rec = sim.run(robot, LQRController(robot.params), sc)
  assert rec.status is EpisodeStatus.COMPLETED and rec.end_time == 1.0


@pytest.mark.parametrize("duration, dt", [(1e9, 0.0005), (1e5, 0.0005)])
def test_a_run_too_large_for_memory_is_refused_up_front(duration, dt):
  """#5: duration 1e9 / 1e5 (or a 1e-9 s step) raised _ArrayMemoryError after
  seconds of work. The refusal names the size, the limit and the remedy, and
  comes before anything is allocated (it is immediate)."""
  import time

  from twsbr_mj.robot.mjmodel import SimOptions

  robot = RobotModel(options=SimOptions(timestep=dt))
  t0 = time.perf_counter()
  with pytest.raises(
    sim.RunSizeError,
    match=r"GiB of memory \(limit 4 GiB\): shorten the duration "
    r"or lengthen the timestep",
  ):
    sim.run(robot, LQRController(robot.params), Scenario(name="long", duration=duration))
  assert time.perf_counter() - t0 < 1.0


def test_the_memory_estimate_is_the_record_size(robot):
  """The estimate counts the record's buffers (an independent sum over the
  arrays actually allocated) plus the inputs computed up front."""
  lqr = LQRController(robot.params)
  sc = Scenario(name="s", duration=1.0)
  rec = sim.run(robot, lqr, sc)
  held = sum(a.nbytes for a in rec.buffers.values())
  need = sim.check_size(rec.settings)
  assert held < need < held + rec.n_phys * 8 * 10


def test_a_stiff_robot_diverges_under_rk4_with_the_remedy_and_completes_under_implicitfast():
  """The default RK4 at 2 ms is explicit: a motor mode three times the nominal
  one (R_m = 2 ohm: -753 1/s) leaves its stability region on `turn` (measured:
  diverges at 1.0 s, also at 1 ms with J_m = 1e-6), where implicitfast at
  0.5 ms integrates the back-EMF and the contact implicitly and completes.
  The diverged run says so, with the remedy."""
  from twsbr_mj.robot.params import RobotParams
  from twsbr_mj.sim import scenarios

  p = RobotParams(R_m=2.0)
  rec = sim.run(RobotModel(p), LQRController(p), scenarios.load("turn"))
  assert rec.status is EpisodeStatus.DIVERGED
  assert "RK4 is explicit" in rec.message and "--integrator implicitfast" in rec.message
  stiff = SimOptions(integrator="implicitfast", timestep=0.0005, contact_timeconst=0.001)
  rec = sim.run(RobotModel(p, stiff), LQRController(p), scenarios.load("turn"))
  assert rec.status is EpisodeStatus.COMPLETED
