"""How the runner closes the loop through sensors: the checks and the settings.

:func:`plan` validates what a run is given (a sensing profile, an estimator, a
delay, a seed) against its physics step and control period and returns a
:class:`Loop`: the sample period and the delay in physics steps, the record's
extra column widths and the settings the run record keeps. The runner
(:func:`twsbr_mj.sim.runner.run`) does the sampling; this module does no numerics.

Timing, per control period [t_k, t_k + Ts) of n physics steps:

* the sensors are sampled every ``n_sample`` physics steps (1/rate), the last
  sample of a period at the next control instant;
* at t_k (k >= 1) the estimator gets the period's samples and the inputs
  applied over them, and returns the estimate the controller is called with;
  at t_0 the controller sees the prior, the scenario's initial state;
* with a delay of ``n_delay`` physics steps the voltage computed at t_k is
  applied from t_k + delay; before that the previous one holds (0 V before
  the first). A delay of a whole period applies it over the next period.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from twsbr_mj.core import validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.sensing.profile import IDEAL, SensingError, SensingProfile


def _steps(name: str, value: float, dt: float) -> int:
  """``value`` [s] as a whole number of physics steps (within floating-point
  rounding, as the control period: :func:`twsbr_mj.sim.runner.compute_n_steps`),
  or an InputError."""
  if value == 0:
    return 0
  n = validators.whole_multiple(value, dt)
  if n is None:
    raise InputError(f"{name} = {value!r} s is not an integer multiple of the physics timestep {dt!r} s")
  return n


@dataclasses.dataclass(frozen=True)
class SensingSetup:
  """What a run senses through, as asked for (not yet checked against the run's
  timing: :func:`plan` does that): the profile, the estimator, the delay [s]
  and the noise seed. :meth:`kwargs` gives the keyword arguments of
  :func:`twsbr_mj.sim.runner.run`."""

  sensing: SensingProfile = IDEAL
  estimator: Any = None
  delay: float = 0.0
  seed: int | None = None

  def kwargs(self) -> dict[str, Any]:
    return {"sensing": self.sensing, "estimator": self.estimator, "delay": self.delay, "seed": self.seed}

  @property
  def estimator_name(self) -> str:
    return str(getattr(self.estimator, "name", "none"))


@dataclasses.dataclass(frozen=True)
class Loop:
  """A checked sensing loop (module docstring). n_sample is 0 when ideal."""

  profile: SensingProfile
  estimator: Any
  delay: float
  seed: int | None
  n_delay: int
  n_sample: int

  @property
  def sensed(self) -> bool:
    return not self.profile.ideal

  @property
  def n_meas(self) -> int:
    return len(self.profile.measurements)

  @property
  def n_bias(self) -> int:
    return 1 if self.estimator is not None else 0

  def settings(self) -> dict[str, Any]:
    est = self.estimator
    if est is None:
      est_settings: dict[str, Any] = {"estimator": "none"}
    else:
      s = est.settings() if callable(getattr(est, "settings", None)) else {}
      est_settings = {"estimator": str(getattr(est, "name", type(est).__name__)), **dict(s)}
    return {
      "profile": self.profile.as_dict(),
      "estimator": est_settings,
      "delay": self.delay,
      "seed": self.seed,
    }


def plan(
  profile: SensingProfile | None,
  estimator,
  *,
  delay: float = 0.0,
  seed: int | None = None,
  dt: float,
  Ts: float,
  n_steps: int,
) -> Loop:
  """The checked :class:`Loop` of a run (module docstring); InputError naming
  what does not fit."""
  profile = IDEAL if profile is None else profile
  delay = validators.in_range("delay", delay, 0.0, Ts, unit="s (at most one control period Ts)")
  n_delay = _steps("delay", delay, dt)
  if profile.ideal:
    if estimator is not None:
      raise SensingError(
        f"an estimator needs sensors: sensing profile {profile.name!r} has none "
        f"(use --sensing nxt or a profile file, or --estimator none)"
      )
    return Loop(profile, None, delay, None, n_delay, 0)
  if estimator is None:
    raise SensingError(
      f"sensing profile {profile.name!r} measures, it does not give the state: "
      f"choose an estimator (kf or complementary)"
    )
  h = 1.0 / float(profile.rate)  # type: ignore[arg-type]
  n_sample = _steps(f"sensing profile {profile.name!r}: sample period 1/rate", h, dt)
  if n_sample < 1 or n_steps % n_sample or profile.samples_per_period(Ts) * n_sample != n_steps:
    profile.samples_per_period(Ts)  # the message naming the rate and the rates allowed
    raise SensingError(
      f"sensing profile {profile.name!r}: the control period Ts = {Ts!r} s is not "
      f"an integer multiple of the sample period 1/rate = {h!r} s"
    )
  est_h = getattr(estimator, "h", h)
  if abs(float(est_h) - h) > 1e-12 * h:
    raise SensingError(
      f"the estimator runs at h = {est_h!r} s, the sensing profile {profile.name!r} samples every {h!r} s"
    )
  seed = 0 if seed is None else validators.positive_int("seed", seed, minimum=0)
  return Loop(profile, estimator, delay, seed, n_delay, n_sample)
