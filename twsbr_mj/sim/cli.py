"""``twsbr run`` and ``twsbr scenarios``: their options and handlers.

Building the options imports nothing heavy; the handlers import the runner,
the plants and, for ``--log`` / ``--live``, the log room when they run.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from twsbr_mj.cli.exits import EXIT_FAIL, EXIT_OK
from twsbr_mj.cli.options import (
  DEFAULT_LIVE_PORT,
  add_control_arguments,
  add_live_arguments,
  add_robot_arguments,
  add_sensing_arguments,
  live_speed,
  loop_from_args,
  make_controller,
  mpc_options,
  robot_from_args,
)
from twsbr_mj.core import outputs
from twsbr_mj.core.errors import UsageError
from twsbr_mj.core.jsonio import dumps
from twsbr_mj.core.tables import RUN_COLUMNS, format_table

# handler -> the modules the command line imports before it runs, in a window where a
# Ctrl-C is kept rather than raised inside an extension's initialisation (twsbr_mj.cli.main)
PRELOAD = {"run": ("twsbr_mj.sim.runner", "twsbr_mj.sim.scenarios")}


def add_arguments(p: argparse.ArgumentParser) -> None:
  """``twsbr run``'s options."""
  add_control_arguments(p)
  p.add_argument("--scenario", default="tilt", help="built-in name or FILE.toml (default tilt)")
  p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
  p.add_argument("--log", metavar="FILE.mcap", help="write the run to an MCAP log")
  p.add_argument("--force", action="store_true", help="let --log replace an existing file")
  add_live_arguments(p)
  add_sensing_arguments(p)
  p.add_argument(
    "--compensate-delay",
    action="store_true",
    help="predict the state over --delay with the nominal model and the held input, and "
    "control that (twsbr_mj.controllers.delay)",
  )
  add_robot_arguments(p)


def _plan(args) -> dict[str, Any]:
  """Everything the run needs, each option checked, before a file or a port is opened."""
  from twsbr_mj.sim import runner, scenarios

  if (args.realtime or args.speed is not None or args.port != DEFAULT_LIVE_PORT) and not args.live:
    raise UsageError("--realtime, --speed and --port go with --live")
  if args.log is not None:  # "" too: a log asked for and not named is refused, not skipped
    from twsbr_mj.log.lifecycle import PART_SUFFIX

    # a device, a FIFO or a folder is refused even with --force; so is a name
    # too long for its .part: before the run, with one line
    outputs.check_file("--log", args.log, force=args.force, reserve=len(PART_SUFFIX))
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
    policy=args.policy,
  )
  plant = runner.make_plant(robot, args.plant)
  loop = loop_from_args(args, robot.params)
  if getattr(args, "compensate_delay", False):
    from twsbr_mj.controllers.delay import DelayCompensated

    controller = DelayCompensated(controller, robot.params, delay=loop.delay)
  if loop.sensing.measurements:
    plant.use_sensors(loop.sensing.measurements)  # refuses what this plant cannot measure
  run = runner.plan(robot, controller, scenario, plant=plant, **loop.kwargs())  # checked once, here
  return {
    "robot": robot,
    "scenario": scenario,
    "controller": controller,
    "plant": plant,
    "loop": loop,
    "run": run,
  }


def _open_outputs(args, robot):
  """(logger, live server): the log file and the live stream asked for, or None."""
  logger = live = None
  if args.live:
    from twsbr_mj.log.live import LiveServer

    live = LiveServer(port=args.port)  # a taken port: one line, exit 2, before any file
  if args.log is not None or live is not None:
    from twsbr_mj.log.writer import McapLogger

    # refuses an existing file without --force: a typo such as --log README.md destroys nothing
    try:
      logger = McapLogger(
        args.log,
        robot=robot,
        force=args.force,
        option="--log",
        **(live.logger_options() if live is not None else {}),
      )
    except BaseException:
      if live is not None:
        live.stop()
      raise
  return logger, live


def _summary(rec, plan: dict, logger) -> dict[str, Any]:
  """The metrics of the run, with what it ran and, when sensed, how well it estimated."""
  loop = plan["loop"]
  m = rec.metrics()
  m.update(
    {
      "scenario": plan["scenario"].name,
      "controller": rec.settings.controller_name,
      "plant": rec.settings.plant,
    }
  )
  if rec.settings.n_meas or loop.delay:
    from twsbr_mj.sensing.quality import estimation_error

    m.update(
      {
        "sensing": loop.sensing.name,
        "estimator": loop.estimator_name,
        "delay": loop.delay,
        "seed": rec.settings.sensing.get("seed"),
        **estimation_error(rec),
      }
    )
  if logger is not None:
    m["log"] = str(logger.written)
  return m


def _print_table(m: dict[str, Any], rec, plan: dict, logger) -> None:
  print(
    f"{m['controller']} on scenario {plan['scenario'].name!r} ({m['plant']}): {rec.status.value}"
    + (f" - {rec.message}" if rec.message else "")
  )
  print(format_table([m], RUN_COLUMNS))
  if rec.settings.n_meas:
    rms, mx = m["psi_est_rms"], m["psi_est_max"]
    shown = "no instant after 1 s" if rms is None else f"RMS {rms:.2e} rad, max {mx:.2e} rad"
    print(
      f"sensing {m['sensing']}, estimator {m['estimator']}, seed {m['seed']}, delay "
      f"{m['delay']:g} s: pitch estimation error after 1 s {shown}"
    )
  elif plan["loop"].delay:
    print(f"delay {plan['loop'].delay:g} s")
  if m["supply_saturated"]:
    print(
      f"note: the controller commanded up to {m['max_abs_u_cmd']:.3g} V; the motor driver "
      f"saturated at the {rec.settings.v_supply:g} V supply (max|u| is what it applied)"
    )
  if logger is not None:
    print(f"log: {logger.written}" + (" (incomplete: it could not be written)" if logger.write_error else ""))


def run(args) -> int:
  """``twsbr run``: exit 0 whatever the episode's status (a fall is a result);
  1 when the run completed but its log could not be written (a full disk:
  the metrics are printed, then one line naming the ``.part`` kept)."""
  from twsbr_mj.sim import runner
  from twsbr_mj.sim.interrupt import StopOnSignal

  plan = _plan(args)  # everything the run will refuse is refused before a log file exists
  logger, live = _open_outputs(args, plan["robot"])
  observers: list = [] if logger is None else [logger]
  if live is not None:
    from twsbr_mj.log.live import Pacer

    live.follow(logger)
    observers.append(Pacer(live_speed(args)))
    print(f"live: {live.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr, flush=True)
  # the handlers stay until the log is closed and the server stopped: a Ctrl-C
  # that comes as the run ends lets the log complete, then exits 130
  with StopOnSignal() as stop:
    try:
      rec = runner.execute(plan["run"], observers=observers, stop=stop)
    finally:
      try:
        if logger is not None:
          logger.close()
      finally:
        if live is not None:
          live.stop()
  if logger is not None and logger.path is None:
    logger = None  # streamed only: no file to name
  m = _summary(rec, plan, logger)
  if args.json:
    print(dumps(m))
  else:
    _print_table(m, rec, plan, logger)
  failed = logger.write_error if logger is not None else None
  if failed is not None:
    sys.stdout.flush()  # the table first, then the line that says what became of the log
    print(f"twsbr run: error: {' '.join(str(failed).splitlines())}", file=sys.stderr)
  if stop.signal is not None:
    print(f"twsbr run: interrupted by {stop.name}", file=sys.stderr)
    return stop.exit_code
  return EXIT_FAIL if failed is not None else EXIT_OK


def add_scenarios_arguments(p: argparse.ArgumentParser) -> None:
  """``twsbr scenarios`` takes no option."""


def run_scenarios(args) -> int:
  """``twsbr scenarios``: one line per built-in scenario."""
  from twsbr_mj.sim.scenarios import BUILTIN

  for s in BUILTIN.values():
    print(f"{s.name:10s} {s.duration:5.1f} s  {s.description}")
  return EXIT_OK
