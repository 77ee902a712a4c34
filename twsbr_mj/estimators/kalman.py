"""A Kalman filter on the analytic linear model, with the gyro offset as a state.

Model at the sensor rate h = 1/rate (the ZOH discretisation of
:func:`twsbr_mj.robot.analytic.linearize`), augmented with the gyro offset b::

    z = [x (6), b],   z_{j+1} = A z_j + B u_j + w_j,   y_j = C z_j + v_j
    y = [encoder_l, encoder_r, gyro] = [theta - psi - k phi, theta - psi + k phi, psi' + b],
    k = W / (2 R)

Process noise w: white accelerations on theta'', psi'' and phi'' of intensity
``accel_noise`` [rad/s^2/sqrt(Hz)] (what the linear model leaves out:
non-linear terms, the soft contact, pushes) and the offset's random walk
(the profile's ``bias_walk``, at least ``min_bias_walk`` so that the filter
keeps tracking it), discretised exactly (Van Loan). Measurement noise v: each
channel's white noise plus its quantisation, variance noise^2 + step^2/12
(:attr:`twsbr_mj.sensing.profile.Channel.variance`).

The gain is the steady-state one (python-control ``dlqe`` on the DARE),
in the measurement-update ("current estimator") form
``z_j = z_j^- + K (y_j - C z_j^-)``, ``z_j^- = A z_{j-1} + B u_j``: a
linear time-invariant filter that runs over a period's samples in one
product. :class:`TimeVaryingKalman` is the same model with the Riccati
recursion run sample by sample from a prior covariance (the NEES/NIS tests
use it; the steady-state gain is its limit). An accelerometer's columns, when
the profile has one, are ignored.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from twsbr_mj.estimators.base import LinearFilter
from twsbr_mj.robot import analytic
from twsbr_mj.sensing.profile import SensingProfile

NX, NZ, NY = 6, 7, 3
ACCEL_NOISE = 0.5  # rad/s^2/sqrt(Hz): model error on the accelerations (tuned, docs/sensing.md)
MIN_BIAS_WALK = 1e-4  # rad/s/sqrt(s): the filter's floor on the offset's random walk


def model(params, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """The augmented model at sample period h: A (7, 7), B (7, 2), C (3, 7)."""
  Ad, Bd, _ = analytic.discretize(params, h)
  A = np.eye(NZ)
  A[:NX, :NX] = Ad
  B = np.zeros((NZ, 2))
  B[:NX] = Bd
  k = params.W / (2 * params.R)
  C = np.zeros((NY, NZ))
  C[0, [0, 1, 4]] = [1.0, -1.0, -k]
  C[1, [0, 1, 4]] = [1.0, -1.0, k]
  C[2, [3, 6]] = [1.0, 1.0]
  return A, B, C


def process_noise(params, h: float, *, accel_noise: float, bias_walk: float) -> np.ndarray:
  """Qd (7, 7): continuous white accelerations (theta'', psi'', phi'') of
  intensity accel_noise^2 and an offset walk of bias_walk^2, over one sample
  (Van Loan's exact discretisation of the linear model)."""
  A, _, _ = analytic.linearize(params)
  Ac = np.zeros((NZ, NZ))
  Ac[:NX, :NX] = A
  G = np.zeros((NZ, 4))
  G[2, 0] = G[3, 1] = G[5, 2] = 1.0
  G[6, 3] = 1.0
  Qc = np.diag([accel_noise**2] * 3 + [bias_walk**2])
  M = np.zeros((2 * NZ, 2 * NZ))
  M[:NZ, :NZ] = -Ac
  M[:NZ, NZ:] = G @ Qc @ G.T
  M[NZ:, NZ:] = Ac.T
  E = scipy.linalg.expm(M * h)
  Ad = E[NZ:, NZ:].T
  Qd = Ad @ E[:NZ, NZ:]
  return 0.5 * (Qd + Qd.T)


def measurement_noise(profile: SensingProfile) -> np.ndarray:
  """Rd (3, 3): per-sample variances of encoder_l, encoder_r, gyro (a floor of
  1e-12 keeps an exact channel invertible)."""
  enc, gyro = profile.encoder.variance, profile.gyro.variance
  return np.diag(np.maximum([enc, enc, gyro], 1e-12))


class _KalmanModel:
  """Shared construction: the model, the noise, the checks."""

  def _build(
    self,
    params,
    profile: SensingProfile,
    accel_noise: float,
    bias_walk: float | None,
    initial_bias_std: float | None,
  ):
    if profile.ideal:
      from twsbr_mj.core.errors import InputError

      raise InputError(f"a Kalman filter needs sensors; sensing profile {profile.name!r} has none")
    self.params, self.profile = params, profile
    self.h = 1.0 / float(profile.rate)
    self.accel_noise = float(accel_noise)
    self.bias_walk = float(max(profile.gyro.bias_walk, MIN_BIAS_WALK) if bias_walk is None else bias_walk)
    self.initial_bias_std = float(profile.gyro.bias_std if initial_bias_std is None else initial_bias_std)
    self.A, self.B, self.C = model(params, self.h)
    self.Q = process_noise(params, self.h, accel_noise=self.accel_noise, bias_walk=self.bias_walk)
    self.R = measurement_noise(profile)
    self.ny = len(profile.measurements)
    self.bias_mean = float(profile.gyro.bias)

  def initial(self, x0: np.ndarray) -> np.ndarray:
    return np.concatenate([x0, [self.bias_mean]])

  def settings(self) -> dict:
    return {
      "estimator": self.name,
      "h": self.h,
      "accel_noise": self.accel_noise,
      "bias_walk": self.bias_walk,
      "initial_bias_std": self.initial_bias_std,
    }


class KalmanFilter(_KalmanModel, LinearFilter):
  """Steady-state Kalman filter (module docstring).

  Args:
    params: the robot's :class:`~twsbr_mj.robot.params.RobotParams`.
    profile: a sensing profile with encoders and a gyro.
    accel_noise: [rad/s^2/sqrt(Hz)] process noise on the accelerations.
    bias_walk: [rad/s/sqrt(s)] the offset walk the filter assumes (default:
      the profile's, at least MIN_BIAS_WALK).
  """

  name = "kf"
  bias_index = 6

  def __init__(
    self,
    params,
    profile: SensingProfile,
    *,
    accel_noise: float = ACCEL_NOISE,
    bias_walk: float | None = None,
    initial_bias_std: float | None = None,
  ):
    from twsbr_mj.controllers.dare import dlqe  # python-control's, without its 1 s import

    self._build(params, profile, accel_noise, bias_walk, initial_bias_std)
    A, B, C = self.A, self.B, self.C
    # dlqe: the a-priori steady-state covariance P of x[n+1] = A x + G w, y = C x + v
    try:
      _, P, _ = dlqe(A, np.eye(NZ), C, self.Q, self.R)
    except (np.linalg.LinAlgError, ValueError) as e:  # e.g. 3 Hz: no stabilising solution
      from twsbr_mj.sensing.profile import SensingError

      first = str(e).splitlines()[0] if str(e) else type(e).__name__
      raise SensingError(
        f"sensing profile {profile.name!r}: the Kalman filter has no steady-state gain at rate = "
        f"{profile.rate!r} Hz (sample period {self.h:.6g} s): {first}; sample faster"
      ) from None
    self.P_prior = np.asarray(P)
    S = C @ self.P_prior @ C.T + self.R
    self.K = np.linalg.solve(S, C @ self.P_prior).T  # P C^T S^-1
    self.S = S
    self.P = (np.eye(NZ) - self.K @ C) @ self.P_prior  # a-posteriori
    IKC = np.eye(NZ) - self.K @ C
    self.F = IKC @ A
    self.Gu = IKC @ B
    self.Gy = np.zeros((NZ, self.ny))
    self.Gy[:, :NY] = self.K
    self.H = np.zeros((NX, NZ))
    self.H[:, :NX] = np.eye(NX)
    self._prepare()
    self.reset()

  def bias_time_constant(self) -> float:
    """[s] time constant of the slowest mode of the error dynamics F = (I - K C) A,
    which is the gyro offset's: how fast an offset error decays."""
    lam = np.abs(np.linalg.eigvals(self.F))
    return float(-self.h / np.log(lam.max()))


class TimeVaryingKalman(_KalmanModel):
  """The same model with the covariance propagated sample by sample (tests,
  consistency checks): ``predict(u)`` then ``correct(y)``."""

  name = "kf (time-varying)"

  def __init__(
    self,
    params,
    profile: SensingProfile,
    *,
    accel_noise: float = ACCEL_NOISE,
    bias_walk: float | None = None,
    initial_bias_std: float | None = None,
    initial_std=None,
  ):
    self._build(params, profile, accel_noise, bias_walk, initial_bias_std)
    sd = np.zeros(NX) if initial_std is None else np.asarray(initial_std, dtype=float)
    self.P0 = np.diag(np.concatenate([sd**2, [self.initial_bias_std**2]]))
    self.reset()

  def reset(self, x0=None) -> None:
    self.z = self.initial(np.zeros(NX) if x0 is None else np.asarray(x0, dtype=float))
    self.P = self.P0.copy()

  def predict(self, u: np.ndarray) -> None:
    self.z = self.A @ self.z + self.B @ u
    self.P = self.A @ self.P @ self.A.T + self.Q

  def correct(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measurement update with y (3,); returns (innovation (3,), its covariance S)."""
    nu = y[:NY] - self.C @ self.z
    S = self.C @ self.P @ self.C.T + self.R
    K = np.linalg.solve(S, self.C @ self.P).T
    self.z = self.z + K @ nu
    IKC = np.eye(NZ) - K @ self.C
    self.P = IKC @ self.P @ IKC.T + K @ self.R @ K.T  # Joseph form
    self.P = 0.5 * (self.P + self.P.T)
    return nu, S
