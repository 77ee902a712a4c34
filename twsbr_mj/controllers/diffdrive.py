"""A controller decorator that adds a differential voltage: the robot turns.

``DifferentialDrive(inner, amplitude=a, frequency=w)`` returns
u = inner(t, x, ref) + a sin(w t) [-1, +1] V, computed at each control period
and held like the inner controller's output, so that any plant it drives gets
the same voltages for the same states. ``twsbr validate`` uses it to drive
while turning, where the non-holonomic terms of the model act.
"""

from __future__ import annotations

import math

import numpy as np

from twsbr_mj.core import validators


class DifferentialDrive:
  """A controller plus a differential voltage a sin(w t) [-1, +1] (v_l, v_r) [V].

  Args:
    inner: any controller (:mod:`twsbr_mj.controllers.base` protocol); its
      Ts, preview and reset are passed through.
    amplitude: a [V] on each wheel, opposite signs (v_r gets +a sin(w t)).
    frequency: w [rad/s].
  """

  def __init__(self, inner, *, amplitude: float, frequency: float):
    self.amplitude = validators.finite("amplitude", amplitude)
    self.frequency = validators.finite("frequency", frequency)
    self.inner = inner
    self.Ts = inner.Ts
    self.preview = getattr(inner, "preview", 0)
    self.name = f"{getattr(inner, 'name', 'controller')} + {amplitude:g} sin({frequency:g} t) V differential"

  def reset(self) -> None:
    self.inner.reset()

  def __call__(self, t, x, ref):
    u, info = self.inner(t, x, ref)
    diff = self.amplitude * math.sin(self.frequency * t) * np.array([-1.0, 1.0])
    return np.asarray(u) + diff, info
