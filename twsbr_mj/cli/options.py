"""Command-line options shared by the ``twsbr`` subcommands, and their parsing.

This module sits *below* :mod:`twsbr_mj.cli`: the CLI and the modules whose
subcommands it registers (:mod:`twsbr_mj.paper.cli`, :mod:`twsbr_mj.fidelity.validate`,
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
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from twsbr_mj.cli.exits import EXIT_USAGE
from twsbr_mj.core import choices, validators
from twsbr_mj.core.choices import (
  CONTACT_CONES,
  CONTROLLERS,
  DEFAULT_LIVE_PORT,
  DEFAULT_TS,
  DISTURBANCE_MODELS,
  ESTIMATORS,
  INTEGRATORS,
  LQR_DESIGNS,
  LQR_WEIGHTS,
  MOTORS,
  MPC_FORMULATIONS,
  MPC_SOLVERS,
  PLANTS,
)
from twsbr_mj.core.errors import InputError, UsageError
from twsbr_mj.robot.params import ParameterError, RobotParams

if TYPE_CHECKING:
  from twsbr_mj.robot.mjmodel import RobotModel
  from twsbr_mj.sensing.loop import SensingSetup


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
    except InputError as e:  # one line, whatever the message quotes (as cli.main prints it)
      parser.exit(EXIT_USAGE, f"{parser.prog}: error: {' '.join(str(e).splitlines())}\n")
    setattr(namespace, self.dest, value)


def add_choice(
  p: argparse.ArgumentParser, option: str, choices: Sequence[str], *, default: str | None, help: str
) -> None:
  """``option`` taking one of ``choices`` in any case (stored in the canonical spelling);
  ``--help`` lists the choices."""
  choices = tuple(choices)

  def check(name: str, value: str) -> str:
    return validators.choice(name, value, choices, error=UsageError)

  shown = f"{help} (default {default})" if default is not None else help
  p.add_argument(
    option, action=Checked, check=check, default=default, metavar="{" + ",".join(choices) + "}", help=shown
  )


def add_comma_list(
  p: argparse.ArgumentParser,
  option: str,
  choices: Sequence[str] | None,
  *,
  default: tuple[str, ...] | None,
  metavar: str,
  help: str,
) -> None:
  """``option`` taking a comma-separated list (of ``choices``, in any case, when
  given), stored as a tuple; checked while parsing."""

  def check(name: str, value: str) -> tuple[str, ...]:
    return validators.comma_list(name, value, choices, error=UsageError)

  p.add_argument(option, action=Checked, check=check, default=default, metavar=metavar, help=help)


def _seconds(name: str, value: float) -> float:
  return validators.seconds(name, value, error=UsageError)


# --u-limit at most U_LIMIT_MAX volts: the motor driver clips at the supply
# (v_supply, 8 V by default), so a limit above any supply is no limit; 1e6 V
# is far above every motor the benchmark models and keeps the MPC's input
# box (its width 2 u_limit and the rows scaled by it) far from the float
# maximum (--u-limit 1e308 overflowed in the QP stage).
U_LIMIT_MAX = 1e6


def _positive_volts(name: str, value: float) -> float:
  v = validators.positive(name, value, unit="volts", error=UsageError)
  if v > U_LIMIT_MAX:
    raise UsageError(f"{name} must be in (0, {U_LIMIT_MAX:g}] V (no supply is higher), got {value!r}")
  return v


def add_param_arguments(p: argparse.ArgumentParser) -> None:
  """``--params FILE.toml`` and ``--set NAME=VALUE``: the robot's parameters."""
  p.add_argument("--params", metavar="FILE.toml", help="robot parameters (TOML), overriding defaults")
  p.add_argument(
    "--set",
    metavar="NAME=VALUE",
    action="append",
    default=[],
    help="override one robot parameter, e.g. --set M=0.7 (repeatable)",
  )


def add_robot_arguments(p: argparse.ArgumentParser) -> None:
  """Options every simulating command shares: parameters and physics."""
  add_param_arguments(p)
  p.add_argument(
    "--timestep",
    type=float,
    action=Checked,
    check=_seconds,
    help=f"physics step [s] (default {choices.DEFAULT_TIMESTEP:g})",
  )
  add_choice(
    p,
    "--integrator",
    INTEGRATORS,
    default=None,
    help=f"MuJoCo integrator (default {choices.DEFAULT_INTEGRATOR})",
  )
  add_choice(p, "--motor", MOTORS, default=None, help=f"motor backend (default {choices.DEFAULT_MOTOR})")
  add_choice(
    p,
    "--contact-cone",
    CONTACT_CONES,
    default=None,
    help=f"friction cone of the wheel-floor contact (default {choices.DEFAULT_CONTACT_CONE}; "
    "elliptic: no tangential slip)",
  )


def add_control_arguments(p: argparse.ArgumentParser) -> None:
  """``--controller``, ``--lqr-design``, ``--lqr-weights``, ``--Ts``, ``--u-limit``
  and ``--plant`` (``twsbr run``)."""
  add_choice(
    p,
    "--controller",
    CONTROLLERS,
    default="lqr",
    help="the controller (lqt: LQ tracker previewing the reference as the MPC does)",
  )
  add_choice(
    p,
    "--lqr-design",
    LQR_DESIGNS,
    default=None,
    help="lqr: dlqr on the ZOH model at Ts, or the paper's continuous lqr applied at Ts (default dlqr)",
  )
  add_choice(
    p,
    "--lqr-weights",
    LQR_WEIGHTS,
    default=None,
    help="lqr, lqt: the paper's Q, R in radians and volts, or per-unit weights by "
    "Bryson's rule (default paper)",
  )
  p.add_argument(
    "--Ts",
    type=float,
    default=DEFAULT_TS,
    action=Checked,
    check=_seconds,
    help=f"control period [s] (default {DEFAULT_TS:g})",
  )
  p.add_argument(
    "--u-limit",
    type=float,
    default=None,
    action=Checked,
    check=_positive_volts,
    help="controller's input limit [V] (default: none)",
  )
  add_choice(p, "--plant", PLANTS, default="mujoco", help="what the controller drives")
  p.add_argument(
    "--policy",
    default=None,
    metavar="FILE",
    help="--controller policy: a linear policy .npz (twsbr train ars) or a Stable-Baselines3 .zip",
  )
  add_mpc_arguments(p)


# the MPC's options on the command line: option -> MPCSettings field
MPC_OPTIONS = {
  "--formulation": "formulation",
  "--horizon": "p",
  "--control-horizon": "m",
  "--psi-limit": "psi_limit",
  "--psi-backoff": "psi_backoff",
  "--solver": "solver",
  "--disturbance": "disturbance",
  "--observer-pole": "observer_pole",
}
# the MPC options the tube MPC takes too (its planner is an MPC)
TUBE_MPC_OPTIONS = ("disturbance", "observer_pole")


def _positive_int(name: str, value) -> int:
  return validators.positive_int(name, value, error=UsageError)


def _workers_or_none(name: str, value) -> int:
  return validators.positive_int(name, value, minimum=0, error=UsageError)


def add_cluster_arguments(
  p: argparse.ArgumentParser | argparse._ArgumentGroup, *, what: str = "run", in_process: bool = False
) -> None:
  """``--workers N | --scheduler ADDRESS``: where a command's Dask tasks run
  (``twsbr campaign``, ``twsbr validate --range``, ``twsbr train ars``);
  ``in_process``: ``--workers 0`` runs them in this process, without Dask.
  :func:`check_cluster` refuses both options at once."""
  p.add_argument(
    "--workers",
    type=int,
    default=None,
    action=Checked,
    check=_workers_or_none if in_process else _positive_int,
    help="size of the local Dask cluster (default: the machine's cores"
    + ("; 0: in this process, no Dask)" if in_process else ")"),
  )
  p.add_argument(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help=f"{what} on an existing Dask cluster (tcp://HOST:PORT) instead of a local one",
  )


def check_cluster(args) -> None:
  """UsageError if both ``--workers`` and ``--scheduler`` are given."""
  if args.workers is not None and args.scheduler is not None:
    raise UsageError(
      "--workers sizes the local cluster; with --scheduler the cluster's workers are used: give one of them"
    )


def _pitch_bound(name: str, value: float) -> float:
  """A bound on |psi| in (0, pi] rad: a pitch beyond pi is the body upside down
  (the run's own fall limit is at most pi), so a larger bound is no bound;
  --psi-limit 1e308 overflowed in the QP stage (upper - lower row bounds)."""
  return validators.in_range(name, value, 0.0, math.pi, lo_open=True, unit="rad", error=UsageError)


def _fraction(name: str, value: float) -> float:
  v = validators.non_negative(name, value, error=UsageError)
  if v >= 1:
    raise UsageError(f"{name} must be a fraction in [0, 1), got {value!r}")
  return v


def add_mpc_arguments(p: argparse.ArgumentParser) -> None:
  """The MPC's options (``--controller mpc`` only): formulation, horizons,
  pitch bound and its back-off, QP backend."""
  add_choice(
    p,
    "--formulation",
    MPC_FORMULATIONS,
    default=None,
    help="mpc: the paper's velocity form, or prestabilised (well conditioned at any "
    "horizon; default velocity)",
  )
  p.add_argument(
    "--horizon",
    type=int,
    default=None,
    action=Checked,
    check=_positive_int,
    metavar="N",
    help="mpc: prediction horizon p [periods] (default 10; prestabilised: also the control horizon)",
  )
  p.add_argument(
    "--control-horizon",
    type=int,
    default=None,
    action=Checked,
    check=_positive_int,
    metavar="M",
    help="mpc: control horizon m [periods] (default 2; prestabilised: N)",
  )
  p.add_argument(
    "--psi-limit",
    type=float,
    default=None,
    action=Checked,
    check=_pitch_bound,
    metavar="RAD",
    help="mpc: soft pitch bound |psi| <= RAD (exact penalty)",
  )
  p.add_argument(
    "--psi-backoff",
    type=float,
    default=None,
    action=Checked,
    check=_fraction,
    metavar="FRAC",
    help="mpc: tighten the predicted pitch bound by this fraction, "
    "e.g. 0.05, to keep it between control instants too",
  )
  add_choice(
    p,
    "--solver",
    MPC_SOLVERS,
    default=None,
    help="mpc: QP backend (auto: closed form without bounds, else daqp)",
  )
  add_choice(
    p,
    "--disturbance",
    DISTURBANCE_MODELS,
    default=None,
    help="mpc, tube: the disturbance the prediction assumes: implicit (the velocity "
    "form's own, read off x(k) - x(k-1); mpc default), observer (an input-disturbance "
    "observer, two slow states) or none (the nominal model; tube default)",
  )
  p.add_argument(
    "--observer-pole",
    type=float,
    default=None,
    action=Checked,
    check=_fraction,
    metavar="POLE",
    help="mpc, tube: the disturbance observer's error pole per period, in [0, 1) "
    f"(default mpc {choices.DEFAULT_OBSERVER_POLE:g}, tube {choices.TUBE_OBSERVER_POLE:g})",
  )


def mpc_options(args) -> dict:
  """The MPC options given on the command line, as MPCSettings fields."""
  opts = {field: getattr(args, opt[2:].replace("-", "_"), None) for opt, field in MPC_OPTIONS.items()}
  # the prestabilised form's m = p default is applied by controllers.catalog.build
  return {k: v for k, v in opts.items() if v is not None}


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


# physics option -> the SimOptions field it sets (--contact-timeconst: twsbr validate only)
SIM_OPTIONS = {
  "timestep": "timestep",
  "integrator": "integrator",
  "motor": "motor_backend",
  "contact_cone": "contact_cone",
  "contact_timeconst": "contact_timeconst",
}


def sim_options_given(args) -> dict[str, Any]:
  """The SimOptions fields the physics options on the command line set (none: {})."""
  given = {field: getattr(args, option, None) for option, field in SIM_OPTIONS.items()}
  return {field: value for field, value in given.items() if value is not None}


def robot_from_args(args) -> RobotModel:
  """The MuJoCo robot of the parameter and physics options."""
  from twsbr_mj.robot.mjmodel import RobotModel, SimOptions

  return RobotModel(params_from_args(args), SimOptions(**sim_options_given(args)))


def make_controller(
  name: str,
  params: RobotParams,
  *,
  Ts: float,
  u_limit: float | None,
  lqr_design: str | None = None,
  lqr_weights: str | None = None,
  mpc: dict | None = None,
  policy=None,
):
  """A controller by CLI name (any case). ``lqr_design`` ("dlqr"/"continuous",
  lqr only) and ``lqr_weights`` ("paper"/"bryson", lqr and lqt): None for the
  default; given for a controller they do not apply to, a :class:`UsageError`."""
  name = validators.choice("--controller", name, CONTROLLERS, error=UsageError)
  if lqr_design is not None:
    lqr_design = validators.choice("--lqr-design", lqr_design, LQR_DESIGNS, error=UsageError)
    if name != "lqr":
      raise UsageError(f"--lqr-design applies to --controller lqr only, not {name}")
  if lqr_weights is not None:
    lqr_weights = validators.choice("--lqr-weights", lqr_weights, LQR_WEIGHTS, error=UsageError)
    if name not in ("lqr", "lqt"):
      raise UsageError(f"--lqr-weights applies to --controller lqr or lqt only, not {name}")
  allowed = TUBE_MPC_OPTIONS if name == "tube" else ()
  if mpc and name != "mpc" and any(k not in allowed for k in mpc):
    field_to_option = {v: k for k, v in MPC_OPTIONS.items()}
    given = ", ".join(field_to_option[k] for k in mpc if k in field_to_option and k not in allowed)
    verb = "applies" if given.count(",") == 0 else "apply"
    raise UsageError(f"{given} {verb} to --controller mpc only, not {name}")
  if (policy is not None) != (name == "policy"):  # --policy FILE goes with --controller policy
    raise UsageError(
      "--controller policy needs --policy FILE"
      if policy is None
      else f"--policy applies to --controller policy only, not {name}"
    )
  from twsbr_mj.controllers import catalog

  options: dict[str, Any] = {"Ts": Ts, "u_limit": u_limit}
  if name == "lqr":
    options.update(continuous=lqr_design == "continuous", weights=lqr_weights or "paper")
  elif name == "lqt":
    options.update(weights=lqr_weights or "paper")
  elif name == "policy":
    options.update(policy=policy)
  else:
    options.update(mpc or {})
  return catalog.build(name, params, options)


# --- sensing: what the controller sees (twsbr_mj.sensing, twsbr_mj.estimators) ---


def _sensing_profile(name: str, value: str) -> str:
  """A built-in profile name or a profile file, checked while parsing (the
  profile module is light: no NumPy)."""
  from twsbr_mj.sensing.profile import load

  try:
    load(value)
  except InputError as e:
    raise UsageError(f"{name}: {e}") from None
  return value


def _delay(name: str, value: float) -> float:
  return validators.non_negative(name, value, unit="seconds", error=UsageError)


def _seed(name: str, value: int) -> int:
  return validators.positive_int(name, value, minimum=0, error=UsageError)


def add_sensing_arguments(p: argparse.ArgumentParser) -> None:
  """``--sensing``, ``--estimator``, ``--delay`` and ``--seed``."""
  p.add_argument(
    "--sensing",
    default="ideal",
    action=Checked,
    check=_sensing_profile,
    metavar="{ideal,nxt,FILE.toml}",
    help="what the robot measures: ideal (the exact state, default), nxt (the "
    "NXTway-GS's encoders and gyro) or a profile file",
  )
  add_choice(
    p,
    "--estimator",
    ESTIMATORS,
    default=None,
    help="the state estimator with sensors (default kf with sensors, none without)",
  )
  p.add_argument(
    "--delay",
    type=float,
    default=0.0,
    action=Checked,
    check=_delay,
    help="computation/actuation delay [s], a multiple of the physics step, at most Ts (default 0)",
  )
  p.add_argument(
    "--seed", type=int, default=0, action=Checked, check=_seed, help="seed of the sensor noise (default 0)"
  )


def loop_from_args(args, params: RobotParams) -> SensingSetup:
  """The :class:`~twsbr_mj.sensing.loop.SensingSetup` of :func:`add_sensing_arguments`'
  options (``.kwargs()``: the sensing keyword arguments of :func:`twsbr_mj.sim.runner.run`)."""
  from twsbr_mj import estimators
  from twsbr_mj.sensing.loop import SensingSetup
  from twsbr_mj.sensing.profile import load

  try:
    profile = load(args.sensing)
  except InputError as e:
    raise UsageError(f"--sensing: {e}") from None
  try:  # before the estimator is designed at 1/rate (a slow rate has no Kalman gain)
    profile.samples_per_period(getattr(args, "Ts", DEFAULT_TS))  # bench paper: the controllers' default
  except InputError as e:
    raise UsageError(f"--sensing: {e}") from None
  name = args.estimator or ("none" if profile.ideal else "kf")
  try:
    estimator = estimators.make(name, params, profile)
  except InputError as e:
    raise UsageError(f"--estimator {name}: {e}") from None
  if estimator is None and not profile.ideal:
    raise UsageError(
      f"--estimator none: sensing profile {profile.name!r} measures, it does not "
      f"give the state; choose kf or complementary"
    )
  return SensingSetup(sensing=profile, estimator=estimator, delay=args.delay, seed=args.seed)


# --- live streaming (twsbr run --live) ---------------------------------------------


def _speed(name: str, value: float) -> float:
  return validators.positive(name, value, error=UsageError)


def _port(name: str, value: int) -> int:
  port = validators.positive_int(name, value, minimum=0, error=UsageError)
  if port > 65535:
    raise UsageError(f"{name} must be at most 65535, got {value!r}")
  return port


def add_live_arguments(p: argparse.ArgumentParser) -> None:
  """``--live``, ``--realtime`` / ``--speed X`` and ``--port N``."""
  p.add_argument(
    "--live",
    action="store_true",
    help="stream the run to Foxglove (Open connection -> Foxglove WebSocket, "
    "ws://127.0.0.1:PORT) while it goes; with --log, also write the log",
  )
  pace = p.add_mutually_exclusive_group()
  pace.add_argument(
    "--realtime",
    action="store_true",
    help="with --live: pace the run to real time (default: as fast as it goes)",
  )
  pace.add_argument(
    "--speed",
    type=float,
    default=None,
    action=Checked,
    check=_speed,
    metavar="X",
    help="with --live: pace the run to X times real time",
  )
  p.add_argument(
    "--port",
    type=int,
    default=DEFAULT_LIVE_PORT,
    action=Checked,
    check=_port,
    help=f"with --live: the WebSocket port (default {DEFAULT_LIVE_PORT}; 0: any free port)",
  )


def live_speed(args) -> float | None:
  """Simulated seconds per wall-clock second for --live (None: unpaced)."""
  return 1.0 if args.realtime else args.speed
