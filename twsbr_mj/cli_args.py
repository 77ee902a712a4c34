"""Command-line options shared by the ``twsbr`` subcommands, and their parsing.

This module sits *below* :mod:`twsbr_mj.cli`: the CLI and the modules whose
subcommands it registers (:mod:`twsbr_mj.bench_cli`, :mod:`twsbr_mj.validate`,
:mod:`twsbr_mj.log.cli`) import from here, never from ``twsbr_mj.cli``.

It must stay light: importing it (and defining every option with it) imports
neither NumPy, MuJoCo, SciPy, python-control nor the Foxglove SDK, so that
``twsbr --help``, ``twsbr params`` and ``twsbr scenarios`` start fast. The
functions that build a robot or a controller import those modules when they
are called.

Names given on the command line (controller, plant, integrator, motor backend)
are matched case-insensitively; a bad value, like any value rejected by a
check given to :class:`Checked`, ends the parse with one line
``twsbr CMD: error: --OPTION must be one of ...; got ...`` and exit code 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

from twsbr_mj import validators
from twsbr_mj.errors import InputError
from twsbr_mj.params import ParameterError, RobotParams

if TYPE_CHECKING:
  from twsbr_mj.mjmodel import RobotModel

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2

# The choices offered on the command line. They repeat names defined next to
# the code that implements them (which imports NumPy or MuJoCo);
# tests/test_cli_hardening.py proves that both lists agree.
CONTROLLERS = ("lqr", "mpc")
PLANTS = ("mujoco", "analytic")                                  # twsbr_mj.sim.make_plant
INTEGRATORS = ("euler", "implicitfast", "implicit", "rk4")       # twsbr_mj.mjmodel.Integrator
MOTORS = ("affine", "callback", "dcmotor")                       # twsbr_mj.motor.MotorBackend
DEFAULT_TS = 0.1                                                 # twsbr_mj.controllers.base


class UsageError(InputError):
  """Bad command-line input: printed as one line, exit code 2."""


class Checked(argparse.Action):
  """Store ``check(option, value)`` instead of the raw value.

  ``check`` returns the cleaned value or raises an :class:`InputError`; the
  parse then ends with the error as one line, ``PROG: error: MESSAGE``, and
  exit code 2, as an error found later by the command's handler would (no
  usage block: the message names the option and what it accepts). Defaults
  are not checked.
  """

  def __init__(self, option_strings, dest, *, check: Callable[[str, Any], Any], **kwargs):
    super().__init__(option_strings, dest, **kwargs)
    self.check = check

  def __call__(self, parser, namespace, values, option_string=None):
    try:
      value = self.check(option_string or self.dest, values)
    except InputError as e:
      parser.exit(EXIT_USAGE, f"{parser.prog}: error: {e}\n")
    setattr(namespace, self.dest, value)


def add_choice(p: argparse.ArgumentParser, option: str, choices: Sequence[str], *,
               default: str | None, help: str) -> None:
  """``option`` taking one of ``choices`` in any case (stored in the canonical spelling);
  ``--help`` lists the choices."""
  choices = tuple(choices)

  def check(name: str, value: str) -> str:
    return validators.choice(name, value, choices, error=UsageError)

  shown = f"{help} (default {default})" if default is not None else help
  p.add_argument(option, action=Checked, check=check, default=default,
                 metavar="{" + ",".join(choices) + "}", help=shown)


def _seconds(name: str, value: float) -> float:
  return validators.seconds(name, value, error=UsageError)


def _positive_volts(name: str, value: float) -> float:
  return validators.positive(name, value, unit="volts", error=UsageError)


def add_param_arguments(p: argparse.ArgumentParser) -> None:
  """``--params FILE.toml`` and ``--set NAME=VALUE``: the robot's parameters."""
  p.add_argument("--params", metavar="FILE.toml",
                 help="robot parameters (TOML), overriding defaults")
  p.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                 help="override one robot parameter, e.g. --set M=0.7 (repeatable)")


def add_robot_arguments(p: argparse.ArgumentParser) -> None:
  """Options every simulating command shares: parameters and physics."""
  add_param_arguments(p)
  p.add_argument("--timestep", type=float, action=Checked, check=_seconds,
                 help="physics step [s] (default 0.0005)")
  add_choice(p, "--integrator", INTEGRATORS, default=None,
             help="MuJoCo integrator (default implicitfast)")
  add_choice(p, "--motor", MOTORS, default=None, help="motor backend (default affine)")


def add_control_arguments(p: argparse.ArgumentParser) -> None:
  """``--controller``, ``--Ts``, ``--u-limit`` and ``--plant`` (``twsbr run``)."""
  add_choice(p, "--controller", CONTROLLERS, default="lqr", help="the controller")
  p.add_argument("--Ts", type=float, default=DEFAULT_TS, action=Checked, check=_seconds,
                 help=f"control period [s] (default {DEFAULT_TS:g})")
  p.add_argument("--u-limit", type=float, default=None, action=Checked, check=_positive_volts,
                 help="controller's input limit [V] (default: none)")
  add_choice(p, "--plant", PLANTS, default="mujoco", help="what the controller drives")


def parse_assignments(items: list[str], option: str) -> dict[str, float]:
  """``["M=0.7", ...]`` -> ``{"M": 0.7}``; errors name ``option`` and the item."""
  values = {}
  for item in items:
    name, sep, value = item.partition("=")
    if not sep:
      raise UsageError(f"{option} expects NAME=VALUE, got {item!r}")
    try:
      values[name.strip()] = float(value)
    except ValueError:
      raise UsageError(f"{option} {name.strip()}: {value!r} is not a number") from None
  return values


def params_from_args(args) -> RobotParams:
  """The robot parameters of ``--params`` and ``--set`` (defaults without them).

  A bad file or value is a :class:`UsageError` whose message starts with the
  option (``--params: parameter file 'x.toml' does not exist``).
  """
  params = RobotParams()
  if args.params:
    try:
      params = RobotParams.from_toml(args.params)
    except ParameterError as e:
      raise UsageError(f"--params: {e}") from None
  try:
    return params.replace(**parse_assignments(args.set, "--set"))
  except ParameterError as e:
    raise UsageError(f"--set: {e}") from None


def robot_from_args(args) -> "RobotModel":
  """The MuJoCo robot of the parameter and physics options."""
  from twsbr_mj.mjmodel import RobotModel, SimOptions
  params = params_from_args(args)
  opts = {}
  if args.timestep is not None:
    opts["timestep"] = args.timestep
  if args.integrator is not None:
    opts["integrator"] = args.integrator
  if args.motor is not None:
    opts["motor_backend"] = args.motor
  return RobotModel(params, SimOptions(**opts))


def make_controller(name: str, params: RobotParams, *, Ts: float, u_limit: float | None):
  """A controller by CLI name (any case)."""
  name = validators.choice("--controller", name, CONTROLLERS, error=UsageError)
  if name == "lqr":
    from twsbr_mj.controllers.lqr import LQRController
    return LQRController(params, Ts=Ts, u_limit=u_limit)
  from twsbr_mj.controllers.mpc import MPCController
  return MPCController(params, Ts=Ts, u_limit=u_limit)


def folder_option(option: str, value: str) -> str:
  """An output folder given on the command line, checked while parsing (with
  :class:`Checked`, so before the command imports anything heavy): a path that
  is a file, or lies below one, is a :class:`UsageError`. Nothing is created;
  :func:`output_dir` does that when the command starts."""
  path = Path(value)
  if path.exists() and not path.is_dir():
    raise UsageError(f"{option} {value!r} exists and is not a folder")
  for parent in path.parents:
    if parent.exists():
      if not parent.is_dir():
        raise UsageError(f"{option} {value!r}: {str(parent)!r} is not a folder")
      break
  return value


def output_dir(option: str, path: str | Path) -> Path:
  """``path`` as an output folder, checked before any work: created if missing;
  a :class:`UsageError` naming ``option`` and the path if it is not a folder or
  cannot be created or written to."""
  import tempfile
  path = Path(path)
  if path.exists() and not path.is_dir():
    raise UsageError(f"{option} {str(path)!r} exists and is not a folder")
  try:
    path.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=path):
      pass
  except OSError as e:
    raise UsageError(f"{option} {str(path)!r}: cannot write there: "
                     f"{e.strerror or e}") from None
  return path

