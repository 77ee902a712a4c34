"""Delay compensation for any controller: a predictor on the nominal model.

With a computation/actuation delay d (the runner's ``delay``, a multiple of
the physics step in [0, Ts]) the input computed at t_k reaches the motors at
t_k + d; until then the motors hold the previous input. The predictor
advances the measured state over d with the nominal robot's linear model and
that held input (ZOH over d, exact for the linear model),

    x(t_k + d) = Phi(d) x(t_k) + Gamma(d) u(k-1),

and calls the wrapped controller with that state, at time t_k + d, with its
reference shifted by the whole periods in d (one row at d = Ts; none below:
the reference is read on the control grid). On the nominal linear plant this
makes the delayed loop the undelayed one, shifted by d (tests/controllers/test_delay.py).

The held input is the wrapped controller's previous output clipped at the
supply voltage (what the driver gives the motors; a disturbance on the
voltage is unknown to it), 0 before the first output after ``reset()``.
"""

from __future__ import annotations

import math

import numpy as np

from twsbr_mj.controllers.base import ControlInfo
from twsbr_mj.core import lazy_linalg as linalg  # scipy.linalg.expm, SciPy imported on first need
from twsbr_mj.core import validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams


def zoh(A: np.ndarray, B: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
  """(Phi (n, n), Gamma (n, m)): x(d) = Phi x(0) + Gamma u for u held over [0, d] [s]."""
  n, m = B.shape
  M = np.zeros((n + m, n + m))
  M[:n, :n], M[:n, n:] = A, B
  E = linalg.expm(M * d)
  return E[:n, :n], E[:n, n:]


class DelayCompensated:
  """``inner`` called on the state predicted over the delay (module docstring).

  Args:
    inner: any controller (:mod:`.base`).
    params: the nominal robot the predictor's model is built from.
    delay: [s] the delay to compensate, in [0, Ts]; None: the run's delay,
      set by the runner (:meth:`bind_delay`) before the run.

  The protocol's members pass through (``preview`` grows by the whole periods
  in the delay); ``settings()`` is the inner controller's with
  ``compensate_delay`` = the delay.
  """

  def __init__(self, inner, params: RobotParams | None = None, *, delay: float | None = None):
    self.inner = inner
    self.params = params if params is not None else RobotParams()
    self.Ts = float(inner.Ts)
    self._A, self._B, _ = analytic.linearize(self.params)
    self._v_supply = float(self.params.v_supply)
    self.delay: float | None = None
    self._fixed = delay is not None
    self.bind_delay(0.0 if delay is None else delay)
    if not self._fixed:
      self.delay = None
    self.reset()

  def bind_delay(self, delay: float) -> None:
    """Compensate ``delay`` [s] (the runner calls this with the run's delay);
    one given on construction must equal it (InputError naming both)."""
    d = validators.in_range("delay", delay, 0.0, self.Ts, unit="s")
    if self._fixed and self.delay is not None and not math.isclose(d, self.delay, abs_tol=1e-12):
      raise InputError(
        f"compensate_delay: the controller compensates delay = {self.delay:g} s, the run has {d:g} s"
      )
    self.delay = d
    self.shift = int(math.floor(d / self.Ts + 1e-9))  # whole periods in the delay
    self.Phi, self.Gamma = zoh(self._A, self._B, d)

  @property
  def preview(self) -> int:
    return int(getattr(self.inner, "preview", 0)) + self.shift

  @property
  def u_limit(self):
    return getattr(self.inner, "u_limit", None)

  @property
  def psi_limit(self):
    return getattr(self.inner, "psi_limit", None)

  @property
  def name(self) -> str:
    return f"{getattr(self.inner, 'name', type(self.inner).__name__)} + delay predictor"

  def settings(self) -> dict:
    inner = self.inner.settings() if callable(getattr(self.inner, "settings", None)) else {}
    return {**inner, "compensate_delay": self.delay}

  def reset(self) -> None:
    self.inner.reset()
    self.u_held = np.zeros(analytic.NU)

  def __call__(self, t: float, x: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, ControlInfo]:
    d = self.delay or 0.0
    if d:
      x = self.Phi @ np.asarray(x, dtype=float) + self.Gamma @ self.u_held
    n = self.preview - self.shift + 1
    u, info = self.inner(t + d, x, ref[self.shift : self.shift + n])
    self.u_held = np.clip(np.asarray(u, dtype=float), -self._v_supply, self._v_supply)
    return u, info
