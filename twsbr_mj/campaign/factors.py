"""Random and swept factors: what a campaign varies, and how it is drawn.

A factor is a *target* (a dotted name) and, when sampled, a *distribution*:

targets
  ``robot.<field>``   a :class:`~twsbr_mj.robot.params.RobotParams` field (``robot.M``)
  ``initial.<state>`` an entry of the initial state (``initial.psi`` [rad])
  ``push.force``      the forward force of every push of the scenario [N]
  ``push.start``, ``push.duration``        [s]
  ``voltage.offset``  the offset of every voltage disturbance, both motors [V]
  ``voltage.start``, ``voltage.duration``  [s]
  ``reference.<signal>.amplitude|start|width``  every reference on that
                      signal (``reference.position.amplitude`` [m])

distributions (a TOML inline table)
  ``{dist = "uniform", low = A, high = B}``
  ``{dist = "relative", spread = 0.2}``: uniform in nominal * [1 - s, 1 + s]
  ``{dist = "normal", mean = M, std = S, low = A, high = B}``: truncated to
  [low, high]; the bounds are required when the target must be positive

Every draw comes from its own stream, keyed by (master seed, sample index,
factor name): adding or removing a factor leaves the others' draws alone, and
every controller and cell of one sample sees the same robot (paired).
A distribution whose support reaches values its target refuses (a mass at or
below zero, a negative push duration) is refused when the spec is loaded.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Mapping
from typing import Any

from twsbr_mj.core import validators
from twsbr_mj.core.conventions import STATE_NAMES
from twsbr_mj.core.errors import InputError
from twsbr_mj.core.toml import check_keys
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim.scenarios import DISTURBANCES, SIGNALS, Scenario

DISTRIBUTIONS = ("uniform", "relative", "normal")
_DIST_FIELDS = {"uniform": ("low", "high"), "relative": ("spread",), "normal": ("mean", "std", "low", "high")}
_DISTURBANCE_FIELDS = {"push": ("force", "start", "duration"), "voltage": ("offset", "start", "duration")}
_REFERENCE_FIELDS = ("amplitude", "start", "width")


class CampaignError(InputError):
  """A campaign spec is invalid; the message names the field and the value."""


@dataclasses.dataclass(frozen=True)
class Target:
  """Where a factor's value goes: ``kind`` robot/initial/push/voltage/reference."""

  name: str
  kind: str
  field: str
  signal: str = ""

  @property
  def column(self) -> str:
    """The dataset column holding the factor's value (dots -> underscores)."""
    return self.name.replace(".", "_")

  def lower_bound(self) -> tuple[float, bool] | None:
    """(bound, open) the value must respect, or None: positive fields are
    open at 0, non-negative ones closed at 0."""
    if self.kind == "robot":
      f = {f.name: f for f in dataclasses.fields(RobotParams)}[self.field]
      return (0.0, not f.metadata["allow_zero"])
    if self.field in ("duration",):
      return (0.0, True)
    if self.field in ("start", "width"):
      return (0.0, self.field == "width")
    return None


def parse_target(name: Any) -> Target:
  """The :class:`Target` a factor name denotes; unknown names are refused."""
  if not isinstance(name, str):
    raise CampaignError(f"factor name must be a string, got {name!r}")
  parts = name.split(".")
  head = parts[0]
  robot_fields = [f.name for f in dataclasses.fields(RobotParams)]
  if head == "robot" and len(parts) == 2 and parts[1] in robot_fields:
    return Target(name, "robot", parts[1])
  if head == "initial" and len(parts) == 2 and parts[1] in STATE_NAMES:
    return Target(name, "initial", parts[1])
  if head in DISTURBANCES and len(parts) == 2 and parts[1] in _DISTURBANCE_FIELDS[head]:
    return Target(name, head, parts[1])
  if head == "reference" and len(parts) == 3 and parts[1] in SIGNALS and parts[2] in _REFERENCE_FIELDS:
    return Target(name, "reference", parts[2], signal=parts[1])
  raise CampaignError(
    f"unknown factor {name!r}; factors are robot.<{'|'.join(robot_fields)}>, "
    f"initial.<{'|'.join(STATE_NAMES)}>, push.<force|start|duration>, "
    f"voltage.<offset|start|duration>, reference.<{'|'.join(SIGNALS)}>.<amplitude|start|width>"
  )


@dataclasses.dataclass(frozen=True)
class Distribution:
  """A factor's distribution (module docstring); ``params`` as given."""

  dist: str
  low: float | None = None
  high: float | None = None
  spread: float | None = None
  mean: float | None = None
  std: float | None = None

  def as_dict(self) -> dict[str, Any]:
    return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}

  def support(self, nominal: float) -> tuple[float, float]:
    """The interval [lo, hi] of values it can produce around ``nominal``."""
    if self.dist == "uniform":
      return (self.low, self.high)
    if self.dist == "relative":
      a, b = nominal * (1 - self.spread), nominal * (1 + self.spread)
      return (min(a, b), max(a, b))
    lo = -math.inf if self.low is None else self.low
    hi = math.inf if self.high is None else self.high
    return (lo, hi)

  def draw(self, u: float, nominal: float) -> float:
    """The value at quantile ``u`` in [0, 1) (inverse CDF)."""
    if self.dist == "uniform":
      return self.low + (self.high - self.low) * u
    if self.dist == "relative":
      return nominal * (1 - self.spread + 2 * self.spread * u)
    from scipy.special import ndtr, ndtri

    lo, hi = self.support(nominal)
    a = 0.0 if lo == -math.inf else float(ndtr((lo - self.mean) / self.std))
    b = 1.0 if hi == math.inf else float(ndtr((hi - self.mean) / self.std))
    q = a + (b - a) * u
    q = min(max(q, 1e-300), 1 - 1e-16)  # the open ends of the CDF
    return float(min(max(self.mean + self.std * float(ndtri(q)), lo), hi))


def parse_distribution(where: str, table: Any) -> Distribution:
  """A :class:`Distribution` from its TOML inline table, checked."""
  if not isinstance(table, Mapping):
    raise CampaignError(f'{where} must be a table such as {{dist = "relative", spread = 0.2}}, got {table!r}')
  dist = validators.choice(f"{where}.dist", table.get("dist"), DISTRIBUTIONS, error=CampaignError)
  allowed = _DIST_FIELDS[dist]
  check_keys(f"{where} (a {dist} distribution)", table, ("dist", *allowed), CampaignError)
  values = {
    k: validators.finite(f"{where}.{k}", table[k], error=CampaignError) for k in allowed if k in table
  }
  required = {"uniform": ("low", "high"), "relative": ("spread",), "normal": ("mean", "std")}[dist]
  for key in required:
    if key not in values:
      raise CampaignError(f"{where}: missing field {key!r} for a {dist} distribution")
  if dist == "relative":
    validators.in_range(f"{where}.spread", values["spread"], 0.0, 1.0, lo_open=True, error=CampaignError)
  if dist == "normal":
    validators.positive(f"{where}.std", values["std"], error=CampaignError)
  lo, hi = values.get("low"), values.get("high")
  if lo is not None and hi is not None and not lo < hi:
    raise CampaignError(f"{where}: low = {lo!r} must be below high = {hi!r}")
  return Distribution(dist=dist, **values)


def nominal(target: Target, params: RobotParams, scenario: Scenario) -> float | None:
  """The target's value in the nominal robot and scenario (None: the
  scenario has no disturbance or reference it could change)."""
  if target.kind == "robot":
    return float(getattr(params, target.field))
  if target.kind == "initial":
    return float(scenario.initial[STATE_NAMES.index(target.field)])
  if target.kind == "reference":
    refs = [r for r in scenario.references if r.signal == target.signal]
    return float(getattr(refs[0], target.field)) if refs else None
  dists = [d for d in scenario.disturbances if d.kind == target.kind]
  if not dists:
    return None
  d = dists[0]
  return float(d.value[0]) if target.field in ("force", "offset") else float(getattr(d, target.field))


def check_support(where: str, target: Target, dist: Distribution, nominal_value: float) -> None:
  """Refuse a distribution that can produce a value the target refuses."""
  bound = target.lower_bound()
  if bound is None:
    return
  lo, _ = dist.support(nominal_value)
  b, open_ = bound
  bad = lo <= b if open_ else lo < b
  if bad:
    need = f"> {b:g}" if open_ else f">= {b:g}"
    hint = " (give a normal distribution low = ...)" if dist.dist == "normal" else ""
    raise CampaignError(
      f"{where}: {dist.dist} distribution {dist.as_dict()} reaches "
      f"{target.name} = {lo:g}, but {target.name} must be {need}{hint}"
    )


def quantile(master_seed: int, sample: int, name: str) -> float:
  """The uniform number in [0, 1) that draws factor ``name`` of ``sample``.

  Its own stream per (master seed, sample, factor): see the module docstring.
  """
  import numpy as np

  key = zlib.crc32(name.encode())
  return float(np.random.default_rng([master_seed, sample, key]).random())


def noise_seed(master_seed: int, sample: int) -> int:
  """The sensor-noise seed of ``sample`` (0 <= seed < 2**31)."""
  import numpy as np

  return int(np.random.default_rng([master_seed, sample, zlib.crc32(b"sensing.seed")]).integers(2**31))


def apply(
  values: Mapping[str, float], params: RobotParams, scenario: Scenario
) -> tuple[RobotParams, Scenario]:
  """The robot and scenario with the factors' ``values`` (name -> value) set.

  Raises :class:`~twsbr_mj.core.errors.InputError` (from the parameter or
  scenario checks) for a combination that is invalid.
  """
  robot = {}
  initial = list(scenario.initial)
  refs = list(scenario.references)
  dists = list(scenario.disturbances)
  for name, value in values.items():
    t = parse_target(name)
    if t.kind == "robot":
      robot[t.field] = value
    elif t.kind == "initial":
      initial[STATE_NAMES.index(t.field)] = value
    elif t.kind == "reference":
      refs = [dataclasses.replace(r, **{t.field: value}) if r.signal == t.signal else r for r in refs]
    else:

      def change(d):
        if d.kind != t.kind:
          return d
        if t.field in ("force", "offset"):
          v = (value, d.value[1]) if t.kind == "push" else (value, value)
          return dataclasses.replace(d, value=v)
        return dataclasses.replace(d, **{t.field: value})

      dists = [change(d) for d in dists]
  if robot:
    params = params.replace(**robot)
  scenario = scenario.with_changes(initial=tuple(initial), references=tuple(refs), disturbances=tuple(dists))
  return params, scenario
