"""Scenarios as data: duration, initial state, references and disturbances.

A scenario is a :class:`Scenario`; built-ins are in :data:`BUILTIN`, and a
TOML file with the same schema loads with :func:`load` (validated, errors name
the field). Schema (all SI; angles in rad)::

    name = "my_pulse"
    description = "free text"
    duration = 12.0                 # s

    [initial]                       # any subset of the state, default 0
    psi = 0.05                      # theta, psi, dtheta, dpsi, phi, dphi

    [[reference]]
    signal = "position"             # "theta" (rad), "position" (m), "phi" (rad)
    shape = "pulse"                 # "step", "pulse" or "constant"
    amplitude = 0.2
    start = 1.0                     # s (step, pulse)
    width = 4.0                     # s (pulse only)

    [[disturbance]]
    kind = "push"                   # horizontal force at the body's COM
    force = [1.0, 0.0]              # N, world x and y
    start = 2.0
    duration = 0.1

    [[disturbance]]
    kind = "voltage"                # offset added to the motor voltages
    offset = [0.3, 0.0]             # V on [left, right]
    start = 0.0
    duration = 1e9

References add up per signal; position references are converted to wheel
angle (theta = position / R). The pitch reference is always 0.

Disturbances act on whole physics steps, and each step gets the step-average
of the disturbance (:meth:`Scenario.push_force` and
:meth:`Scenario.voltage_offset` with ``dt``): a push's force over a step is
its force times the fraction of the step it covers, so the impulse it gives
is force x duration exactly, for any start and duration, even one shorter
than a physics step (a 1 N push of 0.1 ms is 1 N x 0.2 of one 0.5 ms step,
not 1 N over the whole step). A voltage offset is averaged the same way (the
motor torque is affine in the voltage, so its impulse is exact too, until the
supply limit clips it).

The initial pitch must be inside the fall limit, ``|psi| <`` :data:`DEFAULT_PSI_LIMIT`
(1 rad): beyond it the runner counts the robot as fallen
(:func:`twsbr_mj.sim.runner.run`'s default ``psi_limit``). Initial angles and
reference amplitudes are at most :data:`LIMIT` (1e6 rad or m), initial rates
at most :data:`RATE_LIMIT` (:meth:`Scenario.check_limits`, which the runner
calls); a disturbance takes only its own kind's value field.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
  import numpy as np

from twsbr_mj.core import validators
from twsbr_mj.core.conventions import STATE_NAMES

# NumPy is imported inside the methods that compute: listing and validating
# scenarios (`twsbr scenarios`, `twsbr --help`) starts without it.
from twsbr_mj.core.errors import InputError
from twsbr_mj.core.toml import check_keys, read_toml, resolve

# |psi| [rad] beyond which the robot counts as fallen: the runner's default
# limit (twsbr_mj.sim.runner.run) and the bound of a scenario's initial pitch.
DEFAULT_PSI_LIMIT = 1.0


class ScenarioError(InputError):
  """A scenario is invalid; the message names the field and the value."""


SIGNALS = ("theta", "position", "phi")
SHAPES = ("step", "pulse", "constant")
DISTURBANCES = ("push", "voltage")
# the field holding each kind of disturbance's value (no other kind takes it)
VALUE_FIELD = {"push": "force", "voltage": "offset"}
UNITS = {"theta": "rad", "position": "m", "phi": "rad"}
STATE_UNITS = ("rad", "rad", "rad/s", "rad/s", "rad", "rad/s")

# |initial angle| (theta, phi) and |reference amplitude| at most LIMIT (rad
# or m): an angle or position this large is still resolved to ulp(1e6) ~ 1e-10,
# far below an encoder count (0.017 rad); beyond it the float's resolution
# swallows the robot's motion (at 1e300 rad a wheel's turn is lost entirely:
# silently wrong output), and the gains times the reference, the sum of
# references and position / R approach the float maximum (1e308: overflow).
# 1e6 rad is 160,000 wheel turns, 1e6 m a thousand km: nothing meaningful is
# refused.
LIMIT = 1e6
# |initial rate| (dtheta, dpsi, dphi) at most RATE_LIMIT [rad/s]: an absurd
# start is a legitimate way to make a run diverge (it reports DIVERGED, and
# tests/sim/test_plants.py starts at dpsi = 1e300), but the state map adds
# the three rates (twsbr_mj.robot.mjmodel) and 1e308 overflowed there; 1e300
# keeps every such sum 8 orders of magnitude below the float maximum.
RATE_LIMIT = 1e300
STATE_LIMITS = (LIMIT, None, RATE_LIMIT, RATE_LIMIT, LIMIT, RATE_LIMIT)  # psi: the fall limit


def _number(
  where: str, value: Any, *, positive: bool = False, non_negative: bool = False, unit: str = ""
) -> float:
  if positive:
    return validators.positive(where, value, unit=unit, error=ScenarioError)
  if non_negative:
    return validators.non_negative(where, value, unit=unit, error=ScenarioError)
  return validators.finite(where, value, error=ScenarioError)


def _bounded(where: str, value: float, unit: str, limit: float = LIMIT) -> float:
  """A number with |value| <= limit (see LIMIT), checked after its type and finiteness."""
  return validators.in_range(where, value, -limit, limit, unit=unit, error=ScenarioError)


def _vector(where: str, value: Any, n: int) -> tuple[float, ...]:
  if not isinstance(value, (list, tuple)) or len(value) != n:
    raise ScenarioError(f"{where} must be a list of {n} numbers, got {value!r}")
  return tuple(_number(f"{where}[{i}]", v) for i, v in enumerate(value))


@dataclasses.dataclass(frozen=True)
class Reference:
  """One reference signal: a step, a pulse or a constant on one channel."""

  signal: str
  shape: str
  amplitude: float
  start: float = 0.0
  width: float = 0.0

  def __post_init__(self):
    if self.signal not in SIGNALS:
      raise ScenarioError(f"reference.signal must be one of {', '.join(SIGNALS)}; got {self.signal!r}")
    if self.shape not in SHAPES:
      raise ScenarioError(f"reference.shape must be one of {', '.join(SHAPES)}; got {self.shape!r}")
    _number("reference.amplitude", self.amplitude)
    _number("reference.start", self.start, non_negative=True, unit="seconds")
    _number("reference.width", self.width, non_negative=True, unit="seconds")
    if self.shape == "pulse" and self.width <= 0:
      raise ScenarioError(f"reference.width must be positive for a pulse, got {self.width!r}")

  def __call__(self, t: np.ndarray) -> np.ndarray:

    import numpy as np

    if self.shape == "constant":
      return np.full_like(t, self.amplitude)
    on = t >= self.start - 1e-9  # tolerate floating-point k*Ts
    if self.shape == "pulse":
      on &= t < self.start + self.width - 1e-9
    return np.where(on, self.amplitude, 0.0)


@dataclasses.dataclass(frozen=True)
class Disturbance:
  """A push (horizontal force at the body COM, N) or a motor-voltage offset (V)."""

  kind: str
  value: tuple[float, float]
  start: float
  duration: float

  def __post_init__(self):
    if self.kind not in DISTURBANCES:
      raise ScenarioError(f"disturbance.kind must be one of {', '.join(DISTURBANCES)}; got {self.kind!r}")
    _vector(f"disturbance.{VALUE_FIELD[self.kind]}", list(self.value), 2)
    _number("disturbance.start", self.start, non_negative=True, unit="seconds")
    _number("disturbance.duration", self.duration, positive=True, unit="seconds")

  def active(self, t: np.ndarray) -> np.ndarray:
    """True at the instants ``t`` where the disturbance acts."""

    return (t >= self.start - 1e-12) & (t < self.start + self.duration - 1e-12)

  def coverage(self, t: np.ndarray, dt: float) -> np.ndarray:
    """The fraction of each step [t, t + dt) that the disturbance covers, in [0, 1].

    Fractions within 1e-9 of 0 or 1 are snapped there: a start or end at a
    step boundary computed in floating point (k*dt) covers the step wholly or
    not at all, as :meth:`active` says.
    """

    import numpy as np

    t = np.asarray(t, dtype=float)
    end = self.start + self.duration
    # the covered time clipped to [0, dt] before dividing: a start far beyond
    # the step (1e308 s) would overflow the quotient
    f = np.clip(np.minimum(t + dt, end) - np.maximum(t, self.start), 0.0, dt) / dt
    f[f < 1e-9] = 0.0
    f[f > 1.0 - 1e-9] = 1.0
    return f


@dataclasses.dataclass(frozen=True)
class Scenario:
  name: str
  duration: float
  initial: tuple[float, ...] = (0.0,) * 6
  references: tuple[Reference, ...] = ()
  disturbances: tuple[Disturbance, ...] = ()
  description: str = ""

  def __post_init__(self):
    if not isinstance(self.name, str) or not self.name:
      raise ScenarioError(f"scenario name must be a non-empty string, got {self.name!r}")
    _number("duration", self.duration, positive=True, unit="seconds")
    if len(self.initial) != 6:
      raise ScenarioError(f"initial must have 6 entries {STATE_NAMES}, got {self.initial!r}")
    for name, v in zip(STATE_NAMES, self.initial):
      _number(f"initial.{name}", v)
    if abs(self.initial[1]) >= DEFAULT_PSI_LIMIT:
      raise ScenarioError(
        f"initial.psi must be inside the fall limit, |psi| < {DEFAULT_PSI_LIMIT:g} rad (beyond "
        f"it the robot counts as fallen), got {self.initial[1]!r}"
      )

  def check_limits(self) -> None:
    """Refuse (ScenarioError) an initial value or a reference amplitude beyond
    LIMIT / RATE_LIMIT, naming it. The runner calls it last, once everything
    that is wrong outright (a type, a duration, the run's size) is refused:
    a value of the right type that is only too large comes after."""
    for name, v, unit, limit in zip(STATE_NAMES, self.initial, STATE_UNITS, STATE_LIMITS):
      if limit is not None:
        _bounded(f"initial.{name}", v, unit, limit)
    for i, r in enumerate(self.references):
      _bounded(f"reference[{i}].amplitude", r.amplitude, UNITS[r.signal])

  @property
  def x0(self) -> np.ndarray:
    import numpy as np

    return np.array(self.initial, dtype=float)

  def reference(self, t, wheel_radius: float) -> np.ndarray:
    """Output reference y_r = [theta, psi, phi] at times ``t`` (N,) -> (N, 3)."""

    import numpy as np

    t = np.atleast_1d(np.asarray(t, dtype=float))
    y = np.zeros((t.size, 3))
    for r in self.references:
      if r.signal == "theta":
        y[:, 0] += r(t)
      elif r.signal == "position":
        y[:, 0] += r(t) / wheel_radius
      else:
        y[:, 2] += r(t)
    return y

  def push_force(self, t: np.ndarray, dt: float | None = None) -> np.ndarray:
    """World-frame force on the body COM (N,) -> (N, 3) [N].

    With ``dt``, entry i is the average force over the physics step
    [t_i, t_i + dt), what a simulator holding it over that step must apply
    to give each push its exact impulse (module docstring); without, the
    force at the instants ``t``.
    """

    import numpy as np

    total = self._disturbance_sum("push", t, dt)
    return np.hstack([total, np.zeros((total.shape[0], 1))])

  def voltage_offset(self, t: np.ndarray, dt: float | None = None) -> np.ndarray:
    """Offset added to the applied motor voltages (N,) -> (N, 2) [V]: with
    ``dt`` its average over each step [t_i, t_i + dt), else at the instants ``t``."""

    return self._disturbance_sum("voltage", t, dt)

  def _disturbance_sum(self, kind: str, t, dt: float | None = None) -> np.ndarray:
    """Sum of the disturbances of one kind, (N,) -> (N, 2): sampled at ``t``,
    or averaged over the steps [t, t + dt)."""

    import numpy as np

    t = np.atleast_1d(np.asarray(t, dtype=float))
    if dt is not None:
      dt = validators.seconds("physics step dt", dt, error=ScenarioError)
    total = np.zeros((t.size, 2))
    for d in self.disturbances:
      if d.kind == kind:
        weight = d.active(t) if dt is None else d.coverage(t, dt)
        total += np.outer(weight, d.value)
    return total

  def with_changes(self, **changes) -> Scenario:
    return dataclasses.replace(self, **changes)

  def as_dict(self) -> dict:
    """The TOML schema as a plain dict (for logs and JSON output)."""
    out: dict[str, Any] = {
      "name": self.name,
      "description": self.description,
      "duration": self.duration,
      "initial": dict(zip(STATE_NAMES, self.initial)),
    }
    out["reference"] = [dataclasses.asdict(r) for r in self.references]
    out["disturbance"] = [
      {
        "kind": d.kind,
        VALUE_FIELD[d.kind]: list(d.value),
        "start": d.start,
        "duration": d.duration,
      }
      for d in self.disturbances
    ]
    return out


def _array_of_tables(data: Mapping[str, Any], key: str) -> list | tuple:
  value = data.get(key, [])
  if not isinstance(value, (list, tuple)):
    raise ScenarioError(f"{key} must be an array of tables ([[{key}]]), got {value!r}")
  return value


def _indexed(e: ScenarioError, table: str, i: int) -> ScenarioError:
  """``e`` naming the entry ``table[i]`` once: a message about ``table.FIELD``
  (from the dataclass) becomes ``table[i].FIELD``; one already naming
  ``table[i]`` is kept; any other gets the prefix ``table[i]: ``."""
  msg, at = str(e), f"{table}[{i}]"
  if msg.startswith(f"{table}."):
    return ScenarioError(at + msg[len(table) :])
  if msg.startswith(at):
    return e
  return ScenarioError(f"{at}: {msg}")


def from_dict(data: Mapping[str, Any], *, default_name: str = "scenario") -> Scenario:
  """Build and validate a scenario from the TOML schema (module docstring)."""
  check_keys(
    "scenario",
    data,
    ("name", "description", "duration", "initial", "reference", "disturbance"),
    ScenarioError,
  )
  if "duration" not in data:
    raise ScenarioError("scenario: missing field 'duration'")
  initial = data.get("initial", {})
  check_keys("initial", initial, STATE_NAMES, ScenarioError)
  x0 = tuple(_number(f"initial.{n}", initial.get(n, 0.0)) for n in STATE_NAMES)
  refs = []
  for i, r in enumerate(_array_of_tables(data, "reference")):
    check_keys(f"reference[{i}]", r, ("signal", "shape", "amplitude", "start", "width"), ScenarioError)
    for key in ("signal", "shape", "amplitude"):
      if key not in r:
        raise ScenarioError(f"reference[{i}]: missing field {key!r}")
    try:
      refs.append(
        Reference(
          signal=r["signal"],
          shape=r["shape"],
          amplitude=_number(f"reference[{i}].amplitude", r["amplitude"]),
          start=_number(f"reference[{i}].start", r.get("start", 0.0)),
          width=_number(f"reference[{i}].width", r.get("width", 0.0)),
        )
      )
    except ScenarioError as e:
      raise _indexed(e, "reference", i) from None
  dists = []
  for i, d in enumerate(_array_of_tables(data, "disturbance")):
    check_keys(f"disturbance[{i}]", d, ("kind", "force", "offset", "start", "duration"), ScenarioError)
    kind = d.get("kind", "push")
    if kind not in DISTURBANCES:  # before looking for its value field, which depends on it
      raise ScenarioError(f"disturbance[{i}].kind must be one of {', '.join(DISTURBANCES)}; got {kind!r}")
    key = VALUE_FIELD[kind]
    for other_kind, other in VALUE_FIELD.items():
      if other != key and other in d:  # it would be ignored: say so
        raise ScenarioError(
          f"disturbance[{i}]: field {other!r} does not belong to kind {kind!r} (a {kind!r} "
          f"disturbance takes {key!r}; {other!r} belongs to kind {other_kind!r})"
        )
    if key not in d:
      raise ScenarioError(f"disturbance[{i}]: missing field {key!r}")
    try:
      dists.append(
        Disturbance(
          kind=kind,
          value=_vector(f"disturbance[{i}].{key}", d[key], 2),
          start=_number(f"disturbance[{i}].start", d.get("start", 0.0)),
          duration=_number(f"disturbance[{i}].duration", d.get("duration", 0.0)),
        )
      )
    except ScenarioError as e:
      raise _indexed(e, "disturbance", i) from None
  desc = data.get("description", "")
  if not isinstance(desc, str):
    raise ScenarioError(f"description must be a string, got {desc!r}")
  return Scenario(
    name=data.get("name", default_name),
    duration=_number("duration", data["duration"]),
    initial=x0,
    references=tuple(refs),
    disturbances=tuple(dists),
    description=desc,
  )


def load(name_or_path: str | Path) -> Scenario:
  """A built-in scenario by name (any case: ``TILT`` is ``tilt``), or a scenario
  TOML file by path (:func:`twsbr_mj.core.toml.resolve`)."""
  found = resolve(name_or_path, BUILTIN, "scenario", ScenarioError)
  if isinstance(found, str):
    return BUILTIN[found]
  data = read_toml(found, f"scenario file {str(name_or_path)!r}", ScenarioError)
  return from_dict(data, default_name=found.stem)


# --- built-in scenarios ------------------------------------------------------


def _pulse(signal: str, amplitude: float, start: float, width: float) -> Reference:
  return Reference(signal=signal, shape="pulse", amplitude=amplitude, start=start, width=width)


def paper_scenario(name: str, *, position: float, yaw: float, description: str = "") -> Scenario:
  """The paper-style reference: a position pulse (1-9 s) and a yaw pulse (2-10 s), 15 s.

  position [m], yaw [rad]; the pitch reference is 0.
  """
  refs = [_pulse("position", position, 1.0, 8.0)]
  if yaw:
    refs.append(_pulse("phi", yaw, 2.0, 8.0))
  return Scenario(name=name, duration=15.0, references=tuple(refs), description=description)


BUILTIN: dict[str, Scenario] = {
  s.name: s
  for s in (
    Scenario(
      name="tilt",
      duration=5.0,
      initial=(0.0, 0.1, 0.0, 0.0, 0.0, 0.0),
      description="recover from an initial tilt psi0 = 0.1 rad, references at 0",
    ),
    Scenario(name="balance", duration=20.0, description="stand still at upright for 20 s (speed benchmarks)"),
    Scenario(
      name="pulse",
      duration=16.0,
      references=(_pulse("position", 0.1, 1.0, 6.0), _pulse("phi", 0.5, 8.0, 6.0)),
      description="paper-style: a 0.1 m position pulse (1-7 s), then a 0.5 rad yaw pulse (8-14 s)",
    ),
    Scenario(
      name="push",
      duration=6.0,
      disturbances=(Disturbance(kind="push", value=(1.0, 0.0), start=1.0, duration=0.1),),
      description="a 1 N forward push on the body for 0.1 s at t = 1 s",
    ),
    Scenario(
      name="turn",
      duration=10.0,
      references=(Reference(signal="phi", shape="step", amplitude=3.0, start=1.0),),
      description="turn on the spot by 3 rad at t = 1 s",
    ),
    # the seed paper's two cases (twsbr bench paper, the campaigns)
    paper_scenario(
      "paper_case1",
      position=0.1,
      yaw=0.5,
      description="paper case 1: 0.1 m position pulse 1-9 s, 0.5 rad yaw pulse 2-10 s",
    ),
    paper_scenario(
      "paper_case2",
      position=0.5,
      yaw=3.0,
      description="paper case 2: 0.5 m position pulse 1-9 s, 3 rad yaw pulse 2-10 s",
    ),
  )
}
