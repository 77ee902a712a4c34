"""Sensing: what the controller's estimator reads (profiles as data, sensor models).

:mod:`twsbr_mj.sensing.profile` declares the profiles (TOML, validated; light,
no NumPy); :mod:`twsbr_mj.sensing.models` turns true sensor values into
readings (quantisation, white noise, offsets and their random walk,
saturation). The runner (:func:`twsbr_mj.sim.runner.run`) samples the plant's
sensors at the profile's rate, applies these models and hands the readings
to an estimator (:mod:`twsbr_mj.estimators`); docs/sensing.md explains it all.
"""

from twsbr_mj.sensing.profile import (
  BUILTIN,
  IDEAL,
  MEASUREMENTS,
  Channel,
  SensingError,
  SensingProfile,
  from_dict,
  load,
)

__all__ = [
  "BUILTIN",
  "IDEAL",
  "MEASUREMENTS",
  "Channel",
  "SensingError",
  "SensingProfile",
  "from_dict",
  "load",
]
