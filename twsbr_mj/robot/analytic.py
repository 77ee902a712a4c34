"""Analytic model of the robot: D(q) q'' = W u - h(q, q').

Generalised coordinates q = [theta, psi, phi]: mean wheel angle (forward
displacement R*theta), body pitch (+ leans forward) and yaw (+ counter-
clockwise seen from above). State x = [theta, psi, theta', psi', phi, phi'],
input u = [v_l, v_r] in volts, outputs y = [theta, psi, phi].

The equations are Kane's equations of the rolling robot (no slip, no lateral
skid: a non-holonomic system) for exactly the bodies of the MuJoCo model:

* body: mass M at distance L above the axle, principal inertias
  (J_roll, J_psi, J_phi) about its centre of mass;
* two wheels: mass m, inertia J_w about the axle and J_wd about a diameter,
  centres at +-W/2 on the axle;
* two rotors: inertia n^2 J_m on the wheel's angle relative to the body
  (MuJoCo's joint armature).

Against Yamamoto's equations (which substitute the rolling constraints into
the Lagrangian) this keeps the centripetal term -M L R sin(psi) phi'^2 of the
theta row, the forward/yaw coupling M L R sin(psi) theta' phi' of the phi row,
the wheels' diametral inertia and the body's roll inertia in the yaw inertia.
At upright the linearisation is Yamamoto's closed form (plus 2 J_wd in the yaw
inertia). tests/robot/test_analytic.py checks all of this against an independent
sympy KanesMethod derivation, finite differences and Yamamoto's closed form.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from twsbr_mj.core import validators
from twsbr_mj.core.conventions import INPUT_NAMES, OUTPUT_INDEX, OUTPUT_NAMES, STATE_NAMES  # noqa: F401
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot.params import ParameterError, RobotParams, describe_changes, sagittal_det

NX, NU, NY = 6, 2, 3


def mass_matrix(p: RobotParams, psi: float) -> np.ndarray:
  """D(q), shape (3, 3), symmetric positive definite; depends on pitch only."""
  c = np.cos(psi)
  rotor = 2 * p.n**2 * p.J_m
  d_tt = (2 * p.m + p.M) * p.R**2 + 2 * p.J_w + rotor
  d_tp = p.M * p.L * p.R * c - rotor
  d_pp = p.M * p.L**2 + p.J_psi + rotor
  d_ff = yaw_inertia(p, psi)
  return np.array([[d_tt, d_tp, 0.0], [d_tp, d_pp, 0.0], [0.0, 0.0, d_ff]])


def yaw_inertia(p: RobotParams, psi: float) -> float:
  """The (phi, phi) entry of D(q) [kg m^2]."""
  s, c = np.sin(psi), np.cos(psi)
  wheels = 0.5 * p.m * p.W**2 + 2 * p.J_wd + p.W**2 / (2 * p.R**2) * (p.J_w + p.n**2 * p.J_m)
  body = p.M * p.L**2 * s**2 + p.J_roll * s**2 + p.J_phi * c**2
  return wheels + body


def input_matrix(p: RobotParams) -> np.ndarray:
  """W, shape (3, 2): generalised forces per volt on [v_l, v_r]."""
  a = p.alpha
  k = p.W / (2 * p.R)
  return np.array([[a, a], [-a, -a], [-k * a, k * a]])


def bias(p: RobotParams, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
  """h(q, q'), shape (3,): Coriolis, centripetal, gravity and motor damping.

  Sign convention of the paper: D q'' = W u - h.
  """
  _, psi, _ = q
  dth, dps, dph = dq
  s, c = np.sin(psi), np.cos(psi)
  MLR = p.M * p.L * p.R
  # inertia combination multiplying the phi'^2 (psi row) and psi' phi' (phi row)
  # terms: the body's COM offset plus its roll/yaw inertia difference.
  K = p.M * p.L**2 + p.J_roll - p.J_phi
  b, fw = p.beta, p.f_w
  k2 = p.W**2 / (2 * p.R**2)
  h_theta = -MLR * s * (dps**2 + dph**2) + 2 * (b + fw) * dth - 2 * b * dps
  h_psi = -K * s * c * dph**2 - p.M * p.g * p.L * s - 2 * b * dth + 2 * b * dps
  h_phi = 2 * K * s * c * dps * dph + MLR * s * dth * dph + k2 * (b + fw) * dph
  return np.array([h_theta, h_psi, h_phi])


def dynamics(p: RobotParams, x: np.ndarray, u: np.ndarray, q_ext: np.ndarray | None = None) -> np.ndarray:
  """x' = f(x, u) for one state, shapes x (6,), u (2,) -> (6,).

  ``q_ext`` (3,): external generalised forces on q = [theta, psi, phi], e.g.
  :func:`push_forces` (None: none).
  """
  x = np.asarray(x, dtype=float)
  u = np.asarray(u, dtype=float)
  q = x[[0, 1, 4]]
  dq = x[[2, 3, 5]]
  rhs = input_matrix(p) @ u - bias(p, q, dq)
  if q_ext is not None:
    rhs += q_ext
  ddq = _solve_block(mass_matrix(p, q[1]), rhs, sagittal_det(p, float(q[1])))
  return np.array([dq[0], dq[1], ddq[0], ddq[1], dq[2], ddq[2]])


def push_forces(p: RobotParams, x: np.ndarray, force) -> np.ndarray:
  """Generalised forces (3,) on [theta, psi, phi] of a horizontal force
  ``force`` = (f_x, f_y) [N], world frame, at the body's centre of mass."""
  psi, phi = x[1], x[4]
  fx, fy = force[0], force[1]
  forward = fx * np.cos(phi) + fy * np.sin(phi)
  leftward = -fx * np.sin(phi) + fy * np.cos(phi)
  return np.array([p.R * forward, p.L * np.cos(psi) * forward, p.L * np.sin(psi) * leftward])


def dynamics_with_position(
  p: RobotParams, z: np.ndarray, u: np.ndarray, q_ext: np.ndarray | None = None
) -> np.ndarray:
  """f extended by the axle midpoint's planar position, z = [x(6), px, py].

  The rolling constraint gives px' = R theta' cos(phi), py' = R theta' sin(phi).
  """
  dx = dynamics(p, z[:6], u, q_ext)
  v = p.R * z[2]
  return np.concatenate([dx, [v * np.cos(z[4]), v * np.sin(z[4])]])


def _solve_block(D: np.ndarray, rhs: np.ndarray, det: float | None = None) -> np.ndarray:
  # D is block diagonal (2x2 sagittal, 1x1 yaw): solve in closed form. ``det``
  # (params.sagittal_det) is the sagittal determinant computed without the
  # cancellation of a*c - b*b when the rotors dominate.
  a, b, c = D[0, 0], D[0, 1], D[1, 1]
  if det is None:
    det = a * c - b * b
  return np.array([(c * rhs[0] - b * rhs[1]) / det, (a * rhs[1] - b * rhs[0]) / det, rhs[2] / D[2, 2]])


def linearize(p: RobotParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Continuous-time (A, B, C) at upright rest, in closed form.

  Returns A (6, 6), B (6, 2), C (3, 6) with x' = A x + B u, y = C x.
  A :class:`ParameterError` naming the fields that differ from the defaults
  if an entry overflows (the fields' derived quantities are finite, see
  :data:`twsbr_mj.robot.params.DERIVED`, but their ratios need not be).
  """
  D = mass_matrix(p, 0.0)
  b, fw = p.beta, p.f_w
  # sagittal: Ds [theta''; psi''] = G [theta; psi] + Fd [theta'; psi'] + Wu u
  G = np.array([[0.0, 0.0], [0.0, p.M * p.g * p.L]])
  Fd = np.array([[-2 * (b + fw), 2 * b], [2 * b, -2 * b]])
  Wu = input_matrix(p)
  with np.errstate(all="ignore"):
    # the inverse in closed form with the cancellation-free determinant
    Dinv = np.array([[D[1, 1], -D[0, 1]], [-D[0, 1], D[0, 0]]]) / sagittal_det(p)
    A = np.zeros((NX, NX))
    B = np.zeros((NX, NU))
    A[0, 2] = A[1, 3] = A[4, 5] = 1.0
    A[2:4, 0:2] = Dinv @ G
    A[2:4, 2:4] = Dinv @ Fd
    B[2:4, :] = Dinv @ Wu[:2]
    A[5, 5] = -(p.W**2) / (2 * p.R**2) * (b + fw) / D[2, 2]
    B[5, :] = Wu[2] / D[2, 2]
  if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
    raise ParameterError(
      f"{describe_changes(p)}: the linearised model overflows (an entry of A or B is not a finite number)"
    )
  return A, B, output_matrix()


def output_matrix() -> np.ndarray:
  """C, shape (3, 6): picks y = [theta, psi, phi] from x."""
  C = np.zeros((NY, NX))
  C[range(NY), OUTPUT_INDEX] = 1.0
  return C


def discretize(p: RobotParams, Ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Zero-order-hold discretisation at ``Ts`` seconds.

  The matrix exponential of [[A, B], [0, 0]] Ts (:func:`zoh`), as
  python-control's ``c2d(..., "zoh")`` computes it through SciPy, without
  importing python-control (1 s: scipy.signal and matplotlib).

  Returns Ad (6, 6), Bd (6, 2), C (3, 6). An :class:`InputError` naming
  ``Ts`` and the fields that differ from the defaults where the result would
  not be finite: an unstable pole that grows beyond the largest float over
  one period (e^(lambda Ts) > 1.8e308), or a matrix exponential that
  overflows (a pole so fast that |lambda| Ts is beyond what it resolves).
  """
  Ts = validators.seconds("Ts", Ts)
  A, B, C = linearize(p)
  with np.errstate(all="ignore"):
    poles = np.linalg.eigvals(A)
  growth, fastest = float(np.max(poles.real)), float(np.max(np.abs(poles)))

  def refuse(why: str) -> InputError:
    return InputError(
      f"{describe_changes(p, {'Ts': f'{Ts:.6g} s'})}: the zero-order-hold model overflows: {why}"
    )

  stiff = (
    f"the fastest pole {fastest:.3g} 1/s times Ts is {fastest * Ts:.3g}, beyond what the "
    f"matrix exponential resolves"
  )
  if growth * Ts > _LOG_MAX:
    # an unstable pole below the eigenvalues' rounding error (|A| eps) is noise of a stiff model
    if growth < 1e-8 * fastest:
      raise refuse(stiff)
    raise refuse(f"the unstable pole {growth:.3g} 1/s grows by e^{growth * Ts:.3g} over one period")
  with np.errstate(all="ignore"), warnings.catch_warnings():
    warnings.simplefilter("ignore")
    try:
      Ad, Bd = zoh(A, B, Ts)
      ok = bool(np.all(np.isfinite(Ad)) and np.all(np.isfinite(Bd)))
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
      ok = False
  if not ok:
    raise refuse(stiff)
  return Ad, Bd, C


def zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
  """(Ad (n, n), Bd (n, m)) of x' = A x + B u held constant over ``Ts`` [s].

  The operations of scipy.signal.cont2discrete's "zoh" (python-control's
  c2d): one expm of the (n + m)-square block matrix, so the result is the
  same to the last bit (tests/robot/test_analytic.py). No checks: see
  :func:`discretize`.
  """
  # scipy.linalg.expm, imported on a miss of the design cache (importing the plant needs no SciPy)
  from twsbr_mj.core import lazy_linalg as linalg

  n, m = A.shape[0], B.shape[1]
  em = np.vstack((np.hstack((A, B)), np.zeros((m, n + m))))
  ms = linalg.expm(Ts * em)[:n, :]
  return ms[:, :n], ms[:, n:]


_LOG_MAX = math.log(np.finfo(float).max)  # 709.8: e^x overflows beyond
