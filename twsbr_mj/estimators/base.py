"""What an estimator is: a plain object fed the sensor samples of each control period.

Protocol (the controllers' style, :mod:`twsbr_mj.controllers.base`)::

    estimator.h              # sample period [s] (the sensing profile's 1/rate)
    estimator.reset(x0)      # forget everything; prior state x0 (6,) at t = 0
    x_hat, info = estimator.update(y, u)

with ``y`` (N, ny) the readings of the N samples taken since the last call,
the last one at the call instant (columns: the profile's measurements,
``encoder_l, encoder_r, gyro[, accel_x, accel_z]``), ``u`` (N, 2) the voltage
[V] applied over the sample interval ending at each sample (its mean over the
interval; known to the robot: the command, delayed and clipped to the supply),
``x_hat`` (6,) the state estimate at the last sample and ``info`` an
:class:`EstimatorInfo`. The runner calls ``reset`` before an episode and
``update`` at every control instant but the first (where the estimate is the
prior x0). An estimator never keeps simulation time and never logs.

Both estimators here are linear time-invariant filters
``z_j = F z_{j-1} + G_y y_j + G_u u_j``, ``x_hat = H z``
(:class:`LinearFilter`), so a period's N samples are one product with
matrices stacked once per N (:meth:`LinearFilter.update`); :meth:`LinearFilter.step`
is the same filter one sample at a time (the reference the tests compare with).
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import numpy as np


@dataclasses.dataclass
class EstimatorInfo:
  """What an estimator reports with each estimate.

  bias: the gyro offset estimate [rad/s] (0 where the estimator has none).
  """

  bias: float = 0.0


@runtime_checkable
class Estimator(Protocol):
  """The estimator protocol (module docstring); any object with these members."""

  h: float  # [s] sample period

  def reset(self, x0: np.ndarray) -> None: ...

  def update(self, y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, EstimatorInfo]: ...


class LinearFilter:
  """z_j = F z_{j-1} + G_y y_j + G_u u_j; x_hat = H z (shapes (nz, nz), (nz, ny),
  (nz, 2), (6, nz)). Subclasses set the matrices and :meth:`initial`."""

  name = "linear filter"
  h: float
  F: np.ndarray
  Gy: np.ndarray
  Gu: np.ndarray
  H: np.ndarray
  bias_index: int | None = None  # the entry of z holding the gyro offset estimate

  def initial(self, x0: np.ndarray) -> np.ndarray:
    """The filter state z for the prior state x0 (6,)."""
    raise NotImplementedError

  def _prepare(self) -> None:
    self._stacked: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    self.z = np.zeros(self.F.shape[0])

  def reset(self, x0=None) -> None:
    x0 = np.zeros(6) if x0 is None else np.asarray(x0, dtype=float)
    self.z = self.initial(x0)

  def stacked(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F^n, M_y (nz, n*ny), M_u (nz, n*2)): z_n = F^n z_0 + M_y vec(y) + M_u vec(u)."""
    if n not in self._stacked:
      F = self.F
      powers = [np.eye(F.shape[0])]
      for _ in range(n):
        powers.append(F @ powers[-1])
      My = np.hstack([powers[n - j] @ self.Gy for j in range(1, n + 1)])
      Mu = np.hstack([powers[n - j] @ self.Gu for j in range(1, n + 1)])
      self._stacked[n] = (powers[n], My, Mu)
    return self._stacked[n]

  def _info(self) -> EstimatorInfo:
    return EstimatorInfo(bias=float(self.z[self.bias_index]) if self.bias_index is not None else 0.0)

  def update(self, y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, EstimatorInfo]:
    """All N samples of a period in one product (module docstring)."""
    Fn, My, Mu = self.stacked(y.shape[0])
    self.z = Fn @ self.z + My @ y.ravel() + Mu @ u.ravel()
    return self.H @ self.z, self._info()

  def step(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """One sample: y (ny,), u (2,) -> the filter state z after it."""
    self.z = self.F @ self.z + self.Gy @ y + self.Gu @ u
    return self.z

  @property
  def estimate(self) -> np.ndarray:
    return self.H @ self.z
