"""Sensing profiles as data: which sensors the controller's estimator reads, how well.

A profile is a :class:`SensingProfile`; the built-ins are TOML files next to
this module (``ideal.toml``, ``nxt.toml``), listed by :data:`BUILTIN`, and a
file of your own with the same schema loads with :func:`load` (validated, the
error names the field). Schema (SI units; angles in rad)::

    name = "my_sensors"
    description = "free text"
    rate = 250.0              # Hz: every sensor is sampled at this rate

    [encoder]                 # both wheel encoders: wheel angle relative to the body [rad]
    resolution = 0.0174533    # quantisation step (one count) [rad]; 0: none
    noise = 0.0               # white noise, standard deviation per sample [rad]
    bias = 0.0                # constant offset [rad]
    bias_std = 0.0            # spread of a random initial offset drawn per run [rad]
    bias_walk = 0.0           # offset random walk [rad/sqrt(s)]
    range = inf               # saturation, the reading is clipped to +-range [rad]

    [gyro]                    # single-axis rate gyro about the axle: pitch rate [rad/s]
    ...                       # the same fields, in rad/s (bias_walk in rad/s/sqrt(s))

    [accelerometer]           # optional: body-frame x (forward) and z specific force [m/s^2]
    ...

A profile without ``[encoder]`` and ``[gyro]`` is *ideal*: there are no
sensors and the controller is handed the exact state (today's behaviour,
:data:`IDEAL`). A profile with sensors needs both (the estimators read the
encoders and the gyro; the accelerometer, where present, is recorded beside
them). Every channel of a sensor gets the same model (:mod:`twsbr_mj.sensing.models`):
``reading = clip(q(true + offset + white noise), -range, range)`` with ``q``
rounding to the nearest multiple of ``resolution`` and ``offset = bias +
bias_std * N(0, 1) + random walk``.

This module imports no NumPy: the command line validates ``--sensing`` with it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from twsbr_mj.core import validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.core.toml import check_keys, read_toml, resolve


class SensingError(InputError):
  """A sensing profile is invalid; the message names the field and the value."""


SENSORS = ("encoder", "gyro", "accelerometer")
UNITS = {"encoder": "rad", "gyro": "rad/s", "accelerometer": "m/s^2"}
CHANNEL_FIELDS = ("resolution", "noise", "bias", "bias_std", "bias_walk", "range")
TOP_FIELDS = ("name", "description", "rate") + SENSORS
# the measurement vector of a profile with sensors, in this order (MEASUREMENTS
# plus ACCELEROMETER_MEASUREMENTS where the profile has an accelerometer)
MEASUREMENTS = ("encoder_l", "encoder_r", "gyro")
ACCELEROMETER_MEASUREMENTS = ("accel_x", "accel_z")
_DIR = Path(__file__).resolve().parent

# Upper bounds, so that a profile's numbers stay far from the float maximum
# wherever they go (1e308 overflowed: noise**2, the quantiser, the sample
# period 1/rate cast to an index):
# - CHANNEL_MAX for resolution, noise, |bias|, bias_std [the sensor's unit]
#   and bias_walk [unit/sqrt(s)]: 1e3 rad is 160 wheel turns of error per
#   sample, 1e3 rad/s 160 times the NXT gyro's range, 1e3 m/s^2 100 g: beyond
#   any sensor worth modelling, so nothing meaningful is refused; and small
#   enough that the variances (1e6, the Kalman filter's R and Q), the readings
#   and the offset's walk over any run that fits in memory stay finite and the
#   filter's Riccati equation solvable.
# - RATE_MAX [Hz]: a sample period of 1 us, 500 times shorter than the default
#   physics step; the period must be a whole number of physics steps anyway
#   (twsbr_mj.sensing.loop), and a run at a shorter step is beyond the memory
#   limit within seconds.
CHANNEL_MAX = 1e3
RATE_MAX = 1e6


@dataclasses.dataclass(frozen=True)
class Channel:
  """The model of one sensor (every one of its channels); units of the sensor.

  resolution: quantisation step (0: none); noise: white-noise standard
  deviation per sample; bias: constant offset; bias_std: standard deviation
  of a random initial offset drawn per run; bias_walk: random-walk intensity
  [unit/sqrt(s)]; range: saturation (inf: none).
  """

  resolution: float = 0.0
  noise: float = 0.0
  bias: float = 0.0
  bias_std: float = 0.0
  bias_walk: float = 0.0
  range: float = math.inf

  def __post_init__(self):
    for name in ("resolution", "noise", "bias_std", "bias_walk"):
      validators.in_range(name, getattr(self, name), 0.0, CHANNEL_MAX, error=SensingError)
    validators.in_range("bias", self.bias, -CHANNEL_MAX, CHANNEL_MAX, error=SensingError)
    v = validators._as_float(self.range)
    if v is None or not v > 0 or math.isnan(v):
      raise SensingError(
        f"range must be a positive number (inf: no saturation), got {validators.show(self.range)}"
      )

  @property
  def variance(self) -> float:
    """Per-sample variance of the reading's error about the true value plus
    its offset: white noise plus uniform quantisation (step^2/12)."""
    return self.noise**2 + self.resolution**2 / 12.0

  def as_dict(self) -> dict[str, float]:
    return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class SensingProfile:
  """What the robot measures: a sample rate and a model per sensor.

  rate [Hz] (None for an ideal profile); encoder, gyro, accelerometer a
  :class:`Channel` or None (absent).
  """

  name: str
  description: str = ""
  rate: float | None = None
  encoder: Channel | None = None
  gyro: Channel | None = None
  accelerometer: Channel | None = None

  def __post_init__(self):
    if not isinstance(self.name, str) or not self.name:
      raise SensingError(f"sensing profile name must be a non-empty string, got {self.name!r}")
    if not isinstance(self.description, str):
      raise SensingError(f"description must be a string, got {validators.show(self.description)}")
    has = [s for s in SENSORS if getattr(self, s) is not None]
    if has:
      for s in ("encoder", "gyro"):
        if getattr(self, s) is None:
          raise SensingError(
            f"sensing profile {self.name!r}: missing table [{s}] (a profile "
            f"with sensors needs the encoders and the gyro)"
          )
      if self.rate is None:
        raise SensingError(f"sensing profile {self.name!r}: missing field 'rate' (Hz)")
      _rate(self.rate)
    elif self.rate is not None:
      _rate(self.rate)

  def samples_per_period(self, Ts: float) -> int:
    """Samples per control period Ts [s]: rate * Ts, which must be a whole
    number, at least one (0 for an ideal profile); else a SensingError naming
    the rate, Ts and the rates allowed (the multiples of 1/Ts)."""
    if self.ideal:
      return 0
    rate = float(self.rate)  # type: ignore[arg-type]
    n = validators.whole_multiple(rate * Ts, 1.0)
    if n is None:
      base = 1.0 / Ts
      raise SensingError(
        f"sensing profile {self.name!r}: rate = {validators.show(self.rate)} Hz gives {rate * Ts:.6g} "
        f"samples per control period Ts = {Ts!r} s (Ts is not an integer multiple of the sample "
        f"period 1/rate = {1.0 / rate:.6g} s); it must give a whole number, at least one: "
        f"a multiple of 1/Ts = {base:g} Hz ({base:g}, {2 * base:g}, {3 * base:g}, ... Hz, "
        f"at most {RATE_MAX:g})"
      )
    return n

  @property
  def ideal(self) -> bool:
    """No sensors: the controller sees the exact state."""
    return self.encoder is None

  @property
  def measurements(self) -> tuple[str, ...]:
    """Names of the measurement vector's entries (() for an ideal profile)."""
    if self.ideal:
      return ()
    return MEASUREMENTS + (ACCELEROMETER_MEASUREMENTS if self.accelerometer is not None else ())

  def channels(self) -> tuple[Channel, ...]:
    """The model of each entry of the measurement vector."""
    out = []
    for name in self.measurements:
      sensor = "encoder" if name.startswith("encoder") else ("gyro" if name == "gyro" else "accelerometer")
      out.append(getattr(self, sensor))
    return tuple(out)

  def as_dict(self) -> dict[str, Any]:
    """The TOML schema as a plain dict (for run settings and logs)."""
    out: dict[str, Any] = {"name": self.name, "description": self.description}
    if self.rate is not None:
      out["rate"] = self.rate
    for s in SENSORS:
      ch = getattr(self, s)
      if ch is not None:
        out[s] = ch.as_dict()
    return out


def _rate(value: Any) -> float:
  return validators.in_range("rate", value, 0.0, RATE_MAX, lo_open=True, unit="Hz", error=SensingError)


def _channel(where: str, table: Any) -> Channel:
  if not isinstance(table, Mapping):
    raise SensingError(f"{where} must be a table ([{where}]), got {validators.show(table)}")
  check_keys(where, table, CHANNEL_FIELDS, SensingError)
  try:
    return Channel(**dict(table))
  except SensingError as e:
    raise SensingError(f"{where}.{e}") from None


def from_dict(data: Mapping[str, Any], *, default_name: str = "sensing") -> SensingProfile:
  """Build and validate a profile from the TOML schema (module docstring)."""
  check_keys("sensing profile", data, TOP_FIELDS, SensingError)
  rate = data.get("rate")
  if rate is not None:
    rate = _rate(rate)
  sensors = {s: _channel(s, data[s]) for s in SENSORS if s in data}
  return SensingProfile(
    name=data.get("name", default_name), description=data.get("description", ""), rate=rate, **sensors
  )


BUILTIN = ("ideal", "nxt")


def load(name_or_path: str | Path) -> SensingProfile:
  """A built-in profile by name (any case), or a profile TOML file by path
  (:func:`twsbr_mj.core.toml.resolve`)."""
  found = resolve(name_or_path, BUILTIN, "sensing profile", SensingError)
  if isinstance(found, str):
    data = read_toml(_DIR / f"{found}.toml", f"built-in sensing profile {found!r}", SensingError)
    return from_dict(data, default_name=found)
  data = read_toml(found, f"sensing file {str(name_or_path)!r}", SensingError)
  return from_dict(data, default_name=found.stem)


IDEAL = SensingProfile(name="ideal", description="the exact state: no sensors, no noise")
