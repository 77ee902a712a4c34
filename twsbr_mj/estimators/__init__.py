"""State estimators: sensor readings and applied inputs -> the state a controller sees.

:mod:`twsbr_mj.estimators.base` gives the protocol (``reset``, ``update(y, u)``
-> ``(x_hat, info)``) and the vectorised linear filter both estimators are;
:mod:`~twsbr_mj.estimators.kalman` the Kalman filter with the gyro offset as
a state; :mod:`~twsbr_mj.estimators.complementary` the NXTway-GS's gyro
integration with offset tracking. :func:`make` builds one by name.
"""

from __future__ import annotations

from twsbr_mj.core import choices

ESTIMATORS = choices.ESTIMATORS


def make(name: str, params, profile):
  """An estimator by name ("kf", "complementary"; any case) for ``profile``;
  None for "none"."""
  from twsbr_mj.core import validators

  name = validators.choice("estimator", name, ESTIMATORS)
  if name == "none":
    return None
  if name == "kf":
    from twsbr_mj.estimators.kalman import KalmanFilter

    return KalmanFilter(params, profile)
  from twsbr_mj.estimators.complementary import ComplementaryFilter

  return ComplementaryFilter(params, profile)
