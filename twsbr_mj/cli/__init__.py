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

# Only what Python has loaded before any line of ours runs, and two small
# modules of the package: argparse and the rest are imported inside main(),
# where a Ctrl-C is one line and exit 130, not a traceback from an import
import importlib
import os
import sys
from collections.abc import Callable

# the exit codes (twsbr_mj.cli.exits) and InputError are imported inside main(), and
# cli.EXIT_* on first use (__getattr__): a Ctrl-C while this module imports is
# CPython's traceback, so its body imports nothing of the package (#13)

__all__ = ["COMMANDS", "EXIT_FAIL", "EXIT_OK", "EXIT_PIPE", "EXIT_USAGE", "build_parser", "main"]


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
  "train": (
    "twsbr_mj.rl.cli:add_arguments",
    "twsbr_mj.rl.cli:run",
    "train a learned controller: ars, a linear policy by augmented random search on Dask",
  ),
}


def resolve(ref: Callable | str) -> Callable:
  """A function, or the one named by ``"module:function"`` (imported now)."""
  if callable(ref):
    return ref
  module, _, name = ref.partition(":")
  return getattr(importlib.import_module(module), name)


def build_parser():
  """The ``twsbr`` parser (:mod:`twsbr_mj.cli.parser`); each command's arguments
  are added when it is used."""
  from twsbr_mj.cli.parser import build_parser as build

  return build()


def _stdout_gone() -> int:
  """The reader of stdout closed it: stop quietly (see the module's docstring)."""
  from twsbr_mj.cli.exits import EXIT_PIPE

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
  from twsbr_mj.cli.exits import EXIT_INTERRUPTED

  try:
    print(f"twsbr{' ' + command if command else ''}: interrupted", file=sys.stderr)
  except (OSError, ValueError):  # stderr gone too
    pass
  return EXIT_INTERRUPTED


# the commands that draw nothing: their process imports MuJoCo without OpenGL (_gl_off)
HEADLESS = frozenset({"run"})


def _gl_off(command: str | None, argv: list[str] | None) -> bool:
  """Set MUJOCO_GL=disable for the preload's import (True: set here, to be removed).

  Why: with OpenGL on, ``import mujoco`` imports glfw, which starts a Python
  subprocess to read its library's version (~50-80 ms of a 0.4 s ``twsbr
  run``, issue 24), and a HEADLESS command renders nothing. Only in a process
  started as the command (argv None: the console script, ``python -m``),
  before MuJoCo is imported and when MUJOCO_GL is not the user's choice: a
  caller's own process (``main(argv)`` in a test or a notebook) keeps its
  rendering.
  """
  if argv is not None or command not in HEADLESS or "MUJOCO_GL" in os.environ or "mujoco" in sys.modules:
    return False
  os.environ["MUJOCO_GL"] = "disable"
  return True


def main(argv: list[str] | None = None) -> int:
  command = None
  try:
    from twsbr_mj.cli.exits import EXIT_USAGE
    from twsbr_mj.core.errors import InputError
    from twsbr_mj.sim.interrupt import DeferCtrlC, RememberCtrlC, pending

    with RememberCtrlC():
      # the command's own imports (NumPy, SciPy, MuJoCo: its module's PRELOAD)
      # in a window where a Ctrl-C is kept, then acted on, not raised inside them
      with DeferCtrlC():
        parser = build_parser()
        try:
          args = parser.parse_args(argv)
        except BrokenPipeError:  # --version into a closed pipe
          return _stdout_gone()
        command = args.command
        handler = resolve(COMMANDS[command][1])
        preload = getattr(sys.modules.get(getattr(handler, "__module__", "")), "PRELOAD", {})
        gl_off = _gl_off(command, argv)
        try:
          for name in preload.get(getattr(handler, "__name__", ""), ()):
            importlib.import_module(name)
        finally:
          if gl_off:  # read by MuJoCo's import only: no child process inherits it
            os.environ.pop("MUJOCO_GL", None)
      if pending(clear=False) is not None:
        pending()
        return _on_interrupt(command)
      try:
        code = handler(args)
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


def __getattr__(name: str):
  # cli.EXIT_OK and the other exit codes, looked up on first use (see the imports above)
  if name.startswith("EXIT_"):
    from twsbr_mj.cli import exits

    return getattr(exits, name)
  raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
