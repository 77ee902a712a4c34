"""Physical parameters of the robot: the one source of truth.

Both the analytic model (:mod:`twsbr_mj.analytic`) and the MuJoCo model
(:mod:`twsbr_mj.mjmodel`) are built from a :class:`RobotParams`. Defaults are
the NXTway-GS values of Yamamoto, "NXTway-GS Model-Based Design" (2008), the
robot family the seed paper models. Derived quantities (inertias, the motor
constants alpha and beta) are properties, never stored twice.

Every field is in SI units; the unit is given in the field's metadata and in
the README's parameter table.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Mapping


class ParameterError(ValueError):
  """A parameter set is invalid; the message names the field and the value."""


def _field(default: float, unit: str, doc: str, *, allow_zero: bool = False):
  return dataclasses.field(
      default=default,
      metadata={"unit": unit, "doc": doc, "allow_zero": allow_zero})


@dataclasses.dataclass(frozen=True)
class RobotParams:
  """NXTway-GS class two-wheeled robot. All values SI.

  Body: a slender block of width ``W`` (the wheel track, along the axle),
  depth ``D`` and height ``H`` whose centre of mass sits ``L = H/2`` above the
  axle. Wheels: uniform disks of mass ``m`` and radius ``R``. Motors: DC
  motors between body and wheels, Yamamoto's model
  ``tau = n*K_t/R_m*(v - n*K_b*omega) - f_m*omega`` with ``omega`` the wheel's
  rate relative to the body.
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
      value = getattr(self, f.name)
      # bool is an int subclass; a True mass is a typo, not a number.
      if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(
            f"parameter {f.name!r} must be a number, got {value!r} ({type(value).__name__})")
      if not math.isfinite(value):
        raise ParameterError(f"parameter {f.name!r} must be finite, got {value!r}")
      if value < 0 or (value == 0 and not f.metadata["allow_zero"]):
        bound = "non-negative" if f.metadata["allow_zero"] else "positive"
        raise ParameterError(f"parameter {f.name!r} must be {bound}, got {value!r}")
      object.__setattr__(self, f.name, float(value))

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
  def replace(self, **changes: Any) -> "RobotParams":
    """A copy with some fields changed; unknown names raise ParameterError."""
    _check_names(changes)
    return dataclasses.replace(self, **changes)

  @classmethod
  def from_mapping(cls, values: Mapping[str, Any], *, base: "RobotParams | None" = None) -> "RobotParams":
    """Parameters from a mapping, each key overriding ``base`` (defaults)."""
    return (base or cls()).replace(**dict(values))

  @classmethod
  def from_toml(cls, path: str | Path, *, base: "RobotParams | None" = None) -> "RobotParams":
    """Parameters from a TOML file: top-level keys or a ``[robot]`` table."""
    path = Path(path)
    data = read_toml(path, f"parameter file {str(path)!r}", ParameterError)
    if "robot" in data:
      data = data["robot"]
    if not isinstance(data, dict):
      raise ParameterError(f"parameter file {str(path)!r}: [robot] must be a table")
    return cls.from_mapping(data, base=base)

  def as_dict(self) -> dict[str, float]:
    return dataclasses.asdict(self)

  @classmethod
  def field_table(cls) -> list[tuple[str, float, str, str]]:
    """(name, default, unit, description) for every field, for docs and CLI."""
    return [(f.name, f.default, f.metadata["unit"], f.metadata["doc"])
            for f in dataclasses.fields(cls)]


def check_seconds(name: str, value: Any) -> float:
  """``value`` as a float if it is a positive finite number (not a bool), else
  a ValueError naming ``name``: the one check of every duration/step option."""
  if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
      or value <= 0:
    raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
  return float(value)


def read_toml(path: str | Path, label: str, error: type[ValueError]) -> dict[str, Any]:
  """The TOML file at ``path`` as a dict; any failure raises ``error`` with a
  one-line message starting with ``label`` (e.g. "parameter file 'x.toml'")."""
  try:
    return tomllib.loads(Path(path).read_text())
  except FileNotFoundError:
    raise error(f"{label} does not exist") from None
  except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
    raise error(f"{label} is not valid TOML: {e}") from None
  except OSError as e:  # a directory, no permission, ...
    raise error(f"{label} cannot be read: {e.strerror or e}") from None


def _check_names(values: Mapping[str, Any]) -> None:
  known = {f.name for f in dataclasses.fields(RobotParams)}
  for name in values:
    if name not in known:
      raise ParameterError(
          f"unknown parameter {name!r}; known parameters: {', '.join(sorted(known))}")
