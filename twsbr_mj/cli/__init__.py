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

from twsbr_mj.cli.exits import EXIT_FAIL, EXIT_INTERRUPTED, EXIT_OK, EXIT_PIPE, EXIT_USAGE
from twsbr_mj.core.errors import InputError

__all__ = ["COMMANDS", "EXIT_FAIL", "EXIT_OK", "EXIT_PIPE", "EXIT_USAGE", "build_parser", "main"]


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


# name -> (add_arguments, handler, help): each command area's cli.py has
# add_arguments(parser) and run(args) (an area with a second command:
# add_NAME_arguments, run_NAME). Named as "module:function", imported only when
# the command is parsed or run: a cli.py imports nothing heavy at module level.
COMMANDS: dict[str, tuple[Callable | str, Callable | str, str]] = {
  "run": (
    "twsbr_mj.sim.cli:add_arguments",
    "twsbr_mj.sim.cli:run",
    "run one controller on one scenario and print its metrics",
  ),
  "params": (
    "twsbr_mj.robot.cli:add_arguments",
    "twsbr_mj.robot.cli:run",
    "print the robot parameters (defaults, or with --params/--set applied)",
  ),
  "scenarios": (
    "twsbr_mj.sim.cli:add_scenarios_arguments",
    "twsbr_mj.sim.cli:run_scenarios",
    "list the built-in scenarios",
  ),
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
    "twsbr_mj.log.cli:add_arguments",
    "twsbr_mj.log.cli:run",
    "recompute the metrics of an MCAP log and write the standard plots",
  ),
  "campaign": (
    "twsbr_mj.campaign.cli:add_arguments",
    "twsbr_mj.campaign.cli:run",
    "robustness campaigns on Dask: run a spec, report it, replay an episode",
  ),
  "recover": (
    "twsbr_mj.log.cli:add_recover_arguments",
    "twsbr_mj.log.cli:run_recover",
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
    return EXIT_INTERRUPTED
