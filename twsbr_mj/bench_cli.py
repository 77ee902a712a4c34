"""The options of ``twsbr bench`` (the command itself is :func:`twsbr_mj.bench._cmd`).

Kept apart from :mod:`twsbr_mj.bench`, which imports NumPy, MuJoCo and the
controllers, so that registering the command (``twsbr --help``) imports none
of them. The output folders and plant names are defined here and imported by
:mod:`twsbr_mj.bench`; an output folder that is a file is refused while the
arguments are parsed, before anything heavy is imported.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from twsbr_mj.cli_args import (PLANTS, Checked, add_robot_arguments, add_sensing_arguments,
                               folder_option)

DEFAULT_OUT = Path("out/paper")
DEFAULT_SWEEP_OUT = Path("out/sweep")

__all__ = ["DEFAULT_OUT", "DEFAULT_SWEEP_OUT", "PLANTS", "add_arguments"]


def add_arguments(p: argparse.ArgumentParser) -> None:
  """``twsbr bench paper`` and ``twsbr bench sweep`` with their options."""
  sub = p.add_subparsers(dest="bench", metavar="BENCH", parser_class=type(p))
  sub.required = True
  paper = sub.add_parser("paper", help="the paper's two cases: tables, JSON, PNG figures, logs",
                         description="the paper's two cases: tables, JSON, PNG figures, logs")
  paper.add_argument("--out", default=str(DEFAULT_OUT), action=Checked, check=folder_option,
                     help=f"output folder (default {DEFAULT_OUT})")
  paper.add_argument("--plants", default=",".join(PLANTS),
                     help=f"comma-separated: {', '.join(PLANTS)} (default both)")
  paper.add_argument("--log-dir", default=None, action=Checked, check=folder_option,
                     help="folder for one MCAP log per run (default: the output folder)")
  paper.add_argument("--no-log", action="store_true", help="write no MCAP logs")
  paper.add_argument("--no-figures", action="store_true", help="write no PNG figures")
  # --sensing nxt: every run through the sensors and an estimator (rows labelled;
  # default output folder out/paper_nxt)
  add_sensing_arguments(paper)
  add_robot_arguments(paper)
  sweep = sub.add_parser("sweep", help="horizons and pulse amplitude: largest pulse survived",
                         description="horizons and pulse amplitude: largest pulse survived")
  sweep.add_argument("--out", default=str(DEFAULT_SWEEP_OUT), action=Checked, check=folder_option,
                     help=f"output folder (default {DEFAULT_SWEEP_OUT})")
  sweep.add_argument("--smoke", action="store_true", help="a few runs only (CI)")
  add_robot_arguments(sweep)
