"""Lock-step runs (twsbr_mj.sim.lockstep) against the one-at-a-time engine:
every record bit-identical to runner.execute of the same plan alone, for
a mix that exercises every path (sensing and a delay, a push, a fall, a
shorter run, the analytic plant, the Python-callback motor, a robot whose
block MuJoCo warns about), and one broken run not stopping the others."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from twsbr_mj import estimators, sensing
from twsbr_mj.controllers import catalog
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import lockstep, scenarios
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim.plants import MuJoCoPlant
from twsbr_mj.sim.scenarios import Scenario

NXT = sensing.load("nxt")
TILT = Scenario(name="short_tilt", duration=1.2, initial=(0.0, 0.05, 0.0, 0.0, 0.0, 0.0))


def _robot(i: int, **options) -> RobotModel:
  base = RobotParams()
  return RobotModel(
    base.replace(M=base.M * (1 + 0.05 * i), R_m=base.R_m * (1 - 0.03 * i)), SimOptions(**options)
  )


def _plans() -> list[sim.RunPlan]:
  """Fresh plans (fresh controllers, plants, estimators) of the mix."""
  nominal = RobotParams()
  push = dataclasses.replace(scenarios.load("push"), duration=1.5)
  fall = Scenario(name="fall", duration=2.0, initial=(0.0, 0.5, 0.0, 3.0, 0.0, 0.0))
  short = Scenario(name="shorter", duration=0.73, initial=(0.0, 0.02, 0.0, 0.0, 0.0, 0.0))
  mpc = {"u_limit": 5.0, "psi_limit": 0.01}
  out = []
  for i, (kind, opts, scenario) in enumerate(
    [
      ("lqr", {}, TILT),
      ("mpc", mpc, push),
      ("lqr", {}, fall),
      ("tube", {}, TILT),
      ("lqt", {}, short),
      ("mpc", {**mpc, "formulation": "prestabilised", "p": 10, "m": 10}, TILT),
    ]
  ):
    out.append(sim.plan(_robot(i), catalog.build(kind, nominal, opts), scenario))
  robot = _robot(7)
  out.append(
    sim.plan(
      robot,
      catalog.build("lqr", nominal),
      TILT,
      sensing=NXT,
      estimator=estimators.make("kf", nominal, NXT),
      delay=0.02,
      seed=3,
    )
  )
  robot = _robot(8)
  out.append(sim.plan(robot, catalog.build("lqr", nominal), TILT, plant=sim.make_plant(robot, "analytic")))
  out.append(sim.plan(_robot(9, motor_backend="callback"), catalog.build("lqr", nominal), TILT))
  return out


def _same_records(a, b) -> None:
  assert (a.status, a.message, a.n_phys, a.n_ctrl) == (b.status, b.message, b.n_phys, b.n_ctrl)
  assert a.buffers.keys() == b.buffers.keys()
  for name, buf in a.buffers.items():
    if name in ("compute_time", "solve_time"):  # wall-clock times
      continue
    assert np.array_equal(buf, b.buffers[name], equal_nan=True), name


def test_lock_step_records_equal_the_runs_alone_bit_for_bit():
  alone = [sim.execute(p) for p in _plans()]
  together = lockstep.execute_together(_plans())
  statuses = {r.status.value for r in alone}
  assert {"completed", "fell"} <= statuses, statuses  # the mix covers a fall
  assert len({r.n_phys for r in alone}) >= 3  # and runs of different lengths
  for a, b in zip(alone, together):
    _same_records(a, b)


def test_rows_are_batched():
  """The MuJoCo plants of one size advance in one rollout call, not one each."""
  plans = [sim.plan(_robot(i), catalog.build("lqr", RobotParams()), TILT) for i in range(4)]
  calls = []
  real = lockstep.Batcher.advance

  def counting(self, plants, requests):
    calls.append(len(plants))
    return real(self, plants, requests)

  with pytest.MonkeyPatch.context() as mp:
    mp.setattr(lockstep.Batcher, "advance", counting)
    lockstep.execute_together(plans)
  assert calls and set(calls) == {4}, calls


def _warning_plant(i: int) -> MuJoCoPlant:
  plant = MuJoCoPlant(_robot(i))
  plant.reset(np.zeros(6))
  return plant


def test_a_row_mujoco_warns_about_is_stepped_alone_with_mujocos_words():
  """A state beyond MuJoCo's mjMAXVAL makes it warn and reset in that row: the
  batch gives each plant the block (and error) that its own advance gives."""
  ctrl = np.full((20, 2), 1.0)

  def plants():
    out = [_warning_plant(i) for i in range(3)]
    out[1]._state0[1 + out[1].model.nq] = 1e11  # a velocity beyond mjMAXVAL (the start state it holds)
    return out

  together = lockstep.Batcher().advance(plants(), [(ctrl, None)] * 3)
  alone = [p.advance(ctrl, None) for p in plants()]
  assert alone[1].error and "MuJoCo" in alone[1].error and alone[0].error is None
  for a, b in zip(alone, together):
    assert a.error == b.error
    for f in ("x", "pos", "qpos", "body_contact"):
      assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f


def test_a_run_that_raises_is_its_exception_and_the_others_finish():
  plans = [sim.plan(_robot(i), catalog.build("lqr", RobotParams()), TILT) for i in range(3)]

  # a loop that raises (not a controller error, which the runner records as a status)
  plans[1] = dataclasses.replace(plans[1], settings=None)
  out = lockstep.execute_together(plans)
  assert isinstance(out[1], Exception)
  alone = [sim.execute(p) for p in (plans[0], plans[2])]
  _same_records(out[0], alone[0])
  _same_records(out[2], alone[1])
