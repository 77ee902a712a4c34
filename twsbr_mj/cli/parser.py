"""The ``twsbr`` parser: sub-commands whose options are added on first use.

Imported by :func:`twsbr_mj.cli.main` (not at the package's import), so that a
Ctrl-C while argparse imports is handled as one.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from twsbr_mj.cli import COMMANDS, resolve
from twsbr_mj.cli.exits import EXIT_OK, EXIT_USAGE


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
def build_parser() -> argparse.ArgumentParser:
  """The ``twsbr`` parser; each command's arguments are added when it is used."""
  parser = _Parser(prog="twsbr", description="Two-wheeled self-balancing robot benchmark (MuJoCo)")
  parser.add_argument("--version", action=_Version)
  sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
  sub.required = True
  for name, (add, _, help_) in COMMANDS.items():
    sub.add_parser(name, help=help_, description=help_, populate=lambda p, add=add: resolve(add)(p))
  return parser
