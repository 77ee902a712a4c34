"""``twsbr validate``: its options and handler (the checks: :mod:`twsbr_mj.fidelity.validate`).

Building the options (``twsbr validate --help`` too) imports neither MuJoCo nor
SciPy: the checks are imported when the command runs.
"""

from __future__ import annotations

import argparse
import dataclasses

from twsbr_mj.cli.options import (
  Checked,
  add_comma_list,
  add_robot_arguments,
  parse_assignments,
  robot_from_args,
)
from twsbr_mj.core.jsonio import dumps
from twsbr_mj.core.outputs import folder_option
from twsbr_mj.fidelity.validate import DEFAULT_OUT

# handler -> the modules the command line imports before it runs, in a window where a
# Ctrl-C is kept rather than raised inside an extension's initialisation (twsbr_mj.cli.main)
PRELOAD = {"run": ("twsbr_mj.fidelity.checks",)}


def add_arguments(p: argparse.ArgumentParser) -> None:
  """``twsbr validate``'s options."""
  p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
  # checked while parsing: a file named here would fail only after every check ran
  p.add_argument(
    "--out",
    default=DEFAULT_OUT,
    metavar="DIR",
    action=Checked,
    check=folder_option,
    help=f"folder for the overlay plots (default {DEFAULT_OUT})",
  )
  add_comma_list(
    p,
    "--lines",
    None,
    default=None,
    metavar="1,2,...",
    help="run only these lines of the table (default: all)",
  )
  # internal: perturb the analytic model only (tests prove that checks fail)
  p.add_argument("--analytic-set", metavar="NAME=VALUE", action="append", default=[], help=argparse.SUPPRESS)
  add_robot_arguments(p)
  p.add_argument(
    "--contact-timeconst", type=float, metavar="S", help="solref time constant of the wheel-floor contact [s]"
  )


def run(args) -> int:
  """``twsbr validate``: exit 0 when every check passes, 1 otherwise."""
  from twsbr_mj.fidelity.checks import select
  from twsbr_mj.robot.mjmodel import RobotModel

  # every option before any work: a typo must not cost the seconds the checks take
  # (--out is checked while parsing; validate() makes sure it can be written to before the checks)
  lines = args.lines
  if lines is not None:
    select(lines, name="--lines")
  overrides = parse_assignments(args.analytic_set, "--analytic-set")
  robot = robot_from_args(args)
  if args.contact_timeconst is not None:
    robot = RobotModel(
      robot.params, dataclasses.replace(robot.options, contact_timeconst=args.contact_timeconst)
    )
  ap = robot.params.replace(**overrides) if overrides else None
  from twsbr_mj.fidelity.validate import format_report, validate

  report = validate(params=robot.params, analytic_params=ap, options=robot.options, out=args.out, lines=lines)
  if args.json:
    print(dumps(report.as_dict()))
  else:
    print(format_report(report))
  return report.exit_code
