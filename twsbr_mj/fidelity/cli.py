"""``twsbr validate``: its options and handler (the checks: :mod:`twsbr_mj.fidelity.validate`).

Building the options (``twsbr validate --help`` too) imports neither MuJoCo nor
SciPy: the checks are imported when the command runs.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from twsbr_mj.cli.options import (
  Checked,
  add_cluster_arguments,
  add_comma_list,
  add_robot_arguments,
  check_cluster,
  parse_assignments,
  robot_from_args,
  sim_options_given,
)
from twsbr_mj.core import choices, validators
from twsbr_mj.core.errors import UsageError
from twsbr_mj.core.jsonio import dumps
from twsbr_mj.core.outputs import folder_option
from twsbr_mj.fidelity.validate import DEFAULT_OUT

# handler -> the modules the command line imports before it runs, in a window where a
# Ctrl-C is kept rather than raised inside an extension's initialisation (twsbr_mj.cli.main)
PRELOAD = {"run": ("twsbr_mj.fidelity.checks",)}
RANGE_OUT = "out/validate/range"  # + "-NAME"


def _samples(name: str, value) -> int:
  return validators.positive_int(name, value, minimum=0, error=UsageError)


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
    help=f"folder for the overlay plots (default {DEFAULT_OUT}); with --range: for the rows and the "
    f"report (default {RANGE_OUT}-NAME)",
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
    "--contact-timeconst",
    type=float,
    metavar="S",
    help="solref time constant of the wheel-floor contact [s] "
    f"(default {choices.DEFAULT_CONTACT_TIMECONST:g})",
  )
  box = p.add_argument_group("across a campaign's robots (--range)")
  box.add_argument(
    "--range",
    metavar="SPEC|NAME",
    default=None,
    help="check every corner of this campaign's robot-factor box and its first --samples robots, "
    "on Dask (e.g. --range robustness)",
  )
  box.add_argument(
    "--samples",
    type=int,
    default=None,
    action=Checked,
    check=_samples,
    help="with --range: how many of the campaign's sampled robots to check besides the corners "
    "(default: the campaign's samples)",
  )
  add_cluster_arguments(box, what="check")


def run(args) -> int:
  """``twsbr validate``: exit 0 when every check passes, 1 otherwise."""
  from twsbr_mj.fidelity.checks import select

  # every option before any work: a typo must not cost the seconds the checks take
  # (--out is checked while parsing; validate() makes sure it can be written to before the checks)
  lines = args.lines
  if lines is not None:
    select(lines, name="--lines")
  if args.range is not None:
    return _run_range(args, lines)
  for option, given in (
    ("--samples", args.samples is not None),
    ("--workers", args.workers is not None),
    ("--scheduler", args.scheduler is not None),
  ):
    if given:
      raise UsageError(f"{option} applies to --range only")
  overrides = parse_assignments(args.analytic_set, "--analytic-set")
  robot = robot_from_args(args)  # --contact-timeconst included
  ap = robot.params.replace(**overrides) if overrides else None
  from twsbr_mj.fidelity.validate import format_report, validate

  report = validate(params=robot.params, analytic_params=ap, options=robot.options, out=args.out, lines=lines)
  if args.json:
    print(dumps(report.as_dict()))
  else:
    print(format_report(report))
  return report.exit_code


def range_physics(physics: Mapping[str, Any], args: argparse.Namespace) -> dict[str, Any]:
  """The SimOptions fields of a ``--range`` run: the campaign's own plant (its
  ``[physics]``, resolved), with the options given on the command line over it."""
  return {**physics, **sim_options_given(args)}


def _run_range(args, lines) -> int:
  """``twsbr validate --range``: the checks across a campaign's box
  (:mod:`twsbr_mj.campaign.fidelity_box`)."""
  import sys

  from twsbr_mj.campaign import fidelity_box
  from twsbr_mj.campaign import spec as specs
  from twsbr_mj.campaign.fidelity_table import format_box, write_rows
  from twsbr_mj.core import outputs
  from twsbr_mj.core.jsonio import write_json

  check_cluster(args)
  for option, given in (
    ("--analytic-set", bool(args.analytic_set)),
    ("--params", args.params is not None),
    ("--set", bool(args.set)),
  ):
    if given:
      raise UsageError(f"{option} does not apply with --range: the campaign's factors set the robots")
  spec = specs.load(args.range)
  samples = spec.samples if args.samples is None else args.samples
  out = outputs.output_dir("--out", args.out if args.out != DEFAULT_OUT else f"{RANGE_OUT}-{spec.name}")
  robot_from_args(args)  # the physics options given, checked on the nominal robot
  options = range_physics(spec.physics, args)
  quiet = args.json or not sys.stderr.isatty()

  def progress(done: int, total: int) -> None:
    if not quiet:
      print(f"\rtwsbr validate --range: {done}/{total} tasks", end="", file=sys.stderr, flush=True)

  report = fidelity_box.run(
    spec,
    samples=samples,
    lines=lines,
    options=options,
    workers=args.workers,
    scheduler=args.scheduler,
    on_progress=progress,
  )
  if not quiet:
    print(file=sys.stderr)
  write_rows(out / "rows.parquet", report.rows)
  write_json(out / "report.json", report.as_dict())
  if args.json:
    print(dumps(report.as_dict()))
  else:
    print(format_box(report, out))
  return report.exit_code
