"""The NXTway-GS's own estimator: the gyro integrated, its offset tracked by a low-pass.

Per sample (h = 1/rate), with e = (encoder_l + encoder_r)/2 the mean wheel angle
relative to the body, d = R/W (encoder_r - encoder_l) the yaw from the
encoders (rolling without slip) and g the gyro::

    psi'_hat = g - b_hat                          # the offset removed
    psi_hat  += h (g - b_hat)                     # integrated
    b_hat    = (1 - a) b_hat + a g                # offset tracking, a = h / offset_tc
    e'_f     = A_D e'_f + (1 - A_D) (e_new - e) / h    # rates: low-passed differences
    d'_f     = A_D d'_f + (1 - A_D) (d_new - d) / h

    x_hat = [e + psi_hat, psi_hat, e'_f + psi'_hat, psi'_hat, d, d'_f]

The offset tracking is the high-pass half of a complementary filter: the
gyro's slow part (its offset, and the mean of the true pitch rate, zero while
the robot balances) is removed before the integration; without an absolute
tilt sensor nothing corrects the integrated pitch itself, so an offset
error that the low-pass has not yet removed drifts into psi_hat. It uses no
model and no input (G_u = 0). It is linear and time-invariant, so it runs
over a period's samples in one product (:class:`~twsbr_mj.estimators.base.LinearFilter`).
"""

from __future__ import annotations

import numpy as np

from twsbr_mj.estimators.base import LinearFilter
from twsbr_mj.sensing.profile import SensingProfile

OFFSET_TC = 4.0  # s: time constant of the offset low-pass (a = 0.001 per 4 ms sample)
RATE_FILTER = 0.8  # A_D: low-pass on the encoder differences (NXTway-GS model, as recalled)


class ComplementaryFilter(LinearFilter):
  """Gyro integration with offset tracking (module docstring).

  Args:
    params: the robot's parameters (R, W for the yaw from the encoders).
    profile: a sensing profile with encoders and a gyro.
    offset_tc: [s] time constant of the offset low-pass.
    rate_filter: A_D in [0, 1): the rates' low-pass coefficient per sample.
  """

  name = "complementary"
  bias_index = 1
  # z = [psi, b, e, de_f, d, dd_f, dpsi]

  def __init__(
    self, params, profile: SensingProfile, *, offset_tc: float = OFFSET_TC, rate_filter: float = RATE_FILTER
  ):
    from twsbr_mj.core import validators

    if profile.ideal:
      from twsbr_mj.core.errors import InputError

      raise InputError(f"a complementary filter needs sensors; sensing profile {profile.name!r} has none")
    self.params, self.profile = params, profile
    assert profile.rate is not None  # a profile with sensors has a rate
    self.h = h = 1.0 / float(profile.rate)
    self.offset_tc = validators.positive("offset_tc", offset_tc, unit="seconds")
    self.rate_filter = validators.in_range("rate_filter", rate_filter, 0.0, 1.0, hi_open=True)
    a = min(1.0, h / self.offset_tc)
    ad = self.rate_filter
    kd = params.R / params.W
    ny = len(profile.measurements)
    F = np.zeros((7, 7))
    Gy = np.zeros((7, ny))
    # psi += h (g - b)
    F[0, 0], F[0, 1], Gy[0, 2] = 1.0, -h, h
    # b = (1 - a) b + a g
    F[1, 1], Gy[1, 2] = 1.0 - a, a
    # e' = A_D e' + (1 - A_D)(e_new - e)/h ; e = e_new
    c = (1.0 - ad) / h
    F[3, 3], F[3, 2], Gy[3, 0], Gy[3, 1] = ad, -c, 0.5 * c, 0.5 * c
    Gy[2, 0], Gy[2, 1] = 0.5, 0.5
    # d' likewise; d = R/W (r - l)
    F[5, 5], F[5, 4], Gy[5, 0], Gy[5, 1] = ad, -c, -kd * c, kd * c
    Gy[4, 0], Gy[4, 1] = -kd, kd
    # psi' = g - b (with the offset before this sample's update)
    F[6, 1], Gy[6, 2] = -1.0, 1.0
    self.F, self.Gy, self.Gu = F, Gy, np.zeros((7, 2))
    H = np.zeros((6, 7))
    H[0, 0] = H[0, 2] = 1.0
    H[1, 0] = 1.0
    H[2, 3] = H[2, 6] = 1.0
    H[3, 6] = 1.0
    H[4, 4] = 1.0
    H[5, 5] = 1.0
    self.H = H
    self._prepare()
    self.reset()

  def initial(self, x0: np.ndarray) -> np.ndarray:
    th, ps, dth, dps, ph, dph = x0
    return np.array([ps, 0.0, th - ps, dth - dps, ph, dph, dps])

  def settings(self) -> dict:
    return {"estimator": self.name, "h": self.h, "offset_tc": self.offset_tc, "rate_filter": self.rate_filter}
