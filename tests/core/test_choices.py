"""The choice lists of twsbr_mj.core.choices are what the implementations accept."""

from twsbr_mj.controllers.mpc_settings import SOLVERS, MPCSettings
from twsbr_mj.core import choices
from twsbr_mj.robot.mjmodel import Integrator, RobotModel
from twsbr_mj.robot.motor import MotorBackend
from twsbr_mj.sim import runner


def test_the_enums_hold_the_declared_members():
  assert choices.INTEGRATORS == tuple(i.value for i in Integrator)
  assert choices.MOTORS == tuple(b.value for b in MotorBackend)


def test_every_plant_controller_and_solver_is_accepted():
  from twsbr_mj.cli.options import make_controller

  robot = RobotModel()
  for plant in choices.PLANTS:
    runner.make_plant(robot, plant)
  for name in choices.CONTROLLERS:
    extra = {"policy": lambda obs: (0.0, 0.0)} if name == "policy" else {}  # policy needs --policy
    c = make_controller(name, robot.params, Ts=choices.DEFAULT_TS, u_limit=None, **extra)
    assert c is not None, name
  assert SOLVERS == choices.MPC_SOLVERS
  for solver in choices.MPC_SOLVERS:
    for form in choices.MPC_FORMULATIONS:
      MPCSettings(solver=solver, formulation=form, u_limit=5.0)
