"""The analytic model's right-hand side for integrators: constants folded once.

:func:`twsbr_mj.robot.analytic.dynamics_with_position` is the model's
reference form: readable, tested against an independent sympy derivation,
and ~40 us a call (it builds the mass matrix, the input matrix and the bias
as arrays and reads a dozen derived parameters each time). An accurate
integration calls it ~2 000 times per simulated second: the analytic plant
of a fidelity verdict spent 85 % of its time there.

:func:`extended_rhs` returns the same equations for one robot with every
parameter product computed once and the rest in float arithmetic, ~8x
cheaper. It agrees with the reference form to rounding
(tests/robot/test_analytic_rhs.py); a state with a non-finite pitch or yaw
goes through the reference form, which gives the NaN the integrator reports.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

Rhs = Callable[[np.ndarray, np.ndarray, "np.ndarray | None"], np.ndarray]


def extended_rhs(p: RobotParams) -> Rhs:
  """``f(z, u, q_ext) -> z'`` of :func:`~twsbr_mj.robot.analytic.dynamics_with_position`
  for the robot ``p``: z (8,) = [x (6), px, py], u (2,) [V], q_ext (3,) or None."""
  R, L, M, m, g = p.R, p.L, p.M, p.m, p.g
  J_w, J_psi = p.J_w, p.J_psi
  a_in, k_in = p.alpha, p.W / (2 * p.R)
  b, bf = p.beta, p.beta + p.f_w
  rotor = 2 * p.n**2 * p.J_m
  MLR = M * L * R
  mgl = M * g * L
  K = M * L**2 + p.J_roll - p.J_phi  # as analytic.bias
  yaw_damping = p.W**2 / (2 * p.R**2) * bf
  # mass matrix: d_tt, d_pp constant; d_tp = MLR cos(psi) - rotor; d_ff = ff0 + ff_s sin^2 + J_phi cos^2
  d_tt = (2 * m + M) * R**2 + 2 * J_w + rotor
  d_pp = M * L**2 + J_psi + rotor
  ff0 = 0.5 * m * p.W**2 + 2 * p.J_wd + p.W**2 / (2 * p.R**2) * (J_w + p.n**2 * p.J_m)
  ff_s, ff_c = M * L**2 + p.J_roll, p.J_phi
  # params.sagittal_det, its cancellation-free expansion
  wheels = 2 * m * R**2 + 2 * J_w
  det0 = wheels * (M * L**2 + J_psi) + M * R**2 * J_psi
  det_r = rotor * (wheels + J_psi)

  def f(z: np.ndarray, u: np.ndarray, q_ext: np.ndarray | None = None) -> np.ndarray:
    _, psi, dth, dps, phi, dph = (float(v) for v in z[:6])
    if not (math.isfinite(psi) and math.isfinite(phi)):
      return analytic.dynamics_with_position(p, z, u, q_ext)
    s, c = math.sin(psi), math.cos(psi)
    ul, ur = float(u[0]), float(u[1])
    h_t = -MLR * s * (dps * dps + dph * dph) + 2 * bf * dth - 2 * b * dps
    h_p = -K * s * c * dph * dph - mgl * s - 2 * b * dth + 2 * b * dps
    h_f = 2 * K * s * c * dps * dph + MLR * s * dth * dph + yaw_damping * dph
    r0 = a_in * ul + a_in * ur - h_t
    r1 = -a_in * ul - a_in * ur - h_p
    r2 = -k_in * a_in * ul + k_in * a_in * ur - h_f
    if q_ext is not None:
      r0, r1, r2 = r0 + float(q_ext[0]), r1 + float(q_ext[1]), r2 + float(q_ext[2])
    d_tp = MLR * c - rotor
    ls, rlc = L * s, R + L * c
    det = det0 + (MLR * s) ** 2 + det_r + rotor * M * (rlc * rlc + ls * ls)
    d_ff = ff0 + ff_s * s * s + ff_c * c * c
    v = R * dth
    return np.array(
      [
        dth,
        dps,
        (d_pp * r0 - d_tp * r1) / det,
        (d_tt * r1 - d_tp * r0) / det,
        dph,
        r2 / d_ff,
        v * math.cos(phi),
        v * math.sin(phi),
      ]
    )

  return f
