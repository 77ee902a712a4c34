"""What the pitch limit allows: the fastest rest-to-rest move under |psi| <= psi_max.

On the linearised model (:func:`twsbr_mj.robot.analytic.linearize`) eliminate the
common-mode input from the theta'' and psi'' rows: what remains is

    theta'' = c_psi psi + c_dtheta theta' + c_dpsi psi' + k psi''

and for the NXTway-GS family (wheel friction f_w = 0) the rate terms vanish
(the motor torque and back-EMF act equally and oppositely on wheels and
body), so a constant lean psi gives the steady acceleration R c_psi psi
(≈ 0.06 m/s^2 at 0.01 rad on the default robot, about 0.61 g psi: not g psi,
the wheels and the motors' inertia take their share). Integrated twice,
from rest to rest (theta' = psi = psi' = 0 at both ends), the k psi'' term
drops out and the distance is R c_psi times the double integral of psi with
zero mean: the lean is the acceleration of a double integrator, and the
fastest move of distance d is bang-bang,

    T_min = 2 sqrt(d / a_max),   a_max = R c_psi psi_max,

whatever the input (an input limit can only make it slower). That is a lower
bound for any controller on the linear model that keeps |psi| <= psi_max at
every instant; it is exact only when the rate terms vanish
(:attr:`MinTimeBound.exact`).
"""

from __future__ import annotations

import dataclasses
import math

from twsbr_mj.core import validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

# the rate terms count as zero below this fraction of c_psi (per s, per rad/s)
_EXACT_TOL = 1e-9


@dataclasses.dataclass(frozen=True)
class MinTimeBound:
  """The fastest rest-to-rest move under the pitch limit.

  distance [m], psi_max [rad]; accel [m/s^2] the steady acceleration at
  psi_max; time [s] = 2 sqrt(distance / accel); peak_speed [m/s] at mid-move
  = accel * time / 2; exact: the rate terms of the reduced theta'' equation
  vanish, so ``time`` is a true lower bound on the linear model.
  """

  distance: float
  psi_max: float
  accel: float
  time: float
  peak_speed: float
  exact: bool

  def as_dict(self) -> dict:
    return dataclasses.asdict(self)


def lean_coefficients(params: RobotParams) -> tuple[float, float, float, float]:
  """(c_psi [1/s^2], c_dtheta [1/s], c_dpsi [1/s], k [-]) of the reduced equation
  theta'' = c_psi psi + c_dtheta theta' + c_dpsi psi' + k psi'' (module doc), from
  the linear model with both wheels at the same voltage."""
  A, B, _ = analytic.linearize(params)
  b = B[2:4].sum(axis=1)  # theta'', psi'' per volt on both wheels
  k = b[0] / b[1]
  row = A[2] - k * A[3]  # over x = [theta, psi, theta', psi', phi, phi']
  return float(row[1]), float(row[2]), float(row[3]), float(k)


def steady_acceleration(params: RobotParams, psi: float) -> float:
  """Forward acceleration [m/s^2] at a constant lean ``psi`` [rad] from rest
  (linear model; R c_psi psi)."""
  psi = validators.finite("psi", psi)
  return float(params.R * lean_coefficients(params)[0] * psi)


def min_time_rest_to_rest(params: RobotParams, distance: float, psi_max: float) -> MinTimeBound:
  """The bang-bang bound (module doc) for a move of ``distance`` [m] (> 0)
  with |psi| <= ``psi_max`` [rad] (> 0)."""
  distance = validators.positive("distance", distance, unit="m")
  psi_max = validators.positive("psi_max", psi_max, unit="rad")
  c_psi, c_dth, c_dpsi, _ = lean_coefficients(params)
  accel = params.R * c_psi * psi_max
  if not accel > 0:
    raise InputError(f"the lean does not accelerate the robot forward (c_psi = {c_psi:.3g} 1/s^2): no bound")
  t = 2.0 * math.sqrt(distance / accel)
  exact = bool(max(abs(c_dth), abs(c_dpsi)) <= _EXACT_TOL * abs(c_psi))
  return MinTimeBound(
    distance=distance,
    psi_max=psi_max,
    accel=float(accel),
    time=t,
    peak_speed=float(accel * t / 2),
    exact=exact,
  )
