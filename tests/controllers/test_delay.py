"""The delay predictor: on the nominal linear plant it makes the delayed loop the undelayed one.

The plant here is the linear model stepped exactly (its ZOH at the physics
step), so the predictor's model is the plant's and the delayed run's inputs
must be the undelayed run's, one period later at d = Ts (to 1e-9 V).
Also: the closed-loop matrix of :mod:`twsbr_mj.controllers.linear_law`
against the controllers' own calls on the same linear plant (a second
formulation), and ``twsbr run ... --delay 0.1 --compensate-delay``.
"""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from twsbr_mj.controllers import catalog, linear_law
from twsbr_mj.controllers.delay import DelayCompensated, zoh
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import runner, scenarios
from twsbr_mj.sim.plants import Block

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]


class LinearPlant:
  """x(k+1) = Phi x(k) + Gamma u(k) per physics step: the nominal linear model, exactly."""

  kind = "analytic"

  def __init__(self, params, dt):
    self.dt, self.v_supply = float(dt), params.v_supply
    A, B, _ = analytic.linearize(params)
    self.Phi, self.Gamma = zoh(A, B, self.dt)
    self.x = np.zeros(6)

  def use_sensors(self, names):
    pass

  def sense(self):
    return np.zeros(0)

  def reset(self, x0, position=(0.0, 0.0)):
    self.x = np.asarray(x0, dtype=float).copy()

  def state(self):
    return self.x.copy()

  def advance(self, ctrl, force):
    out = np.empty((len(ctrl), 6))
    for i, u in enumerate(ctrl):
      self.x = self.Phi @ self.x + self.Gamma @ u
      out[i] = self.x
    n = len(ctrl)
    return Block(x=out, pos=np.zeros((n, 2)), qpos=None, body_contact=np.zeros(n, dtype=bool))


@pytest.fixture(scope="module")
def robot():
  return RobotModel()


@pytest.mark.parametrize(
  "kind, options",
  [
    ("lqr", {}),
    ("mpc", {}),
    ("mpc", {"formulation": "prestabilised", "u_limit": 5.0, "psi_limit": 0.01, "psi_backoff": 0.05}),
    ("tube", {}),
  ],
)
def test_with_a_whole_period_delay_and_the_predictor_the_inputs_are_the_undelayed_runs(robot, kind, options):
  # case 2 moved 4 s later: at rest beyond every preview (3 s), so the first input is 0 either way
  base_case = scenarios.load("paper_case2")
  scenario = dataclasses.replace(
    base_case,
    duration=19.0,
    references=tuple(dataclasses.replace(r, start=r.start + 4.0) for r in base_case.references),
  )
  params = robot.params
  Ts = 0.1
  base = runner.run(
    robot, catalog.build(kind, params, options), scenario, plant=LinearPlant(params, robot.timestep)
  )
  ctrl = catalog.build(kind, params, {**options, "compensate_delay": True})
  late = runner.run(robot, ctrl, scenario, plant=LinearPlant(params, robot.timestep), delay=Ts)
  assert base.status.value == late.status.value == "completed"
  u0, u1 = base.u_cmd, late.u_cmd
  assert np.abs(u0[0]).max() == 0.0
  np.testing.assert_allclose(u1[:-1], u0[1:], rtol=0, atol=1e-9)
  assert np.abs(u0).max() > 0.1  # the run moves: the comparison is not of zeros
  # without the predictor the same delay changes the inputs
  plain = runner.run(
    robot, catalog.build(kind, params, options), scenario, plant=LinearPlant(params, robot.timestep), delay=Ts
  )
  n = min(len(plain.u_cmd), len(u0)) - 1
  assert plain.status.value == "fell" or np.abs(plain.u_cmd[:n] - u0[1 : n + 1]).max() > 1e-3


def test_the_predictor_is_the_exact_zoh_over_the_delay():
  params = RobotParams()
  inner = catalog.build("lqr", params, {})
  c = DelayCompensated(inner, params, delay=0.03)
  A, B, _ = analytic.linearize(params)
  x, u_held = np.array([0.1, 0.02, 0.3, -0.1, 0.05, 0.2]), np.array([0.7, -0.4])
  # independent: integrate x' = A x + B u over 0.03 s with a fine RK4
  y, h = x.copy(), 0.03 / 3000
  f = lambda z: A @ z + B @ u_held  # noqa: E731
  for _ in range(3000):
    k1 = f(y)
    k2 = f(y + h / 2 * k1)
    k3 = f(y + h / 2 * k2)
    k4 = f(y + h * k3)
    y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
  c.reset()
  c.u_held = u_held
  u, _ = c(0.0, x, np.zeros((1, 3)))
  np.testing.assert_allclose(u, -inner.K @ y, rtol=0, atol=1e-9)


def test_a_fixed_delay_must_match_the_run(robot):
  c = DelayCompensated(catalog.build("lqr", robot.params, {}), robot.params, delay=0.05)
  with pytest.raises(InputError, match="compensates delay = 0.05 s, the run has 0.1 s"):
    runner.plan(robot, c, scenarios.load("paper_case1"), delay=0.1)


@pytest.mark.parametrize(
  "kind, options, delay",
  [("lqr", {}, 0.0), ("mpc", {}, 0.0), ("tube", {}, 0.0), ("lqr", {"compensate_delay": True}, 0.04)],
)
def test_the_linear_law_is_the_controllers_calls_on_the_linear_model(kind, options, delay):
  params = RobotParams()
  ctrl = catalog.build(kind, params, options)
  if hasattr(ctrl, "bind_delay"):
    ctrl.bind_delay(delay)
  M = linear_law.closed_loop(ctrl, params, delay=delay)
  A, B, _ = analytic.linearize(params)
  Ts = 0.1
  Phi_d, G_d = zoh(A, B, delay)
  Phi_r, G_r = zoh(A, B, Ts - delay)
  x0 = np.array([0.0, 0.004, 0.0, 0.0, 0.0, 0.0])
  # the loop's state: [x, u_last, xi]; a controller's first call after reset() starts
  # from xi = (MPC: x_prev = x, u_prev = 0; tube: z = x, planner's x_prev = z)
  nxi = M.shape[0] - 8
  s = np.zeros(M.shape[0])
  s[:6] = x0
  if kind == "mpc":
    s[8:14] = x0
  if kind == "tube":
    s[8:14] = x0
    s[14:20] = x0
  ctrl.reset()
  x, u_last = x0.copy(), np.zeros(2)
  ref = np.zeros((ctrl.preview + 1, 3))
  for _ in range(40):
    u, _ = ctrl(0.0, x, ref)
    x = Phi_r @ (Phi_d @ x + G_d @ u_last) + G_r @ u
    u_last = u
    s = M @ s
    assert nxi >= 0
    np.testing.assert_allclose(s[:6], x, rtol=0, atol=1e-9 * max(1.0, np.abs(x).max()))


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["lqr", "mpc"])
def test_twsbr_run_with_a_tenth_of_a_second_delay_and_the_predictor_completes(controller):
  out = subprocess.run(
    [
      sys.executable,
      "-m",
      "twsbr_mj.cli",
      "run",
      "--controller",
      controller,
      "--scenario",
      "paper_case1",
      "--delay",
      "0.1",
      "--compensate-delay",
      "--json",
    ],
    capture_output=True,
    text=True,
    cwd=ROOT,
    env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
    timeout=300,
  )
  assert out.returncode == 0, out.stderr
  import json

  m = json.loads(out.stdout)
  assert m["status"] == "completed", m
  assert "delay predictor" in m["controller"]
