"""Sensor models: the true sensor values of a period's samples -> what the robot reads.

:class:`SensorSuite` holds one profile's channel models (:class:`~twsbr_mj.sensing.profile.Channel`)
and a seeded NumPy generator; :meth:`SensorSuite.read` turns a block of true
values (N samples, one column per measurement) into readings in a few
vectorised calls (no Python per sample)::

    offset_j = bias + bias_std * n0 + sum_{i<=j} bias_walk * sqrt(h) * w_i
    reading_j = clip(q(true_j + offset_j + noise * e_j), -range, range)

with n0, w_i, e_j independent standard normal draws, h the sample period and
q rounding to the nearest multiple of the resolution (a mid-tread quantiser:
its error is uniform on +-resolution/2, variance resolution^2/12, when the
signal moves over several steps). The offset random walk carries over from
one block to the next. The same seed gives the same readings, bit for bit.

True values come from the plant (:attr:`twsbr_mj.sim.plants.Block.sensors` and
``plant.sense()``): MuJoCo's own sensors (``jointpos`` encoders, ``gyro`` and
``accelerometer`` at the body's site), or their analytic expressions on the
analytic plant.
"""

from __future__ import annotations

import numpy as np

from twsbr_mj.sensing.profile import SensingProfile


class SensorSuite:
  """The measurement models of ``profile`` with noise from ``seed``.

  Args:
    profile: a non-ideal :class:`SensingProfile`.
    seed: seed of the noise generator (``numpy.random.default_rng``).
  """

  def __init__(self, profile: SensingProfile, *, seed: int = 0):
    if profile.ideal:
      raise ValueError("an ideal sensing profile has no sensors to model")
    self.profile = profile
    self.seed = int(seed)
    ch = profile.channels()
    self.names = profile.measurements
    self.h = 1.0 / float(profile.rate)
    self.resolution = np.array([c.resolution for c in ch])
    self.noise = np.array([c.noise for c in ch])
    self.bias = np.array([c.bias for c in ch])
    self.bias_std = np.array([c.bias_std for c in ch])
    self.walk = np.array([c.bias_walk for c in ch]) * np.sqrt(self.h)
    self.range = np.array([c.range for c in ch])
    # the columns each step acts on, as slices where contiguous (cheaper than index arrays)
    self._walk = _columns(self.walk > 0)
    self._noise = _columns(self.noise > 0)
    self._quant = _columns(self.resolution > 0)
    self._clip = _columns(np.isfinite(self.range))
    pick = lambda a, c: None if c is None else a[c].copy()  # noqa: E731
    self._walk_k, self._noise_k = pick(self.walk, self._walk), pick(self.noise, self._noise)
    self._res = pick(self.resolution, self._quant)
    # |reading| / step beyond 2^53: the reading is already on the grid to the
    # float's precision, and the quotient may overflow (a step of 5e-324 has
    # no finite inverse): such readings are kept as they are (read())
    self._on_grid = None if self._res is None else self._res * 2.0**53
    self._fast = self._on_grid is not None and bool(np.all(self._res >= 1.0 / np.finfo(float).max))
    self._inv_res = 1.0 / self._res if self._fast else None
    self._grid_min = float(self._on_grid.min()) if self._on_grid is not None else np.inf
    self._hi = pick(self.range, self._clip)
    self._lo = None if self._hi is None else -self._hi
    self.reset()

  @property
  def width(self) -> int:
    return len(self.names)

  def reset(self) -> None:
    """Restart the noise from the seed and draw the initial offsets."""
    self.rng = np.random.default_rng(self.seed)
    self.offset = self.bias + self.bias_std * self.rng.standard_normal(self.width)

  def read(self, true: np.ndarray) -> np.ndarray:
    """Readings of N samples: true (N, width) -> (N, width), units of each sensor."""
    # Hot path: once per control period with N = Ts * rate samples; a few
    # NumPy calls on the whole block (benchmarks/closed_loop.py measures it).
    n = true.shape[0]
    y = true + self.offset
    rng = self.rng
    if self._walk is not None:
      c, k = self._walk, self._walk_k
      walk = rng.standard_normal((n, k.size))
      walk *= k
      walk.cumsum(axis=0, out=walk)
      y[:, c] += walk
      self.offset[c] += walk[-1]
    if self._noise is not None:
      k = self._noise_k
      e = rng.standard_normal((n, k.size))
      e *= k
      y[:, self._noise] += e
    if self._quant is not None:
      c = self._quant
      q = y[:, c]  # a view for a slice, a copy for an index array
      if self._fast and not np.abs(q).max() >= self._grid_min:  # no quotient beyond 2^53
        q *= self._inv_res
        q.round(out=q)
        q *= self._res
      else:  # huge readings or a tiny step (see __init__): quantise the others only
        keep = np.abs(q) >= self._on_grid
        with np.errstate(over="ignore"):
          r = np.round(q / self._res) * self._res
        q = np.where(keep, q, r)
        y[:, c] = q
      if not isinstance(c, slice):
        y[:, c] = q
    if self._clip is not None:
      c = self._clip
      y[:, c] = y[:, c].clip(self._lo, self._hi)
    return y


def _columns(mask: np.ndarray):
  """The True columns of ``mask``: None (none), a slice (contiguous) or an index array."""
  idx = np.flatnonzero(mask)
  if idx.size == 0:
    return None
  if idx[-1] - idx[0] + 1 == idx.size:
    return slice(int(idx[0]), int(idx[-1]) + 1)
  return idx


# --- true sensor values ------------------------------------------------------


def analytic_sensors(params, x: np.ndarray) -> np.ndarray:
  """True encoder and gyro values of states x (N, 6) of the analytic model -> (N, 3).

  Encoders: the wheel hinge angles relative to the body, theta - psi -+ W/(2R) phi
  (left, right); gyro: the body-frame pitch rate, psi' (the body's angular
  velocity is psi' e_y + phi' z_world; its axle component is psi').
  """
  k = params.W / (2 * params.R)
  base = x[:, 0] - x[:, 1]
  out = np.empty((x.shape[0], 3))
  out[:, 0] = base - k * x[:, 4]
  out[:, 1] = base + k * x[:, 4]
  out[:, 2] = x[:, 3]
  return out
