"""The ``twsbr`` command line.

Subcommands register themselves in :data:`COMMANDS` (name -> (add_arguments,
handler)); each handler returns an exit code. Bad input anywhere ends with a
one-line message on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from twsbr_mj.controllers.base import DEFAULT_TS
from twsbr_mj.jsonio import dumps
from twsbr_mj.params import ParameterError, RobotParams
from twsbr_mj.scenarios import ScenarioError

if TYPE_CHECKING:
  from twsbr_mj.mjmodel import RobotModel

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
  """Bad command-line input: printed as one line, exit code 2."""


# errors that mean "the user's input is wrong": one line, exit 2
# (OSError: a path that cannot be read or written; its message names the path)
INPUT_ERRORS: tuple[type[BaseException], ...] = (UsageError, ParameterError, ScenarioError,
                                                  ValueError, OSError)


class _Parser(argparse.ArgumentParser):
  def error(self, message):  # argparse exits 2 already; keep its one-line message
    self.print_usage(sys.stderr)
    print(f"twsbr: error: {message}", file=sys.stderr)
    raise SystemExit(EXIT_USAGE)


def add_robot_arguments(p: argparse.ArgumentParser) -> None:
  """Options every simulating command shares: parameters and physics."""
  p.add_argument("--params", metavar="FILE.toml", help="robot parameters (TOML), overriding defaults")
  p.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                 help="override one robot parameter, e.g. --set M=0.7 (repeatable)")
  p.add_argument("--timestep", type=float, help="physics step [s] (default 0.0005)")
  p.add_argument("--integrator", help="euler, implicitfast, implicit or rk4")
  p.add_argument("--motor", help="motor backend: affine (default), callback or dcmotor")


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


def robot_from_args(args) -> "RobotModel":
  from twsbr_mj.mjmodel import RobotModel, SimOptions
  params = RobotParams.from_toml(args.params) if args.params else RobotParams()
  params = params.replace(**parse_assignments(args.set, "--set"))
  opts = {}
  if args.timestep is not None:
    opts["timestep"] = args.timestep
  if args.integrator is not None:
    opts["integrator"] = args.integrator
  if args.motor is not None:
    opts["motor_backend"] = args.motor
  return RobotModel(params, SimOptions(**opts))


def make_controller(name: str, params: RobotParams, *, Ts: float, u_limit: float | None):
  """A controller by CLI name."""
  if name == "lqr":
    from twsbr_mj.controllers.lqr import LQRController
    return LQRController(params, Ts=Ts, u_limit=u_limit)
  if name == "mpc":
    try:
      from twsbr_mj.controllers.mpc import MPCController
    except ImportError:
      raise UsageError("controller 'mpc' is not available in this build") from None
    return MPCController(params, Ts=Ts, u_limit=u_limit)
  raise UsageError(f"--controller must be 'lqr' or 'mpc', got {name!r}")


def format_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
  """A plain-text table. columns: (key, header, format spec)."""
  def cell(row, key, fmt):
    v = row.get(key)
    if v is None:
      return "-"
    if isinstance(v, float) and math.isnan(v):
      return "-"
    try:
      return format(v, fmt)
    except (TypeError, ValueError):
      return str(v)
  body = [[cell(r, k, f) for k, _, f in columns] for r in rows]
  heads = [h for _, h, _ in columns]
  widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(heads)]
  lines = ["  ".join(h.ljust(w) for h, w in zip(heads, widths)),
           "  ".join("-" * w for w in widths)]
  lines += ["  ".join(c.rjust(w) for c, w in zip(b, widths)) for b in body]
  return "\n".join(lines)


RUN_COLUMNS = [("status", "status", "s"), ("end_time", "t_end[s]", ".2f"),
               ("max_abs_psi", "max|psi|[rad]", ".4f"), ("max_abs_u", "max|u|[V]", ".3f"),
               ("rms_theta", "rms e_theta[rad]", ".4f"), ("rms_phi", "rms e_phi[rad]", ".4f"),
               ("solver_failures", "solver fails", "d"),
               ("compute_median_us", "ctrl median[us]", ".1f")]


def _add_run(p: argparse.ArgumentParser) -> None:
  p.add_argument("--controller", default="lqr", help="lqr (default) or mpc")
  p.add_argument("--scenario", default="tilt", help="built-in name or FILE.toml (default tilt)")
  p.add_argument("--Ts", type=float, default=DEFAULT_TS,
                 help=f"control period [s] (default {DEFAULT_TS:g})")
  p.add_argument("--u-limit", type=float, default=None,
                 help="controller's input limit [V] (default: none)")
  p.add_argument("--plant", default="mujoco", help="mujoco (default) or analytic")
  p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
  p.add_argument("--log", metavar="FILE.mcap", help="write the run to an MCAP log")
  p.add_argument("--force", action="store_true", help="let --log replace an existing file")
  add_robot_arguments(p)


def _cmd_run(args) -> int:
  from twsbr_mj import metrics, scenarios, sim
  robot = robot_from_args(args)
  scenario = scenarios.load(args.scenario)
  controller = make_controller(args.controller, robot.params, Ts=args.Ts, u_limit=args.u_limit)
  plant = sim.make_plant(robot, args.plant)
  sim.compute_n_steps(args.Ts, robot.timestep)  # fail before any output
  observers = []
  logger = None
  if args.log:
    if Path(args.log).exists() and not args.force:
      # a typo such as --log README.md must not destroy a file
      raise UsageError(f"--log {args.log!r} exists; pass --force to replace it")
    try:
      from twsbr_mj.log.writer import McapLogger
    except ImportError:
      raise UsageError("--log is not available in this build") from None
    logger = McapLogger(args.log, robot=robot, controller=controller, scenario=scenario)
    observers.append(logger)
  try:
    ep = sim.run(robot, controller, scenario, plant=plant, observers=observers,
                 stop=getattr(logger, "stop_requested", None))
  finally:
    if logger is not None:
      logger.close()
  m = metrics.metrics_of(ep, u_limit=args.u_limit)
  m.update({"scenario": scenario.name, "controller": getattr(controller, "name", args.controller),
            "plant": args.plant, "message": ep.message})
  if args.log:
    m["log"] = str(Path(args.log))
  if args.json:
    print(dumps(m))
  else:
    print(f"{m['controller']} on scenario {scenario.name!r} ({args.plant}): {ep.status.value}"
          + (f" - {ep.message}" if ep.message else ""))
    print(format_table([m], RUN_COLUMNS))
    if m.get("max_abs_u_cmd", 0.0) > robot.params.v_supply:
      print(f"note: the controller commanded up to {m['max_abs_u_cmd']:.3g} V; the motor driver "
            f"saturated at the {robot.params.v_supply:g} V supply (max|u| is what it applied)")
    if args.log:
      print(f"log: {args.log}")
  return EXIT_OK


def _add_params(p: argparse.ArgumentParser) -> None:
  p.add_argument("--json", action="store_true")


def _cmd_params(args) -> int:
  rows = RobotParams.field_table()
  if args.json:
    print(dumps({n: v for n, v, _, _ in rows}))
  else:
    for n, v, unit, doc in rows:
      print(f"{n:9s} {v:<10g} {unit:10s} {doc}")
  return EXIT_OK


def _add_scenarios(p: argparse.ArgumentParser) -> None:
  pass


def _cmd_scenarios(args) -> int:
  from twsbr_mj.scenarios import BUILTIN
  for s in BUILTIN.values():
    print(f"{s.name:10s} {s.duration:5.1f} s  {s.description}")
  return EXIT_OK


COMMANDS: dict[str, tuple[Callable, Callable, str]] = {
    "run": (_add_run, _cmd_run, "run one controller on one scenario and print its metrics"),
    "params": (_add_params, _cmd_params, "print the default robot parameters"),
    "scenarios": (_add_scenarios, _cmd_scenarios, "list the built-in scenarios"),
}


def _register_optional() -> None:
  """Subcommands that live in their own modules (added as they land)."""
  import importlib
  for module in ("twsbr_mj.bench", "twsbr_mj.validate", "twsbr_mj.log.cli"):
    try:
      mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
      if e.name == module:
        continue
      raise
    COMMANDS.update(getattr(mod, "CLI_COMMANDS", {}))


def build_parser() -> argparse.ArgumentParser:
  _register_optional()
  parser = _Parser(prog="twsbr", description="Two-wheeled self-balancing robot benchmark (MuJoCo)")
  sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
  sub.required = True
  for name, (add, _, help_) in COMMANDS.items():
    add(sub.add_parser(name, help=help_, description=help_))
  return parser


def main(argv: list[str] | None = None) -> int:
  parser = build_parser()
  args = parser.parse_args(argv)
  _, handler, _ = COMMANDS[args.command]
  try:
    return handler(args)
  except INPUT_ERRORS as e:
    print(f"twsbr {args.command}: error: {e}", file=sys.stderr)
    return EXIT_USAGE
  except KeyboardInterrupt:
    print(f"twsbr {args.command}: interrupted", file=sys.stderr)
    return 130


if __name__ == "__main__":
  sys.exit(main())
