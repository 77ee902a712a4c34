"""``twsbr/BalanceNXT-v0``: Balance-v0 seen through the NXTway-GS's sensors.

As :mod:`twsbr_mj.rl.balance` (action, reward, termination, reset options,
domain randomisation), but the observation is what the robot measures::

    [y (n_meas,), y_r(t_k) (3,), ..., y_r(t_k + preview*Ts) (3,)]

with y the sensing profile's readings at t_k (``nxt``: encoder_l, encoder_r [rad]
and gyro [rad/s], quantised, noisy, biased: :mod:`twsbr_mj.sensing.models`),
sampled by the runner exactly as in ``twsbr run --sensing nxt``. ``delay`` [s]
(a multiple of the physics step, at most Ts) holds each action back by that
long. The sensor noise seed is drawn from ``np_random`` at each reset. The
reward is computed on the true state. No estimator runs: the policy gets the
readings (the runner records the prior x0 as its "estimate").
"""

from __future__ import annotations

import numpy as np

from twsbr_mj.controllers import policy as pol
from twsbr_mj.estimators.base import EstimatorInfo
from twsbr_mj.rl.balance import BalanceEnv
from twsbr_mj.rl.bridge import Call
from twsbr_mj.sensing import profile as profiles


class ReadingsOnly:
  """The estimator protocol with no estimate: the environment's policy reads the sensors."""

  name = "none (readings to the policy)"

  def __init__(self, h: float):
    self.h = h
    self._x0 = np.zeros(6)

  def reset(self, x0: np.ndarray) -> None:
    self._x0 = np.array(x0, dtype=float)

  def update(self, y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, EstimatorInfo]:
    return self._x0, EstimatorInfo()


class BalanceNXTEnv(BalanceEnv):
  """``twsbr/BalanceNXT-v0`` (module docstring); keywords: BalanceSettings and
  ``sensing`` (a profile name or path, default "nxt") and ``delay`` [s]."""

  def __init__(self, *, render_mode: str | None = None, sensing="nxt", delay: float = 0.0, **settings):
    self.profile = sensing if isinstance(sensing, profiles.SensingProfile) else profiles.load(sensing)
    if self.profile.ideal:
      raise profiles.SensingError(f"sensing = {self.profile.name!r} has no sensors: use twsbr/Balance-v0")
    self.delay = float(delay)
    self._last_y: np.ndarray | None = None
    super().__init__(render_mode=render_mode, **settings)

  def _obs_size(self) -> int:
    return len(self.profile.measurements) + pol.N_REF * (self.preview + 1)

  def _sensing(self, params, seed: int) -> dict:
    return {
      "sensing": self.profile,
      "estimator": ReadingsOnly(1.0 / float(self.profile.rate)),  # type: ignore[arg-type]
      "delay": self.delay,
      "seed": seed,
    }

  def _observe(self, call: Call) -> np.ndarray:
    assert self._run is not None
    self._last_y = y = np.array(self._run.record.buffers["yc"][call.k])
    return np.concatenate([y, call.ref.ravel()])

  def _observe_end(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    # the run ended at a fall or at its duration: no sample after it, the last reading stands
    assert self._last_y is not None
    return np.concatenate([self._last_y, np.asarray(ref, dtype=float).ravel()])


__all__ = ["BalanceNXTEnv", "ReadingsOnly"]
