"""The ``twsbr`` command line.

Subcommands are listed in :data:`COMMANDS` (name -> (add_arguments, handler,
help)); each handler returns an exit code. A command's arguments are defined
only when that command is parsed, and its handler is imported only when it
runs: ``twsbr --help``, ``twsbr params`` and ``twsbr scenarios`` import none of
NumPy, MuJoCo, SciPy, python-control or the Foxglove SDK.

Bad input anywhere (a :class:`~twsbr_mj.core.errors.InputError`) ends with a
one-line message ``twsbr CMD: error: ...`` on stderr and exit code 2; any
other exception is a bug and keeps its traceback. When the reader of the
output goes away (``twsbr run --json | head -c 20``) the command stops
quietly with exit code 141 (128 + SIGPIPE, what a shell reports for a program
killed by a broken pipe; argparse's ``--help`` ignores write errors and exits 0).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable

from twsbr_mj.cli.options import (
  DEFAULT_LIVE_PORT,
  EXIT_FAIL,
  EXIT_OK,
  EXIT_USAGE,
  add_control_arguments,
  add_live_arguments,
  add_param_arguments,
  add_robot_arguments,
  add_sensing_arguments,
  live_speed,
  loop_from_args,
  make_controller,
  mpc_options,
  params_from_args,
  parse_assignments,
  robot_from_args,
)
from twsbr_mj.core.errors import InputError, UsageError
from twsbr_mj.core.jsonio import dumps
from twsbr_mj.core.tables import RUN_COLUMNS, format_table

__all__ = [
  "COMMANDS",
  "EXIT_FAIL",
  "EXIT_OK",
  "EXIT_PIPE",
  "EXIT_USAGE",
  "RUN_COLUMNS",
  "UsageError",
  "add_robot_arguments",
  "build_parser",
  "format_table",
  "main",
  "make_controller",
  "parse_assignments",
  "robot_from_args",
]

EXIT_PIPE = 141  # 128 + SIGPIPE: stdout was closed by its reader


class _Parser(argparse.ArgumentParser):
  """An ArgumentParser whose arguments may be added on first use.

  ``populate(parser)``, if given, is called once, just before the parser
  parses or formats its usage or help; so building the top-level parser does
  not import the modules that define each command's options.
  """

  def __init__(self, *args, populate: Callable[[argparse.ArgumentParser], None] | None = None, **kwargs):
    super().__init__(*args, **kwargs)
    self._populate = populate

  def populate(self) -> _Parser:
    """Add the arguments now (idempotent)."""
    if self._populate is not None:
      populate, self._populate = self._populate, None
      populate(self)
    return self

  def parse_known_args(self, args=None, namespace=None):
    self.populate()
    return super().parse_known_args(args, namespace)

  def format_usage(self):
    self.populate()
    return super().format_usage()

  def format_help(self):
    self.populate()
    return super().format_help()

  def error(self, message):  # argparse exits 2 already; keep its one-line message
    self.print_usage(sys.stderr)
    print(f"twsbr: error: {message}", file=sys.stderr)
    raise SystemExit(EXIT_USAGE)


class _Version(argparse.Action):
  """``--version``: the installed distribution's version, looked up only when asked."""

  def __init__(
    self,
    option_strings,
    dest=argparse.SUPPRESS,
    default=argparse.SUPPRESS,
    help="print the version of twsbr-mj and exit",
  ):
    super().__init__(option_strings, dest, nargs=0, default=default, help=help)

  def __call__(self, parser, namespace, values, option_string=None):
    import importlib.metadata

    try:
      version = importlib.metadata.version("twsbr-mj")
    except importlib.metadata.PackageNotFoundError:
      version = "unknown (twsbr-mj is not installed)"
    print(f"twsbr {version}")  # on stdout, like --help
    parser.exit(EXIT_OK)


def _add_run(p: argparse.ArgumentParser) -> None:
  add_control_arguments(p)
  p.add_argument("--scenario", default="tilt", help="built-in name or FILE.toml (default tilt)")
  p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
  p.add_argument("--log", metavar="FILE.mcap", help="write the run to an MCAP log")
  p.add_argument("--force", action="store_true", help="let --log replace an existing file")
  add_live_arguments(p)
  add_sensing_arguments(p)
  add_robot_arguments(p)


def _cmd_run(args) -> int:
  from twsbr_mj.sim import runner as sim
  from twsbr_mj.sim import scenarios
  from twsbr_mj.sim.interrupt import StopOnSignal

  robot = robot_from_args(args)
  scenario = scenarios.load(args.scenario)
  controller = make_controller(
    args.controller,
    robot.params,
    Ts=args.Ts,
    u_limit=args.u_limit,
    lqr_design=args.lqr_design,
    lqr_weights=args.lqr_weights,
    mpc=mpc_options(args),
  )
  plant = sim.make_plant(robot, args.plant)
  loop = loop_from_args(args, robot.params)
  if loop["sensing"].measurements:
    plant.use_sensors(loop["sensing"].measurements)  # refuses what this plant cannot measure
  # everything the run will refuse is refused before a log file exists
  sim.check_size(sim.run_settings(robot, controller, scenario, plant=plant, **loop))
  observers = []
  logger = live = None
  if (args.realtime or args.speed is not None or args.port != DEFAULT_LIVE_PORT) and not args.live:
    raise UsageError("--realtime, --speed and --port go with --live")
  if args.live:
    from twsbr_mj.log.live import LiveServer, Pacer

    live = LiveServer(port=args.port)  # a taken port: one line, exit 2, before any file
  if args.log or live is not None:
    from twsbr_mj.log.writer import McapLogger

    # refuses an existing file without --force: a typo such as --log README.md destroys nothing
    try:
      logger = McapLogger(
        args.log or None, robot=robot, force=args.force, **(live.logger_options() if live is not None else {})
      )
    except BaseException:
      if live is not None:
        live.stop()
      raise
    observers.append(logger)
  if live is not None:
    live.follow(logger)
    observers.append(Pacer(live_speed(args)))
    print(f"live: {live.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr, flush=True)
  # the handlers stay until the log is closed and the server stopped: a Ctrl-C
  # that comes as the run ends lets the log complete, then exits 130
  with StopOnSignal() as stop:
    try:
      rec = sim.run(robot, controller, scenario, plant=plant, observers=observers, stop=stop, **loop)
    finally:
      try:
        if logger is not None:
          logger.close()
      finally:
        if live is not None:
          live.stop()
  if logger is not None and logger.path is None:
    logger = None  # streamed only: no file to name
  m = rec.metrics()
  m.update(
    {"scenario": scenario.name, "controller": rec.settings.controller_name, "plant": rec.settings.plant}
  )
  sensed = bool(rec.settings.n_meas)
  if sensed or loop["delay"]:
    from twsbr_mj.sensing.quality import estimation_error

    m.update(
      {
        "sensing": loop["sensing"].name,
        "estimator": getattr(loop["estimator"], "name", "none"),
        "delay": loop["delay"],
        "seed": rec.settings.sensing.get("seed"),
        **estimation_error(rec),
      }
    )
  if logger is not None:
    m["log"] = str(logger.written)
  if args.json:
    print(dumps(m))
  else:
    print(
      f"{m['controller']} on scenario {scenario.name!r} ({m['plant']}): {rec.status.value}"
      + (f" - {rec.message}" if rec.message else "")
    )
    print(format_table([m], RUN_COLUMNS))
    if sensed:
      rms, mx = m["psi_est_rms"], m["psi_est_max"]
      shown = "no instant after 1 s" if rms is None else f"RMS {rms:.2e} rad, max {mx:.2e} rad"
      print(
        f"sensing {m['sensing']}, estimator {m['estimator']}, seed {m['seed']}, delay "
        f"{m['delay']:g} s: pitch estimation error after 1 s {shown}"
      )
    elif loop["delay"]:
      print(f"delay {loop['delay']:g} s")
    if m["supply_saturated"]:
      print(
        f"note: the controller commanded up to {m['max_abs_u_cmd']:.3g} V; the motor driver "
        f"saturated at the {rec.settings.v_supply:g} V supply (max|u| is what it applied)"
      )
    if logger is not None:
      print(f"log: {logger.written}")
  if stop.signal is not None:
    print(f"twsbr run: interrupted by {stop.name}", file=sys.stderr)
    return stop.exit_code
  return EXIT_OK


def _add_params(p: argparse.ArgumentParser) -> None:
  p.add_argument("--json", action="store_true", help="print the values as one JSON object {name: value}")
  add_param_arguments(p)


def _cmd_params(args) -> int:
  params = params_from_args(args)
  values = params.as_dict()
  if args.json:
    print(dumps(values))
    return EXIT_OK
  # a changed value is marked by a "*" in the first column and followed by its default
  changed = 0
  for name, default, unit, doc in params.field_table():
    v = values[name]
    mark = " "
    if v != default:
      mark, changed = "*", changed + 1
      doc = f"{doc} (default {default:g})"
    print(f"{mark} {name:9s} {v:<10g} {unit:10s} {doc}")
  if changed:
    print(f"* differs from the default ({changed} of {len(values)})")
  return EXIT_OK


def _add_scenarios(p: argparse.ArgumentParser) -> None:
  pass


def _cmd_scenarios(args) -> int:
  from twsbr_mj.sim.scenarios import BUILTIN

  for s in BUILTIN.values():
    print(f"{s.name:10s} {s.duration:5.1f} s  {s.description}")
  return EXIT_OK


# name -> (add_arguments, handler, help). add_arguments and handler are
# functions or "module:function", imported only when the command is parsed or
# run; modules that hold add_arguments must import nothing heavy (the handler's
# module may).
COMMANDS: dict[str, tuple[Callable | str, Callable | str, str]] = {
  "run": (_add_run, _cmd_run, "run one controller on one scenario and print its metrics"),
  "params": (
    _add_params,
    _cmd_params,
    "print the robot parameters (defaults, or with --params/--set applied)",
  ),
  "scenarios": (_add_scenarios, _cmd_scenarios, "list the built-in scenarios"),
  "bench": (
    "twsbr_mj.paper.cli:add_arguments",
    "twsbr_mj.paper.cli:run",
    "benchmarks: the paper's study, sweeps",
  ),
  "validate": (
    "twsbr_mj.fidelity.cli:add_arguments",
    "twsbr_mj.fidelity.cli:run",
    "check the MuJoCo robot against the analytic model (tolerances, plots)",
  ),
  "report": (
    "twsbr_mj.log.cli:_add_report",
    "twsbr_mj.log.cli:_cmd_report",
    "recompute the metrics of an MCAP log and write the standard plots",
  ),
  "campaign": (
    "twsbr_mj.campaign.cli:add_arguments",
    "twsbr_mj.campaign.cli:cmd",
    "robustness campaigns on Dask: run a spec, report it, replay an episode",
  ),
  "recover": (
    "twsbr_mj.log.cli:_add_recover",
    "twsbr_mj.log.cli:_cmd_recover",
    "turn the .part left by a killed run into a valid MCAP with every complete chunk",
  ),
}


def resolve(ref: Callable | str) -> Callable:
  """A function, or the one named by ``"module:function"`` (imported now)."""
  if callable(ref):
    return ref
  module, _, name = ref.partition(":")
  return getattr(importlib.import_module(module), name)


def build_parser() -> argparse.ArgumentParser:
  """The ``twsbr`` parser; each command's arguments are added when it is used."""
  parser = _Parser(prog="twsbr", description="Two-wheeled self-balancing robot benchmark (MuJoCo)")
  parser.add_argument("--version", action=_Version)
  sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
  sub.required = True
  for name, (add, _, help_) in COMMANDS.items():
    sub.add_parser(name, help=help_, description=help_, populate=lambda p, add=add: resolve(add)(p))
  return parser


def _stdout_gone() -> int:
  """The reader of stdout closed it: stop quietly (see the module's docstring)."""
  # Python flushes stdout again at exit; point it at devnull so that this
  # flush cannot fail and print "Exception ignored ... BrokenPipeError"
  try:
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
  except (OSError, ValueError):  # stdout is no file descriptor (captured, closed)
    pass
  return EXIT_PIPE


def main(argv: list[str] | None = None) -> int:
  parser = build_parser()
  try:
    args = parser.parse_args(argv)
  except BrokenPipeError:  # --version into a closed pipe
    return _stdout_gone()
  try:
    code = resolve(COMMANDS[args.command][1])(args)
    sys.stdout.flush()  # a closed pipe shows here, not at exit
    return code
  except InputError as e:
    message = " ".join(str(e).splitlines())
    print(f"twsbr {args.command}: error: {message}", file=sys.stderr)
    return EXIT_USAGE
  except BrokenPipeError:
    return _stdout_gone()
  except KeyboardInterrupt:
    print(f"twsbr {args.command}: interrupted", file=sys.stderr)
    return 130
