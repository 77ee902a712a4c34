"""``twsbr params``: the robot's parameters, defaults or with --params/--set applied."""

from __future__ import annotations

import argparse

from twsbr_mj.cli.exits import EXIT_OK
from twsbr_mj.cli.options import add_param_arguments, params_from_args
from twsbr_mj.core.jsonio import dumps


def add_arguments(p: argparse.ArgumentParser) -> None:
  """``twsbr params``'s options."""
  p.add_argument("--json", action="store_true", help="print the values as one JSON object {name: value}")
  add_param_arguments(p)


def run(args) -> int:
  """One line per parameter; a changed value is marked ``*`` and followed by its default."""
  params = params_from_args(args)
  values = params.as_dict()
  if args.json:
    print(dumps(values))
    return EXIT_OK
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
