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
A Ctrl-C outside a run's own handler (:mod:`twsbr_mj.sim.interrupt`), while
the options are parsed or the handler's modules import, ends with one line
``twsbr CMD: interrupted`` and exit code 130, whatever exception the import
machinery made of it (pybind11: ``ImportError: initialization failed``), and
even if C code swallowed it (it is remembered: a run that starts after it
stops at once).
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

  def parse_args(self, args=None, namespace=None):
    """As argparse's, but an argument no parser knew is reported by the
    parser of the command it was given to (its usage, the option named and the
    likely one it meant), not by the top-level parser, as argparse does."""
    argv = sys.argv[1:] if args is None else list(args)
    ns, extras = self.parse_known_args(argv, namespace)
    if extras:
      parser = self._given_to(ns, argv, extras)
      parser.error(parser.unrecognized(extras))
    return ns

  def _given_to(self, ns, argv: list[str], extras: list[str]) -> argparse.ArgumentParser:
    """The deepest (sub)command parser chosen in ``ns`` such that every extra
    argument comes after its name on the command line."""
    parser: argparse.ArgumentParser = self
    at = 0
    while True:
      sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
      name = getattr(ns, sub.dest, None) if sub is not None else None
      if sub is None or name not in sub.choices or name not in argv[at:]:
        return parser
      at = argv.index(name, at) + 1
      if any(e not in argv[at:] for e in extras):  # an extra before the command's name
        return parser
      parser = sub.choices[name]

  def unrecognized(self, extras: list[str]) -> str:
    """'unrecognized arguments: ...', with the closest option for a misspelt one."""
    import difflib

    known = [o for a in self._actions for o in a.option_strings if o.startswith("--")]
    hints = []
    for arg in extras:
      option = arg.partition("=")[0]
      close = difflib.get_close_matches(option, known, n=1, cutoff=0.8) if option.startswith("--") else []
      if close:
        hints.append(f"{option}: did you mean {close[0]}?")
    return f"unrecognized arguments: {' '.join(extras)}" + (f" ({'; '.join(hints)})" if hints else "")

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


def _interrupted(e: BaseException) -> bool:
  """True if ``e`` is a Ctrl-C or was raised because of one: a KeyboardInterrupt
  that lands in a C extension's module init (NumPy, MuJoCo, SciPy importing)
  comes out as ``ImportError: initialization failed`` (pybind11) or another
  error with the KeyboardInterrupt as its cause or context."""
  seen: set[int] = set()
  cur: BaseException | None = e
  while cur is not None and id(cur) not in seen:
    if isinstance(cur, KeyboardInterrupt):
      return True
    seen.add(id(cur))
    cur = cur.__cause__ or cur.__context__
  return False


def _on_interrupt(command: str | None) -> int:
  """The one line and exit code 130 of a Ctrl-C outside a run's own handler."""
  # A KeyboardInterrupt that passed through exec() of a string (SciPy's
  # array-API shim does that while it imports) leaves CPython's "unhandled Ctrl-C" flag
  # set, and the interpreter then kills itself with SIGINT at exit instead of
  # exiting 130; evaluating any string clears that flag.
  exec("pass")
  try:
    print(f"twsbr{' ' + command if command else ''}: interrupted", file=sys.stderr)
  except (OSError, ValueError):  # stderr gone too
    pass
  return EXIT_INTERRUPTED


def main(argv: list[str] | None = None) -> int:
  command = None
  try:
    from twsbr_mj.sim.interrupt import RememberCtrlC, pending

    with RememberCtrlC():
      parser = build_parser()
      try:
        args = parser.parse_args(argv)
      except BrokenPipeError:  # --version into a closed pipe
        return _stdout_gone()
      command = args.command
      try:
        code = resolve(COMMANDS[command][1])(args)
        sys.stdout.flush()  # a closed pipe shows here, not at exit
      except InputError as e:
        message = " ".join(str(e).splitlines())
        print(f"twsbr {command}: error: {message}", file=sys.stderr)
        return EXIT_USAGE
      except BrokenPipeError:
        return _stdout_gone()
      if pending() is not None:  # a Ctrl-C whose KeyboardInterrupt some C code swallowed
        return _on_interrupt(command)
      return code
  except KeyboardInterrupt:
    return _on_interrupt(command)
  except Exception as e:
    if _interrupted(e):  # the Ctrl-C came during an import: not a bug
      return _on_interrupt(command)
    raise
