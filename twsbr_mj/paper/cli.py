"""``twsbr bench``: its options and handler (the study itself: :mod:`twsbr_mj.paper.study`).

Kept apart from :mod:`twsbr_mj.paper.study`, which imports NumPy, MuJoCo and the
controllers, so that registering the command (``twsbr --help``) imports none
of them. The output folders and plant names are defined here and imported by
:mod:`twsbr_mj.paper.study`; an output folder that is a file is refused while the
arguments are parsed, before anything heavy is imported.
"""

from __future__ import annotations

import argparse

from twsbr_mj.cli.options import (
  PLANTS,
  Checked,
  add_comma_list,
  add_robot_arguments,
  add_sensing_arguments,
  robot_from_args,
)
from twsbr_mj.core.choices import PAPER_OUT, SWEEP_OUT
from twsbr_mj.core.outputs import folder_option, output_dir

DEFAULT_OUT, DEFAULT_SWEEP_OUT = PAPER_OUT, SWEEP_OUT

__all__ = ["DEFAULT_OUT", "DEFAULT_SWEEP_OUT", "PLANTS", "add_arguments", "run"]


# handler -> the modules the command line imports before it runs, in a window where a
# Ctrl-C is kept rather than raised inside an extension's initialisation (twsbr_mj.cli.main)
PRELOAD = {"run": ("twsbr_mj.paper.study",)}


def add_arguments(p: argparse.ArgumentParser) -> None:
  """``twsbr bench paper`` and ``twsbr bench sweep`` with their options."""
  sub = p.add_subparsers(dest="bench", metavar="BENCH", parser_class=type(p))
  sub.required = True
  paper = sub.add_parser(
    "paper",
    help="the paper's two cases: tables, JSON, PNG figures, logs",
    description="the paper's two cases: tables, JSON, PNG figures, logs",
  )
  paper.add_argument(
    "--out",
    default=str(DEFAULT_OUT),
    action=Checked,
    check=folder_option,
    help=f"output folder (default {DEFAULT_OUT})",
  )
  add_comma_list(
    paper, "--plants", PLANTS, default=PLANTS, metavar="PLANT,...", help=f"{', '.join(PLANTS)} (default both)"
  )
  paper.add_argument(
    "--log-dir",
    default=None,
    action=Checked,
    check=folder_option,
    help="folder for one MCAP log per run (default: the output folder)",
  )
  paper.add_argument("--no-log", action="store_true", help="write no MCAP logs")
  paper.add_argument(
    "--policy",
    default=None,
    metavar="FILE",
    help="add a learned policy's row to both cases: a linear policy .npz (twsbr train ars) "
    "or a Stable-Baselines3 .zip",
  )
  paper.add_argument("--no-figures", action="store_true", help="write no PNG figures")
  # --sensing nxt: every run through the sensors and an estimator (rows labelled;
  # default output folder out/paper_nxt)
  add_sensing_arguments(paper)
  add_robot_arguments(paper)
  sweep = sub.add_parser(
    "sweep",
    help="horizons and pulse amplitude: largest pulse survived",
    description="horizons and pulse amplitude: largest pulse survived",
  )
  sweep.add_argument(
    "--out",
    default=str(DEFAULT_SWEEP_OUT),
    action=Checked,
    check=folder_option,
    help=f"output folder (default {DEFAULT_SWEEP_OUT})",
  )
  sweep.add_argument("--smoke", action="store_true", help="a few runs only (CI)")
  add_robot_arguments(sweep)


def _check_policy(path: str, params) -> None:
  """The policy file loads (one line naming --policy if it does not), before any run."""
  from twsbr_mj.controllers.policy import PolicyController
  from twsbr_mj.core.errors import InputError, UsageError

  try:
    PolicyController(params, policy=path)
  except InputError as e:
    raise UsageError(f"--policy {path!r}: {e}") from None


def run(args) -> int:
  """``twsbr bench paper|sweep`` (options: :func:`add_arguments`)."""
  from twsbr_mj.paper.study import run_paper, run_sweep

  robot = robot_from_args(args)
  if args.bench == "paper":
    plants = args.plants
    loop = None
    if args.sensing.strip().lower() != "ideal" or args.delay or args.estimator not in (None, "none"):
      from twsbr_mj.cli.options import loop_from_args

      setup = loop_from_args(args, robot.params)
      loop = setup.kwargs()
      if args.out == str(DEFAULT_OUT):  # never overwrite the ideal study's folder by default
        tail = f"_delay{setup.delay:g}" if setup.delay else ""
        args.out = str(DEFAULT_OUT.parent / f"paper_{setup.sensing.name}{tail}")
    out = output_dir("--out", args.out)  # checked before any work
    log_dir = None if args.no_log else output_dir("--log-dir", args.log_dir) if args.log_dir else out
    if args.policy is not None:
      _check_policy(args.policy, robot.params)
    run_paper(
      out=out,
      robot=robot,
      plants=plants,
      figures=not args.no_figures,
      log_dir=log_dir,
      loop=loop,
      policy=args.policy,
    )
    return 0
  run_sweep(out=output_dir("--out", args.out), robot=robot, smoke=args.smoke)
  return 0
