"""What a controller is: a plain object called once per control period.

A controller never keeps simulation time, never steps physics and never logs:
the runner (:mod:`twsbr_mj.sim.runner`) owns the loop, the clock and the records.

Protocol::

    controller.Ts        # control period [s]
    controller.preview   # number of future reference samples it reads (>= 0)
    controller.reset()   # forget all internal state (warm starts, last input)
    u, info = controller(t, x, ref)

with ``t`` the time [s], ``x`` (6,) the state [theta, psi, theta', psi', phi,
phi'], ``ref`` (preview + 1, 3) the output reference y_r = [theta, psi, phi] at
t, t + Ts, ..., t + preview*Ts, and ``u`` (2,) volts [v_l, v_r].
"""

from __future__ import annotations

import dataclasses
import enum
import time
from typing import Protocol, runtime_checkable

import numpy as np

from twsbr_mj.core import choices, validators
from twsbr_mj.core.errors import InputError

# The paper's control period [s]: every controller's and command's default Ts.
DEFAULT_TS = choices.DEFAULT_TS


class DesignError(InputError):
  """A controller's options (period, weights, limits) are invalid, or no
  controller can be designed with them for the robot; the message names the
  option or the fields and the values."""


class ControlStatus(enum.IntEnum):
  """Outcome of one controller call (stable integer codes for logs)."""

  OK = 0
  # the solver returned a solution flagged inaccurate but within tolerance
  INACCURATE = 1
  # the solver failed; the controller applied a fallback (e.g. its previous plan)
  FAILED = 2


@dataclasses.dataclass
class ControlInfo:
  """What a controller reports with each input.

  Attributes:
    status: :class:`ControlStatus`.
    solve_time: time inside the numerical solver [s] (0 where there is none);
      the runner separately measures the whole call.
    iterations: solver iterations (0 where there is none).
    saturated: True if the input was clipped to the controller's limit.
  """

  status: ControlStatus = ControlStatus.OK
  solve_time: float = 0.0
  iterations: int = 0
  saturated: bool = False


@runtime_checkable
class Controller(Protocol):
  Ts: float
  preview: int

  def reset(self) -> None: ...

  def __call__(self, t: float, x: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, ControlInfo]: ...


def clip_input(u: np.ndarray, limit: float | None) -> tuple[np.ndarray, bool]:
  """Clip ``u`` to [-limit, limit] (no-op for None); returns (u, clipped)."""
  if limit is None:
    return u, False
  clipped = np.clip(u, -limit, limit)
  return clipped, bool(np.any(clipped != u))


def reference_state(ref_y: np.ndarray) -> np.ndarray:
  """The full-state set point for an output reference y_r = [theta, psi, phi]."""
  x_r = np.zeros(6)
  x_r[0], x_r[1], x_r[4] = ref_y[0], ref_y[1], ref_y[2]
  return x_r


class StateFeedback:
  """The call of a static gain: u = -K (x - x_ref), clipped at ``u_limit``
  (LQR, the robust gain). A subclass sets ``K`` (2, 6) [V per state unit]
  and ``u_limit`` [V] (None: no clip) in its constructor."""

  preview = 0
  K: np.ndarray
  u_limit: float | None

  def reset(self) -> None:
    pass  # stateless

  def __call__(self, t: float, x: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, ControlInfo]:
    t0 = time.perf_counter()
    u = -self.K @ (x - reference_state(ref[0]))
    u, sat = clip_input(u, self.u_limit)
    return u, ControlInfo(solve_time=time.perf_counter() - t0, saturated=sat)


def check_positive(name: str, value, *, allow_none: bool = False):
  """A positive finite scalar option as a float (None passes if ``allow_none``);
  otherwise a :class:`DesignError` naming it (:func:`twsbr_mj.core.validators.positive`)."""
  if value is None and allow_none:
    return None
  return validators.positive(name, value, error=DesignError)


def check_weight(name: str, value, size: int) -> np.ndarray:
  """A weight given as a scalar, a diagonal (size,) or a matrix (size, size).

  Returns the (size, size) symmetric positive semi-definite matrix; anything
  else is a :class:`DesignError` naming ``name``.
  """
  try:
    w = np.asarray(value, dtype=float)
  except (TypeError, ValueError):
    raise DesignError(f"{name} must be a number or an array of numbers, got {value!r}") from None
  if w.ndim == 0:
    w = w * np.eye(size)
  elif w.shape == (size,):
    w = np.diag(w)
  elif w.shape != (size, size):
    raise DesignError(
      f"{name} must be a scalar, a ({size},) diagonal or a ({size}, {size}) matrix; got shape {w.shape}"
    )
  if not np.all(np.isfinite(w)):
    raise DesignError(f"{name} must be finite, got {value!r}")
  if not np.allclose(w, w.T):
    raise DesignError(f"{name} must be symmetric")
  scale = float(np.abs(w).max())
  # eigenvalues of w / scale: a weight of 1e300 must not overflow on the way
  lowest = float(np.min(np.linalg.eigvalsh(w / scale))) if scale > 0 else 0.0
  if lowest < -1e-12 * max(1.0, scale) / max(scale, 1e-300):
    raise DesignError(f"{name} must be positive semi-definite")
  return w
