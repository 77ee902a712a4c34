"""An input-disturbance observer: offset-free control with two slow states.

The model it assumes: the ZOH model with a constant disturbance on the two
inputs [V] (a supply offset, a slope, friction, or the model's error as far
as the inputs can explain it),

    x(k+1) = Ad x(k) + Bd (u(k) + d).

At each control instant, from the measured x(k) and the previous call's
x(k-1), u(k-1) and estimate d_hat(k-1), the one-step prediction error
corrects the estimate:

    e(k) = x(k) - Ad x(k-1) - Bd (u(k-1) + d_hat(k-1))       (6,)
    d_hat(k) = d_hat(k-1) + L e(k),   L = (1 - pole) pinv(Bd)   (2, 6)

pinv(Bd) Bd = I, so a true constant d is estimated with an error that
shrinks by ``pole`` every period, on both channels (``pole`` in [0, 1): 0.9
at Ts = 0.1 s is a time constant of about 1 s).

How the MPC uses it. The velocity form predicts from dx_m(k) = x(k) - x(k-1):
it reads a disturbance on all six states off the last step, the one-step
residual w(k) = x(k) - Ad x(k-1) - Bd u(k-1) (an implicit estimate, with
gains of several volts per unit on x(k-1) on a mismatched robot:
../shared/docs/ROBUST_NOTES.md). In its place the controller gives the
velocity form the x(k-1) that the model and the estimate make consistent
with x(k): the least change of the measured one,

    x_prev = x(k-1) + T (w(k) - Bd d_hat(k)),   T = pinv(Ad) (truncated),

so that Ad x_prev = x(k) - Bd (u(k-1) + d_hat(k)) and the prediction is
x(k+1) = Ad x(k) + Bd (u(k) + d_hat): the disturbance enters through the
inputs only, and slowly (:meth:`InputDisturbanceObserver.step`). T is not
Ad^-1: the ZOH over 0.1 s takes the motors' fast modes to 3e-11 and 8e-5, so
Ad's condition number is 5e11 and its inverse would multiply rounding into
volts; the pseudo-inverse drops the directions Ad shrinks below
:data:`RCOND` of its largest gain (the model's one-period motion cannot
explain a residual there, and the velocity form's A dx_m does not see it).
With ``pole`` = 0 and a disturbance that truly enters through Bd the
residual is Bd d_hat, x_prev is the measured x(k-1), and the controller is
the velocity form's own (tests/controllers/test_disturbance.py).
"""

from __future__ import annotations

import numpy as np

from twsbr_mj.core import validators
from twsbr_mj.core.choices import DEFAULT_OBSERVER_POLE, DISTURBANCE_MODELS
from twsbr_mj.core.errors import InputError

__all__ = ["DISTURBANCE_MODELS", "DEFAULT_OBSERVER_POLE", "RCOND", "InputDisturbanceObserver", "check_pole"]

# Ad's singular values below RCOND x its largest are dropped from T = pinv(Ad): the
# nominal robot's are 7.6, 1.0, 1.0, 0.34, 8e-5 and 1.4e-11 (the two fast modes), so
# the sagittal fast mode's is dropped (its inverse would turn rounding into 1e-4 of x)
RCOND = 1e-6


def check_pole(name: str, value, *, error: type[InputError] = InputError) -> float:
  """``value`` as a pole in [0, 1) (an error naming ``name`` otherwise)."""
  v = validators.non_negative(name, value, error=error)
  if v >= 1:
    raise error(f"{name} must be in [0, 1) (a stable estimate), got {value!r}")
  return v


class InputDisturbanceObserver:
  """The observer of the module docstring for the model (Ad (n, n), Bd (n, nu)).

  Args:
    pole: the estimate's error pole per period, in [0, 1).
    estimate: False: no update, d_hat stays what it is given (the
      ``disturbance = "none"`` MPC: 0, or the tube's estimate).

  Attributes:
    L: (nu, n) the observer gain (1 - pole) pinv(Bd).
    T: (n, n) Ad's truncated pseudo-inverse (:data:`RCOND`).
  """

  def __init__(
    self, Ad: np.ndarray, Bd: np.ndarray, *, pole: float = DEFAULT_OBSERVER_POLE, estimate: bool = True
  ):
    self.Ad = np.asarray(Ad, dtype=float)
    self.Bd = np.asarray(Bd, dtype=float)
    self.pole = check_pole("observer_pole", pole)
    self.estimate = bool(estimate)
    self.L = (1.0 - self.pole) * np.linalg.pinv(self.Bd)
    self.T = np.linalg.pinv(self.Ad, rcond=RCOND)

  def residual(self, x: np.ndarray, x_prev: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """w(k) = x(k) - Ad x(k-1) - Bd u(k-1) (n,): what the nominal model missed."""
    return x - np.dot(self.Ad, x_prev) - np.dot(self.Bd, u_prev)

  def update(self, d_prev: np.ndarray, w: np.ndarray) -> np.ndarray:
    """d_hat(k) (nu,) [V] from d_hat(k-1) and the residual w(k) (d_prev itself
    when ``estimate`` is False)."""
    if not self.estimate:
      return d_prev
    return d_prev + np.dot(self.L, w - np.dot(self.Bd, d_prev))

  def step(
    self, d_prev: np.ndarray, x: np.ndarray, x_prev: np.ndarray, u_prev: np.ndarray
  ) -> tuple[np.ndarray, np.ndarray]:
    """(d_hat(k) (nu,) [V], the x(k-1) (n,) to give the velocity form), from
    d_hat(k-1), x(k), the measured x(k-1) and u(k-1) [V]."""
    w = self.residual(x, x_prev, u_prev)
    d = self.update(d_prev, w)
    return d, x_prev + np.dot(self.T, w - np.dot(self.Bd, d))

  def linear(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """:meth:`step` as linear maps of xi = [x(k-1) (n); u(k-1) (nu); d_hat(k-1) (nu)]
    and x(k): ((D_xi, D_x), (P_xi, P_x)) with d_hat(k) = D_xi xi + D_x x and the
    velocity form's x(k-1) = P_xi xi + P_x x."""
    A, B, T = self.Ad, self.Bd, self.T
    n, nu = B.shape
    W_xi = np.hstack([-A, -B, np.zeros((n, nu))])  # w = W_xi xi + x
    if self.estimate:
      D_xi = self.L @ W_xi
      D_xi[:, n + nu :] += np.eye(nu) - self.L @ B
      D_x = self.L.copy()
    else:
      D_xi = np.zeros((nu, n + 2 * nu))
      D_xi[:, n + nu :] = np.eye(nu)
      D_x = np.zeros((nu, n))
    P_xi = T @ (W_xi - B @ D_xi)
    P_xi[:, :n] += np.eye(n)
    P_x = T @ (np.eye(n) - B @ D_x)
    return (D_xi, D_x), (P_xi, P_x)
