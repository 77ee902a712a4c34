"""Physical parameters of the robot: the one source of truth.

Both the analytic model (:mod:`twsbr_mj.robot.analytic`) and the MuJoCo model
(:mod:`twsbr_mj.robot.mjmodel`) are built from a :class:`RobotParams`. Defaults are
the NXTway-GS values of Yamamoto, "NXTway-GS Model-Based Design" (2008), the
robot family the seed paper models. Derived quantities (inertias, the motor
constants alpha and beta) are properties, never stored twice.

Every field is in SI units; the unit is given in the field's metadata and in
the README's parameter table.

Validation happens once, on construction: every field must be a finite
number, positive (the frictions may be 0), and every derived quantity the
models compute from the fields (:data:`DERIVED`) must come out a finite
positive number: ``RobotParams(D=1e300)`` is refused because J_phi = M (W^2 +
D^2)/12 overflows, naming the quantity and the fields it comes from. What only
a model can tell (MuJoCo's compile, the wheels' resting height, a controller
design) is checked where that model is built, and its errors name the fields
that differ from the defaults (:func:`describe_changes`).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from twsbr_mj.core import validators
from twsbr_mj.core.errors import InputError
from twsbr_mj.core.toml import check_keys, read_toml


class ParameterError(InputError):
  """A parameter set is invalid; the message names the field and the value."""


def _field(default: float, unit: str, doc: str, *, allow_zero: bool = False):
  return dataclasses.field(default=default, metadata={"unit": unit, "doc": doc, "allow_zero": allow_zero})


@dataclasses.dataclass(frozen=True)
class RobotParams:
  """NXTway-GS class two-wheeled robot. All values SI.

  Body: a slender block of width ``W`` (the wheel track, along the axle),
  depth ``D`` and height ``H`` whose centre of mass sits ``L = H/2`` above the
  axle. Wheels: uniform disks of mass ``m`` and radius ``R``. Motors: DC
  motors between body and wheels, Yamamoto's model
  ``tau = n*K_t/R_m*(v - n*K_b*omega) - f_m*omega`` with ``omega`` the wheel's
  rate relative to the body.

  Raises :class:`ParameterError` for a field that is not a finite positive
  number (non-negative for the frictions) and for a set whose derived
  quantities (:data:`DERIVED`) overflow or underflow to 0.
  """

  g: float = _field(9.81, "m/s^2", "gravitational acceleration")
  m: float = _field(0.03, "kg", "mass of one wheel")
  R: float = _field(0.04, "m", "wheel radius")
  M: float = _field(0.6, "kg", "body mass")
  W: float = _field(0.14, "m", "body width = wheel track (axle length between wheel centres)")
  D: float = _field(0.04, "m", "body depth")
  H: float = _field(0.144, "m", "body height")
  J_m: float = _field(1e-5, "kg*m^2", "motor rotor inertia")
  R_m: float = _field(6.69, "ohm", "motor winding resistance")
  K_b: float = _field(0.468, "V*s/rad", "motor back-EMF constant")
  K_t: float = _field(0.317, "N*m/A", "motor torque constant")
  n: float = _field(1.0, "-", "gear ratio")
  f_m: float = _field(0.0022, "N*m*s/rad", "viscous friction between body and motor", allow_zero=True)
  f_w: float = _field(0.0, "N*m*s/rad", "viscous friction between wheel and floor", allow_zero=True)
  v_supply: float = _field(8.0, "V", "supply voltage: the largest |v| a motor driver can apply")

  def __post_init__(self):
    for f in dataclasses.fields(self):
      check = validators.non_negative if f.metadata["allow_zero"] else validators.positive
      unit = f.metadata["unit"]
      value = check(
        f"parameter {f.name!r}", getattr(self, f.name), unit="" if unit == "-" else unit, error=ParameterError
      )
      object.__setattr__(self, f.name, value)
    _check_derived(self)

  # --- derived quantities (Yamamoto's definitions) -------------------------
  @property
  def L(self) -> float:
    """Distance from the axle to the body's centre of mass [m]."""
    return self.H / 2

  @property
  def J_w(self) -> float:
    """Wheel inertia about the axle, uniform disk [kg m^2]."""
    return self.m * self.R**2 / 2

  @property
  def J_wd(self) -> float:
    """Wheel inertia about a diameter, uniform disk [kg m^2].

    Yamamoto omits it; MuJoCo cannot (principal inertias must satisfy the
    triangle inequality), so both models carry it.
    """
    return self.m * self.R**2 / 4

  @property
  def J_psi(self) -> float:
    """Body pitch inertia about its centre of mass [kg m^2]."""
    return self.M * self.L**2 / 3

  @property
  def J_phi(self) -> float:
    """Body yaw inertia about its centre of mass [kg m^2]."""
    return self.M * (self.W**2 + self.D**2) / 12

  @property
  def J_roll(self) -> float:
    """Body roll inertia about its centre of mass (block W x H) [kg m^2].

    Absent from Yamamoto's model; it enters the yaw inertia once the body
    pitches (J_phi cos^2 psi + J_roll sin^2 psi).
    """
    return self.M * (self.W**2 + self.H**2) / 12

  @property
  def alpha(self) -> float:
    """Motor torque per volt at the wheel, n K_t / R_m [N m / V]."""
    return self.n * self.K_t / self.R_m

  @property
  def beta(self) -> float:
    """Motor damping at the wheel, n^2 K_t K_b / R_m + f_m [N m s / rad]."""
    return self.n**2 * self.K_t * self.K_b / self.R_m + self.f_m

  # --- construction ---------------------------------------------------------
  def replace(self, **changes: Any) -> RobotParams:
    """A copy with some fields changed; unknown names raise ParameterError."""
    _check_names(changes)
    return dataclasses.replace(self, **changes)

  @classmethod
  def from_mapping(cls, values: Mapping[str, Any], *, base: RobotParams | None = None) -> RobotParams:
    """Parameters from a mapping, each key overriding ``base`` (defaults)."""
    return (base or cls()).replace(**dict(values))

  @classmethod
  def from_toml(cls, path: str | Path, *, base: RobotParams | None = None) -> RobotParams:
    """Parameters from a TOML file: top-level keys, or one ``[robot]`` table.

    With a ``[robot]`` table nothing else may be in the file: a key beside it
    (``M = -5`` above ``[robot]``, a typo such as ``foo = 1``, another table)
    is refused, naming the key, rather than silently ignored.
    """
    path = Path(path)
    label = f"parameter file {str(path)!r}"
    data = read_toml(path, label, ParameterError)
    table = ""
    if "robot" in data:
      others = [k for k in data if k != "robot"]
      if others:
        raise ParameterError(
          f"{label}: key {others[0]!r} is outside the [robot] table; with a [robot] table "
          f"every parameter goes inside it and nothing else may be in the file"
        )
      data, table = data["robot"], "robot."
      if not isinstance(data, dict):
        raise ParameterError(f"{label}: [robot] must be a table, got {validators.show(data)}")
    for key, value in data.items():
      if isinstance(value, dict):
        # a bare key as TOML writes it, any other with repr: one line whatever it holds
        shown = key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else validators.show(key)
        raise ParameterError(
          f"{label}: unknown table [{table}{shown}]; the parameters are "
          f"top-level keys or the keys of one [robot] table"
        )
    try:
      return cls.from_mapping(data, base=base)
    except ParameterError as e:
      raise ParameterError(f"{label}: {e}") from None

  def as_dict(self) -> dict[str, float]:
    return dataclasses.asdict(self)

  def changes(self, base: RobotParams | None = None) -> dict[str, float]:
    """The fields whose value differs from ``base`` (default: the defaults), in field order."""
    base = base if base is not None else RobotParams()
    return {
      f.name: getattr(self, f.name)
      for f in dataclasses.fields(self)
      if getattr(self, f.name) != getattr(base, f.name)
    }

  @classmethod
  def field_table(cls) -> list[tuple[str, Any, str, str]]:
    """(name, default, unit, description) for every field, for docs and CLI."""
    return [(f.name, f.default, f.metadata["unit"], f.metadata["doc"]) for f in dataclasses.fields(cls)]


_UNITS = {f.name: f.metadata["unit"] for f in dataclasses.fields(RobotParams)}


def format_value(value: float, unit: str = "") -> str:
  """``1e+300 kg``: a value as the one-line messages show it (6 significant digits)."""
  text = f"{value:.6g}"
  return f"{text} {unit}" if unit and unit != "-" else text


def format_fields(names, p: RobotParams) -> str:
  """``'M' = 1e+300 kg, 'g' = 9.81 m/s^2`` for the fields ``names`` of ``p``."""
  return ", ".join(f"{n!r} = {format_value(getattr(p, n), _UNITS[n])}" for n in names)


def name_fields(names, p: RobotParams) -> str:
  """``parameter 'M' = 1e+300 kg`` or ``parameters 'D' = 1 m, 'H' = 0.144 m``."""
  names = list(names)
  return f"parameter{'s' if len(names) > 1 else ''} {format_fields(names, p)}"


def describe_changes(p: RobotParams, extra: Mapping[str, str] | None = None) -> str:
  """What makes ``p`` (and ``extra``, e.g. ``{"timestep": "0.05 s"}``) differ
  from the defaults, for an error message: ``parameter 'M' = 1e+300 kg``,
  ``parameters 'M' = 1e+04 kg, 'H' = 1 m; timestep = 0.05 s`` or
  ``the default parameters``."""
  changed = list(p.changes())
  parts = []
  if changed:
    parts.append(name_fields(changed, p))
  parts += [f"{k} = {v}" for k, v in (extra or {}).items()]
  if not parts:
    return "the default parameters"
  if not changed:
    parts.insert(0, "the default parameters")
    return parts[0] + " with " + "; ".join(parts[1:])
  return "; ".join(parts)


# --- derived quantities ------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Derived:
  """A quantity the models compute from the fields: it must be finite and > 0."""

  name: str
  formula: str
  unit: str
  fields: tuple[str, ...]
  value: Callable[[RobotParams], float]


def _rotor(p: RobotParams) -> float:
  return p.n**2 * p.J_m


# Every product of fields that the analytic model, the MuJoCo model or the
# motor computes (mass matrix at upright and lying flat, gravity torque,
# motor gain and damping, the rolling relation's W/2R): if these are finite,
# the models' arithmetic cannot overflow before the dynamics themselves do.
DERIVED: tuple[Derived, ...] = (
  Derived("L", "H/2", "m", ("H",), lambda p: p.L),
  Derived("J_w", "m R^2/2", "kg*m^2", ("m", "R"), lambda p: p.J_w),
  Derived("J_wd", "m R^2/4", "kg*m^2", ("m", "R"), lambda p: p.J_wd),
  Derived("J_psi", "M L^2/3", "kg*m^2", ("M", "H"), lambda p: p.J_psi),
  Derived("J_phi", "M (W^2 + D^2)/12", "kg*m^2", ("M", "W", "D"), lambda p: p.J_phi),
  Derived("J_roll", "M (W^2 + H^2)/12", "kg*m^2", ("M", "W", "H"), lambda p: p.J_roll),
  Derived("alpha", "n K_t/R_m", "N*m/V", ("n", "K_t", "R_m"), lambda p: p.alpha),
  Derived("beta", "n^2 K_t K_b/R_m + f_m", "N*m*s/rad", ("n", "K_t", "K_b", "R_m", "f_m"), lambda p: p.beta),
  Derived("rotor inertia", "n^2 J_m", "kg*m^2", ("n", "J_m"), _rotor),
  Derived("weight", "(M + 2 m) g", "N", ("M", "m", "g"), lambda p: (p.M + 2 * p.m) * p.g),
  Derived("gravity torque", "M g L", "N*m", ("M", "g", "H"), lambda p: p.M * p.g * p.L),
  Derived(
    "forward inertia",
    "(2 m + M) R^2 + 2 J_w + 2 n^2 J_m",
    "kg*m^2",
    ("m", "M", "R", "n", "J_m"),
    lambda p: (2 * p.m + p.M) * p.R**2 + 2 * p.J_w + 2 * _rotor(p),
  ),
  Derived(
    "pitch inertia",
    "M L^2 + J_psi + 2 n^2 J_m",
    "kg*m^2",
    ("M", "H", "n", "J_m"),
    lambda p: p.M * p.L**2 + p.J_psi + 2 * _rotor(p),
  ),
  Derived("pitch-forward coupling", "M L R", "kg*m^2", ("M", "H", "R"), lambda p: p.M * p.L * p.R),
  Derived(
    "yaw inertia",
    "m W^2/2 + 2 J_wd + W^2/(2 R^2) (J_w + n^2 J_m) + M L^2 + J_roll + J_phi",
    "kg*m^2",
    ("m", "W", "R", "n", "J_m", "M", "H", "D"),
    lambda p: (
      0.5 * p.m * p.W**2
      + 2 * p.J_wd
      + p.W**2 / (2 * p.R**2) * (p.J_w + _rotor(p))
      + p.M * p.L**2
      + p.J_roll
      + p.J_phi
    ),
  ),
  Derived(
    "sagittal mass-matrix determinant",
    "forward inertia x pitch inertia - (M L R - 2 n^2 J_m)^2",
    "kg^2*m^4",
    ("m", "R", "M", "H", "n", "J_m"),
    lambda p: sagittal_det(p),
  ),
  Derived(
    "yaw damping",
    "W^2/(2 R^2) (beta + f_w)",
    "N*m*s/rad",
    ("W", "R", "n", "K_t", "K_b", "R_m", "f_m", "f_w"),
    lambda p: p.W**2 / (2 * p.R**2) * (p.beta + p.f_w),
  ),
  Derived("track to wheel ratio", "W/(2 R)", "-", ("W", "R"), lambda p: p.W / (2 * p.R)),
)

# The quantities that must also be > 0: the analytic model divides by them.
# The others need only be finite (an inertia or a gain that underflows to 0
# is a robot that cannot move or cannot be driven: a result, or MuJoCo's
# refusal of bodies lighter than mjMINVAL, see twsbr_mj.robot.mjmodel).
_POSITIVE = {"forward inertia", "pitch inertia", "yaw inertia", "sagittal mass-matrix determinant"}


def sagittal_det(p: RobotParams, psi: float = 0.0) -> float:
  """det of the sagittal (theta, psi) block of D(q), free of cancellation.

  With a = (2m + M)R^2 + 2J_w, c = ML^2 + J_psi, b = MLR cos(psi) and the
  rotors' r = 2 n^2 J_m, det = (a + r)(c + r) - (b - r)^2; expanded, every
  term is positive, so a rotor much heavier than the body (r^2 >> ac) keeps
  its precision where the difference of products would cancel to noise.
  """
  if not math.isfinite(psi):  # a state that blew up: NaN, as np.cos would give
    return math.nan
  wheels = 2 * p.m * p.R**2 + 2 * p.J_w
  c = p.M * p.L**2 + p.J_psi
  s, co = math.sin(psi), math.cos(psi)
  rotor = 2 * _rotor(p)
  return (
    wheels * c
    + p.M * p.R**2 * p.J_psi
    + (p.M * p.L * p.R * s) ** 2
    + rotor * (wheels + p.J_psi + p.M * ((p.R + p.L * co) ** 2 + (p.L * s) ** 2))
  )


def _evaluate(q: Derived, p: RobotParams) -> float:
  try:
    return float(q.value(p))
  except OverflowError:  # float ** raises instead of returning inf
    return math.inf
  except ZeroDivisionError:
    return math.nan


def _check_derived(p: RobotParams) -> None:
  for q in DERIVED:
    v = _evaluate(q, p)
    if math.isfinite(v) and (v > 0 or (v == 0 and q.name not in _POSITIVE)):
      continue
    what = "overflows" if not math.isfinite(v) else "underflows to 0"
    unit = "" if q.unit == "-" else f" [{q.unit}]"
    raise ParameterError(
      f"{describe_changes(p)}: the derived quantity {q.name} = {q.formula}{unit} {what} "
      f"(from {format_fields(q.fields, p)})"
    )


def _check_names(values: Mapping[str, Any]) -> None:
  check_keys("robot parameters", values, (f.name for f in dataclasses.fields(RobotParams)), ParameterError)
