"""``twsbr/Balance-v0``: the robot balancing and tracking a scenario's reference, state observed.

One step is one control period Ts of the runner's closed loop
(:mod:`twsbr_mj.rl.bridge`: the loop of ``twsbr run``, unchanged).

observation (float64, 9 + 3*preview)
  [x (6,), y_r(t_k) (3,), ..., y_r(t_k + preview*Ts) (3,)] with x = [theta, psi,
  theta', psi', phi, phi'] [rad, rad/s] and y_r = [theta, psi, phi] [rad]: the
  layout of :func:`twsbr_mj.controllers.policy.observation`, so a policy trained
  here runs as ``twsbr run --controller policy``.
action (float64, 2) in [-1, 1]
  the motor voltages [v_l, v_r] as a fraction of the supply: u = v_supply * a [V],
  held over the period.
reward
  ``-(sum_i q_i (x_i - x_r,i)^2 + r |a|^2)`` with x and x_r (the reference state,
  :func:`~twsbr_mj.controllers.base.reference_state`) at the end of the period
  (:class:`RewardWeights`); a fall at t_f adds ``-fall_cost * (duration - t_f) / Ts``,
  ``fall_cost`` for every period left in the scenario (counted from the fall
  instant, so the penalty shrinks smoothly with a later fall): falling early never pays.
termination
  the run's fall (|psi| > psi_limit or the body on the floor) or a diverging
  simulation; truncation at the scenario's duration.
reset(seed=..., options={"scenario": ..., "params": ...})
  a scenario (a built-in name, a TOML path, a :class:`~twsbr_mj.sim.scenarios.Scenario`
  or its dict) and robot parameters (a RobotParams or a mapping of fields) for
  this episode; then the domain randomisation (``factors``,
  :mod:`twsbr_mj.rl.randomise`) draws from the seeded ``np_random``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from twsbr_mj.controllers import policy as pol
from twsbr_mj.controllers.base import DEFAULT_TS, reference_state
from twsbr_mj.core import choices, validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.rl import randomise
from twsbr_mj.rl.bridge import Call, SteppedRun
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import runner, scenarios
from twsbr_mj.sim.record import EpisodeStatus
from twsbr_mj.sim.scenarios import DEFAULT_PSI_LIMIT, Scenario

ROBOT_CACHE = 8  # compiled robots an environment keeps (domain randomisation compiles one per draw)
ENDED = (EpisodeStatus.FELL, EpisodeStatus.DIVERGED, EpisodeStatus.CONTROLLER_ERROR)


@dataclasses.dataclass(frozen=True)
class RewardWeights:
  """The quadratic cost whose negative is the reward (module docstring).

  q: (6,) weights of the state error [1/rad^2, 1/rad^2, s^2/rad^2, s^2/rad^2,
  1/rad^2, s^2/rad^2]: wheel angle theta (0.01: 1 cm of travel at R = 4 cm is
  0.25 rad), pitch psi, their rates, yaw phi and its rate. r: weight of the
  normalised action |a|^2. fall_cost: per period left after a fall (module docstring).
  """

  q: tuple[float, ...] = (0.01, 10.0, 0.001, 0.01, 1.0, 0.01)
  r: float = 0.1
  fall_cost: float = 10.0

  def __post_init__(self):
    q = tuple(validators.non_negative(f"reward.q[{i}]", v) for i, v in enumerate(self.q))
    if len(q) != 6:
      raise InputError(f"reward.q must have 6 entries, got {len(q)}")
    object.__setattr__(self, "q", q)
    object.__setattr__(self, "r", validators.non_negative("reward.r", self.r))
    object.__setattr__(self, "fall_cost", validators.non_negative("reward.fall_cost", self.fall_cost))

  def cost(self, x: np.ndarray, y_r: np.ndarray, a: np.ndarray) -> float:
    """The cost of ending a period in state x (6,) with reference y_r (3,) after action a (2,)."""
    e = np.asarray(x, dtype=float) - reference_state(y_r)
    return float(np.dot(self.q, e * e) + self.r * float(np.dot(a, a)))


@dataclasses.dataclass(frozen=True)
class BalanceSettings:
  """What an environment runs (every keyword of ``gymnasium.make``).

  scenario: a built-in name, a TOML path or a Scenario. params: RobotParams,
  a mapping of fields, or None (nominal). Ts [s]: the control period.
  preview: future reference samples in the observation. psi_limit [rad]: the
  fall limit. plant: "mujoco" or "analytic". timestep [s]: the physics step
  (None: the default). factors: the domain randomisation (a campaign's factor
  block or a campaign; :mod:`twsbr_mj.rl.randomise`). reward: RewardWeights or
  a mapping of its fields. width, height [px]: rgb_array frames.
  """

  scenario: Any = "tilt"
  params: Any = None
  Ts: float = DEFAULT_TS
  preview: int = 0
  psi_limit: float = DEFAULT_PSI_LIMIT
  plant: str = "mujoco"
  timestep: float | None = None
  factors: Any = None
  reward: Any = None
  width: int = 320
  height: int = 240


def load_scenario(value) -> Scenario:
  """A scenario from a name, a path, a Scenario or its dict."""
  if isinstance(value, Scenario):
    return value
  if isinstance(value, Mapping):
    return scenarios.from_dict(value)
  if isinstance(value, (str, Path)):
    return scenarios.load(value)
  raise InputError(f"scenario must be a name, a path, a Scenario or a table, got {validators.show(value)}")


def load_params(value, base: RobotParams | None = None) -> RobotParams:
  """Robot parameters from RobotParams, a mapping of fields (applied to ``base``) or None."""
  base = RobotParams() if base is None else base
  if value is None:
    return base
  if isinstance(value, RobotParams):
    return value
  if isinstance(value, Mapping):
    return base.replace(**dict(value))
  raise InputError(f"params must be RobotParams or a table of fields, got {validators.show(value)}")


class BalanceEnv(gym.Env):
  """``twsbr/Balance-v0`` (module docstring); keyword arguments: :class:`BalanceSettings`."""

  metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / DEFAULT_TS))}

  def __init__(self, *, render_mode: str | None = None, **settings):
    self.settings = s = BalanceSettings(**settings)
    if render_mode is not None and render_mode not in self.metadata["render_modes"]:
      raise InputError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
    self.render_mode = render_mode
    self.metadata = {**self.metadata, "render_fps": max(1, int(round(1 / float(s.Ts))))}
    self.Ts = validators.seconds("Ts", s.Ts)
    self.preview = validators.positive_int("preview", s.preview, minimum=0)
    self.psi_limit = validators.in_range("psi_limit", s.psi_limit, 0.0, np.pi, lo_open=True, unit="rad")
    self.plant_kind = validators.choice("plant", s.plant, choices.PLANTS)
    self.sim_options = SimOptions() if s.timestep is None else SimOptions(timestep=float(s.timestep))
    self.scenario = load_scenario(s.scenario)
    self.params = load_params(s.params)
    self.factors = randomise.parse(s.factors)
    r = s.reward
    self.reward_weights = r if isinstance(r, RewardWeights) else RewardWeights(**dict(r or {}))
    big = np.finfo(np.float64).max  # unbounded, but finite bounds (what check_env asks)
    self.observation_space = gym.spaces.Box(-big, big, (self._obs_size(),), dtype=np.float64)
    self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float64)
    self._robots: dict[RobotParams, RobotModel] = {}
    self._run: SteppedRun | None = None
    self._plant = None
    self._robot: RobotModel | None = None
    self._renderer = None
    self._episode: dict[str, Any] = {}

  # --- what differs between the environments ---

  def _obs_size(self) -> int:
    return pol.observation_size(self.preview)

  def _sensing(self, params: RobotParams, seed: int) -> dict[str, Any]:
    """The runner's sensing keywords (ideal: none)."""
    return {}

  def _observe(self, call: Call) -> np.ndarray:
    return pol.observation(call.x, call.ref)

  def _observe_end(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return pol.observation(x, ref)

  # --- the episode ---

  def _robot_for(self, params: RobotParams) -> RobotModel:
    robot = self._robots.get(params)
    if robot is None:
      if len(self._robots) >= ROBOT_CACHE:
        self._robots.clear()
      robot = self._robots[params] = RobotModel(params, self.sim_options)
    return robot

  def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
    super().reset(seed=seed)
    self._end_run()
    options = dict(options or {})
    unknown = sorted(set(options) - {"scenario", "params"})
    if unknown:
      raise InputError(f"reset options: unknown {unknown[0]!r} (known: scenario, params)")
    scenario = load_scenario(options["scenario"]) if "scenario" in options else self.scenario
    params = load_params(options["params"], self.params) if "params" in options else self.params
    params, scenario, values = randomise.draw(self.factors, self.np_random, params, scenario)
    robot = self._robot_for(params)
    plant = runner.make_plant(robot, self.plant_kind)
    sensing = self._sensing(robot.params, int(self.np_random.integers(2**31)))

    def make_plan(controller):
      return runner.plan(robot, controller, scenario, plant=plant, psi_limit=self.psi_limit, **sensing)

    self._run = SteppedRun(make_plan, Ts=self.Ts, preview=self.preview)
    self._robot, self._plant = robot, plant
    self._v_supply = float(robot.params.v_supply)
    settings = self._run.plan.settings
    self._duration = float(settings.duration)
    self._episode = {"scenario": scenario, "params": robot.params, "factors": values}
    call = self._run.start()
    if call is None:  # the runner ended before its first call: a broken plan
      raise RuntimeError(f"the run ended at once: {self._run.record.message}")
    self._call = call
    return self._observe(call), {"t": call.t, "factors": dict(values)}

  def step(self, action):
    if self._run is None or self._run.done:
      raise RuntimeError("step() after the episode ended: call reset()")
    a = np.clip(np.asarray(action, dtype=float).reshape(2), -1.0, 1.0)
    call = self._run.send(self._v_supply * a)
    rec = self._run.record
    i = rec.n_phys - 1
    b = rec.buffers
    x, y_r = b["x"][i], b["r"][i]
    reward = -self.reward_weights.cost(x, y_r, a)
    info: dict[str, Any] = {"t": float(b["t"][i])}
    terminated = truncated = False
    if call is not None:
      self._call = call
      obs = self._observe(call)
    else:
      status = rec.status
      info.update(status=status.value, message=rec.message)
      terminated = status in ENDED
      truncated = not terminated
      if terminated:
        left = max(0.0, self._duration - float(b["t"][i])) / self.Ts
        reward -= self.reward_weights.fall_cost * left
      t_end = float(b["t"][i])
      ref = self._episode["scenario"].reference(
        t_end + self.Ts * np.arange(self.preview + 1), self._robot.params.R
      )
      obs = self._observe_end(np.array(x), ref)
    return obs, float(reward), terminated, truncated, info

  @property
  def record(self):
    """The :class:`~twsbr_mj.sim.record.RunRecord` of the current episode (the runner's)."""
    return None if self._run is None else self._run.record

  def render(self):
    if self.render_mode != "rgb_array":
      return None
    if self._plant is None or getattr(self._plant, "data", None) is None:
      return np.zeros((self.settings.height, self.settings.width, 3), dtype=np.uint8)
    import mujoco

    if self._renderer is None or self._renderer_model is not self._robot.model:
      if self._renderer is not None:
        self._renderer.close()
      self._renderer = mujoco.Renderer(self._robot.model, self.settings.height, self.settings.width)
      self._renderer_model = self._robot.model
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = self._robot.idx.chassis_body
    cam.distance, cam.elevation, cam.azimuth = 0.8, -15.0, 90.0
    self._renderer.update_scene(self._plant.data, camera=cam)
    return self._renderer.render()

  def _end_run(self) -> None:
    if self._run is not None:
      self._run.close()
      self._run = None

  def __del__(self):
    # an environment dropped without close(): end its runner thread (it holds the record)
    try:
      self._end_run()
    except Exception:  # noqa: BLE001 - at interpreter exit the queues may be gone
      pass

  def close(self):
    self._end_run()
    if self._renderer is not None:
      self._renderer.close()
      self._renderer = None
