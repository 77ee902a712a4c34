"""A campaign is data: controllers x scenarios x sensing x factors, from TOML.

Schema (every key but ``controller`` optional)::

  name = "robustness"                    # default: the file's stem
  description = "..."
  samples = 200                          # random samples (robots, states, noise) per cell
  seed = 0                               # master seed
  plant = "mujoco"                       # or "analytic"
  scenarios = ["paper_case1", "paper_case2"]   # built-in names or .toml paths
  # or [[scenario]] tables in the scenario schema (twsbr_mj.sim.scenarios)
  sensing = ["ideal"]                    # profile names/paths, or tables:
  # [[sensing]] profile = "nxt", estimator = "kf", delay = 0.0
  batch = 12                             # episodes per Dask task, run in lock step (not part of the results)

  [physics]                              # the plant's simulation settings (robot.mjmodel.SimOptions);
  integrator = "rk4"                     # default: SimOptions' own, recorded in the identity, so a
  timestep = 0.002                       # folder written under other settings is never resumed
  contact_timeconst = 0.004              # with these
  contact_cone = "elliptic"

  [[controller]]                         # one per controller; key unique
  key = "mpc_u_psi"
  kind = "mpc"                           # lqr | lqt | mpc | tube | robust | ... (controllers.catalog.KINDS)
  label = "MPC |u|<=5V |psi|<=0.01"      # default: the key
  u_limit = 5.0                          # any other key: a constructor option
  compensate_delay = false               # any kind: the delay predictor (controllers.delay)
  psi_limit = 0.01

  [factors]                              # sampled (twsbr_mj.campaign.factors)
  "robot.M" = {dist = "relative", spread = 0.2}

  [sweep]                                # a grid: every combination is a cell
  "push.force" = [0.5, 1.0, 2.0]

  [smoke]                                # what --smoke changes (CI size)
  samples = 2
  sweep = {"push.force" = [1.0, 3.0]}

Everything is checked when the spec is loaded, before any episode runs:
unknown keys, controller options (each controller is built once on the
nominal robot), sensing profiles and estimators, factor names, distributions
whose support leaves the valid range, and each factor at its extremes.
:meth:`CampaignSpec.identity` is what a campaign's results depend on; a
changed identity under an existing output folder is refused
(:func:`difference` names the first difference).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from twsbr_mj.campaign.factors import (
  CampaignError,
  Distribution,
  check_support,
  nominal,
  parse_distribution,
  parse_target,
)
from twsbr_mj.core import choices, validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.core.toml import check_keys, read_toml, resolve
from twsbr_mj.robot.params import RobotParams

SPEC_VERSION = 2  # 2: the identity records the physics settings ([physics])
TOP_FIELDS = (
  "name",
  "description",
  "samples",
  "seed",
  "plant",
  "scenarios",
  "scenario",
  "sensing",
  "batch",
  "controller",
  "factors",
  "sweep",
  "smoke",
  "physics",
)
SMOKE_FIELDS = ("samples", "sweep")
CONTROLLER_FIELDS = ("key", "kind", "label")
SENSING_FIELDS = ("profile", "estimator", "delay")
PLANTS = choices.PLANTS
BUILTIN_DIR = Path(__file__).resolve().parent / "builtin"
BUILTIN = ("robustness", "push", "pulse", "delay")
MAX_EPISODES = 10_000_000


@dataclasses.dataclass(frozen=True)
class ControllerEntry:
  key: str
  kind: str
  label: str
  options: Mapping[str, Any]

  def as_dict(self) -> dict[str, Any]:
    return {"key": self.key, "kind": self.kind, "label": self.label, "options": dict(self.options)}


@dataclasses.dataclass(frozen=True)
class SensingEntry:
  """What the controllers see: a profile, its estimator, a delay [s]."""

  profile: Any  # twsbr_mj.sensing.profile.SensingProfile
  estimator: str
  delay: float

  @property
  def label(self) -> str:
    if self.profile.ideal and not self.delay:
      return self.profile.name
    out = f"{self.profile.name}+{self.estimator}"
    return out + (f"+delay{self.delay:g}s" if self.delay else "")

  def as_dict(self) -> dict[str, Any]:
    return {"profile": self.profile.as_dict(), "estimator": self.estimator, "delay": self.delay}


@dataclasses.dataclass(frozen=True)
class Cell:
  """One scenario x sensing x sweep point; ``sweep`` maps factor -> value."""

  index: int
  scenario: Any  # twsbr_mj.sim.scenarios.Scenario (before the factors)
  sensing: SensingEntry
  sweep: Mapping[str, float]

  @property
  def label(self) -> str:
    parts = [self.scenario.name, self.sensing.label]
    parts += [f"{k}={v:g}" for k, v in self.sweep.items()]
    return " ".join(parts)


@dataclasses.dataclass(frozen=True)
class CampaignSpec:
  """A validated campaign (module docstring)."""

  name: str
  description: str
  samples: int
  seed: int
  plant: str
  scenarios: tuple
  sensing: tuple[SensingEntry, ...]
  controllers: tuple[ControllerEntry, ...]
  factors: Mapping[str, Distribution]
  sweep: Mapping[str, tuple[float, ...]]
  batch: int | None = None
  smoke: bool = False
  # every SimOptions field, resolved (the [physics] table over the defaults)
  physics: Mapping[str, Any] = dataclasses.field(default_factory=lambda: _physics({}))

  @property
  def sim_options(self):
    """The plant's :class:`twsbr_mj.robot.mjmodel.SimOptions`."""
    from twsbr_mj.robot.mjmodel import SimOptions

    return SimOptions(**self.physics)

  # --- the episode grid -----------------------------------------------------
  @functools.cached_property
  def cells(self) -> tuple[Cell, ...]:
    points = list(itertools.product(*self.sweep.values())) if self.sweep else [()]
    out: list[Cell] = []
    for sc, se, pt in itertools.product(self.scenarios, self.sensing, points):
      out.append(Cell(len(out), sc, se, dict(zip(self.sweep, pt))))
    return tuple(out)

  @property
  def n_episodes(self) -> int:
    return self.samples * len(self.cells) * len(self.controllers)

  def locate(self, episode: int) -> tuple[int, Cell, ControllerEntry]:
    """(sample, cell, controller) of episode index ``episode``.

    Sample-major: the episodes of one sample (every cell and controller, the
    same robot) are consecutive, so a batch builds few robots and a campaign
    stopped early has whole samples.
    """
    cells = self.cells
    per_sample = len(cells) * len(self.controllers)
    sample, rest = divmod(int(episode), per_sample)
    cell, ctrl = divmod(rest, len(self.controllers))
    return sample, cells[cell], self.controllers[ctrl]

  # --- identity ---------------------------------------------------------------
  def identity(self) -> dict[str, Any]:
    """Everything the rows depend on, as plain JSON data (not ``batch``)."""
    return {
      "version": SPEC_VERSION,
      "name": self.name,
      "description": self.description,
      "samples": self.samples,
      "seed": self.seed,
      "plant": self.plant,
      "scenarios": [s.as_dict() for s in self.scenarios],
      "sensing": [s.as_dict() for s in self.sensing],
      "controllers": [c.as_dict() for c in self.controllers],
      "factors": {k: d.as_dict() for k, d in self.factors.items()},
      "sweep": {k: list(v) for k, v in self.sweep.items()},
      "smoke": self.smoke,
      "physics": dict(self.physics),
    }

  def digest(self) -> str:
    text = json.dumps(self.identity(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def difference(old: Any, new: Any, path: str = "") -> str | None:
  """The first difference between two identities, as 'path: was A, now B'."""
  if isinstance(old, dict) and isinstance(new, dict):
    for key in list(old) + [k for k in new if k not in old]:
      where = f"{path}.{key}" if path else str(key)
      if key not in new:
        return f"{where}: was {_show(old[key])}, now absent"
      if key not in old:
        return f"{where}: was absent, now {_show(new[key])}"
      d = difference(old[key], new[key], where)
      if d:
        return d
    return None
  if isinstance(old, list) and isinstance(new, list):
    for i, (a, b) in enumerate(zip(old, new)):
      d = difference(a, b, f"{path}[{i}]")
      if d:
        return d
    if len(old) != len(new):
      return f"{path}: was {len(old)} entries, now {len(new)}"
    return None
  if old != new:
    return f"{path}: was {_show(old)}, now {_show(new)}"
  return None


def _show(v: Any) -> str:
  return validators.show(json.dumps(v) if isinstance(v, (dict, list)) else v)


# --- loading -----------------------------------------------------------------


def _list(where: str, value: Any) -> list:
  if isinstance(value, (str, Mapping)):
    return [value]
  if not isinstance(value, (list, tuple)) or not value:
    raise CampaignError(f"{where} must be a non-empty list, got {validators.show(value)}")
  return list(value)


def _scenarios(data: Mapping[str, Any], base: Path) -> tuple:
  from twsbr_mj.sim import scenarios

  if "scenarios" in data and "scenario" in data:
    raise CampaignError("give either scenarios = [...] or [[scenario]] tables, not both")
  entries = _list("scenarios", data.get("scenarios", data.get("scenario", ["tilt"])))
  out = []
  for i, e in enumerate(entries):
    where = f"scenarios[{i}]"
    try:
      if isinstance(e, str):
        out.append(
          scenarios.load(resolve(e, scenarios.BUILTIN, "scenario", scenarios.ScenarioError, base=base))
        )
      elif isinstance(e, Mapping):
        out.append(scenarios.from_dict(e, default_name=f"scenario{i}"))
      else:
        raise CampaignError(f"must be a scenario name, a .toml path or a table, got {validators.show(e)}")
    except InputError as err:
      raise CampaignError(f"{where}: {err}") from None
  names = [s.name for s in out]
  dup = next((n for n in names if names.count(n) > 1), None)
  if dup:
    raise CampaignError(f"scenarios: {dup!r} appears twice")
  return tuple(out)


def _sensing(data: Mapping[str, Any], base: Path) -> tuple[SensingEntry, ...]:
  from twsbr_mj import estimators
  from twsbr_mj.sensing import profile as profiles

  out = []
  for i, e in enumerate(_list("sensing", data.get("sensing", ["ideal"]))):
    where = f"sensing[{i}]"
    if isinstance(e, str):
      e = {"profile": e}
    e = check_keys(where, e, SENSING_FIELDS, CampaignError)
    name = e.get("profile", "ideal")
    if not isinstance(name, str):
      raise CampaignError(f"{where}.profile must be a name or a path, got {validators.show(name)}")
    try:
      prof = profiles.load(
        resolve(name, profiles.BUILTIN, "sensing profile", profiles.SensingError, base=base)
      )
      est = e.get("estimator", "none" if prof.ideal else "kf")
      est = validators.choice(f"{where}.estimator", est, estimators.ESTIMATORS, error=CampaignError)
      if est == "none" and not prof.ideal:
        raise CampaignError(
          f"{where}.estimator: profile {prof.name!r} measures, it does not give "
          f"the state; choose kf or complementary"
        )
      estimators.make(est, RobotParams(), prof)
    except CampaignError:
      raise
    except InputError as err:
      raise CampaignError(f"{where}: {err}") from None
    delay = validators.non_negative(
      f"{where}.delay", e.get("delay", 0.0), unit="seconds", error=CampaignError
    )
    out.append(SensingEntry(prof, est, delay))
  labels = [s.label for s in out]
  dup = next((n for n in labels if labels.count(n) > 1), None)
  if dup:
    raise CampaignError(f"sensing: {dup!r} appears twice")
  return tuple(out)


def _controllers(data: Mapping[str, Any]) -> tuple[ControllerEntry, ...]:
  from twsbr_mj.controllers import catalog

  entries = data.get("controller")
  if entries is None:
    raise CampaignError("missing [[controller]]: a campaign needs at least one controller")
  out = []
  for i, e in enumerate(_list("controller", entries)):
    where = f"controller[{i}]"
    if not isinstance(e, Mapping):
      raise CampaignError(f"{where} must be a table, got {validators.show(e)}")
    kind = validators.choice(f"{where}.kind", e.get("kind"), catalog.KINDS, error=CampaignError)
    key = e.get("key", kind)
    if not isinstance(key, str) or not key or not key.replace("_", "").isalnum():
      raise CampaignError(f"{where}.key must be a name of letters, digits and _, got {validators.show(key)}")
    label = e.get("label", key)
    if not isinstance(label, str):
      raise CampaignError(f"{where}.label must be a string, got {validators.show(label)}")
    options = {k: v for k, v in e.items() if k not in CONTROLLER_FIELDS}
    try:  # built once on the nominal robot: a bad option is refused now, and the
      # design is kept for the episodes of this process (catalog.build's cache)
      catalog.build(kind, RobotParams(), options, where=f"{where} ({key})", cache=True)
    except InputError as err:
      raise CampaignError(str(err)) from None
    out.append(ControllerEntry(key, kind, label, options))
  keys = [c.key for c in out]
  dup = next((k for k in keys if keys.count(k) > 1), None)
  if dup:
    raise CampaignError(f"controller: key {dup!r} appears twice")
  return tuple(out)


def _physics(table: Mapping[str, Any]) -> dict[str, Any]:
  """Every SimOptions field: ``table``'s (the ``[physics]`` keys) over the defaults, checked."""
  from twsbr_mj.robot.mjmodel import SimOptions

  fields = [f.name for f in dataclasses.fields(SimOptions)]
  table = check_keys("physics", table, fields, CampaignError)
  try:
    options = SimOptions(**table)
  except InputError as err:
    raise CampaignError(f"physics: {err}") from None
  return dataclasses.asdict(options)


def _check_timing(physics: Mapping[str, Any], controllers: Sequence[ControllerEntry]) -> None:
  """Each controller's period a whole number of physics steps (before any episode runs)."""
  from twsbr_mj.controllers import catalog
  from twsbr_mj.sim.runner import compute_n_steps

  for c in controllers:
    Ts = catalog.build(c.kind, RobotParams(), c.options, cache=True).Ts
    try:
      compute_n_steps(Ts, physics["timestep"])
    except InputError as err:
      raise CampaignError(f"physics.timestep with controller {c.key!r}: {err}") from None


def _table(where: str, value: Any) -> Mapping[str, Any]:
  """A TOML table whose keys are free (factor names)."""
  if not isinstance(value, Mapping):
    raise CampaignError(f"{where} must be a table, got {validators.show(value)}")
  return value


def _sweep(where: str, table: Any) -> dict[str, tuple[float, ...]]:
  out = {}
  for name, values in _table(where, table).items():
    parse_target(name)
    vals = _list(f"{where}.{name!r}", values)
    out[name] = tuple(
      validators.finite(f"{where}.{name!r}[{j}]", v, error=CampaignError) for j, v in enumerate(vals)
    )
    if len(set(out[name])) != len(out[name]):
      raise CampaignError(f"{where}.{name!r}: a value appears twice in {list(out[name])}")
  return out


def _check_factor_ranges(
  spec_factors: Mapping[str, Distribution], sweep: Mapping[str, Sequence[float]], scenarios: Sequence
) -> None:
  """Each factor's support against its target, and its extremes applied."""
  from twsbr_mj.campaign.factors import apply

  params = RobotParams()
  for sc in scenarios:
    for name in list(spec_factors) + [n for n in sweep if n not in spec_factors]:
      target = parse_target(name)
      where = f"factors.{name!r}" if name in spec_factors else f"sweep.{name!r}"
      nom = nominal(target, params, sc)
      if nom is None:
        raise CampaignError(
          f"{where}: scenario {sc.name!r} has no "
          f"{target.kind if target.kind != 'reference' else target.signal + ' reference'}"
          f" for {name} to change"
        )
      if name in spec_factors:
        dist = spec_factors[name]
        check_support(where, target, dist, nom)
        extremes = [v for v in dist.support(nom) if math.isfinite(v)]
      else:
        extremes = list(sweep[name])
        bound = target.lower_bound()
        for v in extremes:
          if bound is not None and (v <= bound[0] if bound[1] else v < bound[0]):
            raise CampaignError(
              f"{where}: {name} = {v:g} is invalid: it must be {'>' if bound[1] else '>='} {bound[0]:g}"
            )
      for v in extremes:
        try:
          apply({name: v}, params, sc)
        except InputError as err:
          raise CampaignError(f"{where}: {name} = {v:g} in scenario {sc.name!r} is invalid: {err}") from None


def from_dict(
  data: Mapping[str, Any], *, default_name: str = "campaign", smoke: bool = False, base: Path | None = None
) -> CampaignSpec:
  """A validated :class:`CampaignSpec` from the TOML schema (module docstring).

  ``smoke``: apply the ``[smoke]`` table (CI size). ``base``: the folder
  relative scenario and profile paths are resolved from.
  """
  base = Path(".") if base is None else base
  data = check_keys("campaign", data, TOP_FIELDS, CampaignError)
  name = data.get("name", default_name)
  if not isinstance(name, str) or not name:
    raise CampaignError(f"name must be a non-empty string, got {validators.show(name)}")
  desc = data.get("description", "")
  if not isinstance(desc, str):
    raise CampaignError(f"description must be a string, got {validators.show(desc)}")
  samples = validators.positive_int("samples", data.get("samples", 1), error=CampaignError)
  seed = validators.positive_int("seed", data.get("seed", 0), minimum=0, error=CampaignError)
  if seed >= 2**63:
    raise CampaignError(f"seed must be below 2**63, got {seed}")
  plant = validators.choice("plant", data.get("plant", "mujoco"), PLANTS, error=CampaignError)
  batch = data.get("batch")
  if batch is not None:
    batch = validators.positive_int("batch", batch, error=CampaignError)
  factors = {
    n: parse_distribution(f"factors.{n!r}", d) for n, d in _table("factors", data.get("factors", {})).items()
  }
  for n in factors:
    parse_target(n)
  sweep = _sweep("sweep", data.get("sweep", {}))
  both = [n for n in sweep if n in factors]
  if both:
    raise CampaignError(f"factor {both[0]!r} is both sampled ([factors]) and swept ([sweep])")
  smoke_table = check_keys("smoke", data.get("smoke", {}), SMOKE_FIELDS, CampaignError)
  if smoke:
    if "samples" in smoke_table:
      samples = validators.positive_int("smoke.samples", smoke_table["samples"], error=CampaignError)
    if "sweep" in smoke_table:
      changed = _sweep("smoke.sweep", smoke_table["sweep"])
      unknown = [n for n in changed if n not in sweep]
      if unknown:
        raise CampaignError(f"smoke.sweep: {unknown[0]!r} is not swept in [sweep]")
      sweep.update(changed)
  scen = _scenarios(data, base)
  _check_factor_ranges(factors, sweep, scen)
  physics = _physics(_table("physics", data.get("physics", {})))
  controllers = _controllers(data)
  _check_timing(physics, controllers)
  spec = CampaignSpec(
    name=name,
    description=desc,
    samples=samples,
    seed=seed,
    plant=plant,
    scenarios=scen,
    sensing=_sensing(data, base),
    controllers=controllers,
    factors=factors,
    sweep=sweep,
    batch=batch,
    smoke=smoke,
    physics=physics,
  )
  if spec.n_episodes > MAX_EPISODES:
    raise CampaignError(
      f"the campaign has {spec.n_episodes} episodes (samples {samples} x "
      f"{len(spec.cells)} cells x {len(spec.controllers)} controllers); the "
      f"limit is {MAX_EPISODES}"
    )
  return spec


def load(name_or_path: str | Path, *, smoke: bool = False) -> CampaignSpec:
  """A built-in campaign by name (:data:`BUILTIN`, any case: ``PUSH`` is
  ``push``) or a campaign TOML file (:func:`twsbr_mj.core.toml.resolve`)."""
  found = resolve(name_or_path, BUILTIN, "campaign", CampaignError)
  if isinstance(found, str):
    path = BUILTIN_DIR / f"{found}.toml"
    label = f"built-in campaign {found!r}"
  else:
    path, label = found, f"campaign file {str(name_or_path)!r}"
  data = read_toml(path, label, CampaignError)
  try:
    return from_dict(data, default_name=path.stem, smoke=smoke, base=path.parent)
  except CampaignError as e:
    raise CampaignError(e if isinstance(found, str) else f"{label}: {e}") from None


def from_identity(identity: Mapping[str, Any]) -> CampaignSpec:
  """The spec an output folder's ``campaign.json`` identity describes
  (replay, resume): scenarios, profiles and controllers as recorded. An
  identity of another spec version is refused (CampaignError)."""
  if identity.get("version") != SPEC_VERSION:
    raise CampaignError(
      f"the campaign was written at spec version {identity.get('version')!r}; this version reads "
      f"{SPEC_VERSION} (version 2 records the physics settings: CHANGELOG.md), so its episodes "
      f"cannot be rebuilt; rerun the spec into another --out"
    )
  data: dict[str, Any] = {
    "name": identity["name"],
    "description": identity["description"],
    "samples": identity["samples"],
    "seed": identity["seed"],
    "plant": identity["plant"],
    "scenario": [_scenario_table(s) for s in identity["scenarios"]],
    "controller": [
      {"key": c["key"], "kind": c["kind"], "label": c["label"], **c["options"]}
      for c in identity["controllers"]
    ],
    "factors": identity["factors"],
    "sweep": identity["sweep"],
    "physics": identity["physics"],
  }
  spec = from_dict(data, default_name=identity["name"])
  from twsbr_mj.sensing import profile as profiles

  sensing = tuple(
    SensingEntry(profiles.from_dict(s["profile"]), s["estimator"], float(s["delay"]))
    for s in identity["sensing"]
  )
  return dataclasses.replace(spec, sensing=sensing, smoke=bool(identity["smoke"]))


def _scenario_table(d: Mapping[str, Any]) -> dict[str, Any]:
  return {
    "name": d["name"],
    "description": d["description"],
    "duration": d["duration"],
    "initial": d["initial"],
    "reference": d["reference"],
    "disturbance": d["disturbance"],
  }
