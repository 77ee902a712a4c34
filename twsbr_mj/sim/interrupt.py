"""Ctrl-C and SIGTERM as a request to stop a run, not a crash.

:class:`StopOnSignal` is owned by whoever drives the runner (the CLI, a
script)::

    with StopOnSignal() as stop:
      rec = sim.run(robot, ctrl, sc, stop=stop)
    if stop.signal is not None:
      ...  # rec.status is INTERRUPTED; exit with stop.exit_code (130 / 143)

The first SIGINT/SIGTERM sets a flag that the runner polls once per control
period (the run ends INTERRUPTED, its record and log complete up to there);
a second one stops at once, as the unhandled signal would
(KeyboardInterrupt / SystemExit(128 + signal)). Outside the main thread
(where Python cannot install handlers) it only polls and never fires.

Before a run's handler is installed (while the command line is parsed and
NumPy, SciPy and MuJoCo import), :class:`RememberCtrlC` keeps Ctrl-C's usual
KeyboardInterrupt but also remembers it: C code that swallows the exception
(a ``hasattr`` from C clears any error) cannot lose it, as the next
:class:`StopOnSignal` takes it over (the run stops at its first poll), and
the command line asks :func:`pending` once the command is done.
"""

from __future__ import annotations

import signal
import threading
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)
_pending: int | None = None  # a SIGINT that RememberCtrlC saw and no StopOnSignal took over


def pending(*, clear: bool = True) -> int | None:
  """The SIGINT :class:`RememberCtrlC` saw since it was installed and that no
  :class:`StopOnSignal` took over (None if none); ``clear``: forget it."""
  global _pending
  sig = _pending
  if clear:
    _pending = None
  return sig


class RememberCtrlC:
  """A context manager: SIGINT still raises KeyboardInterrupt and is also
  remembered (see :func:`pending`). Installed only over Python's default
  handler in the main thread (an ignored SIGINT stays ignored, a caller's
  handler stays); the previous handler is restored on exit."""

  def __init__(self):
    self._previous: object = None
    self._installed = False

  def __enter__(self) -> RememberCtrlC:
    global _pending
    _pending = None
    if threading.current_thread() is threading.main_thread():
      previous = signal.getsignal(signal.SIGINT)
      if previous is signal.default_int_handler:
        self._previous, self._installed = previous, True
        signal.signal(signal.SIGINT, _remember)
    return self

  def __exit__(self, *exc) -> None:
    if self._installed:
      signal.signal(signal.SIGINT, self._previous)  # type: ignore[arg-type]
      self._installed = False


def _remember(signum, frame) -> None:
  global _pending
  _pending = signum
  raise KeyboardInterrupt


class DeferCtrlC:
  """A context manager for a window of imports: a SIGINT in it is only
  remembered (:func:`pending`), not raised, so no KeyboardInterrupt unwinds
  through an extension module's initialisation (MuJoCo's pybind11 turns it
  into ``ImportError: initialization failed``; one through an ``exec`` of a
  string makes CPython kill itself with SIGINT at exit). The caller asks
  :func:`pending` when the window closes. Main thread only, over Python's
  default handler or :class:`RememberCtrlC`'s."""

  def __init__(self):
    self._previous: Any = None
    self._installed = False

  def __enter__(self) -> DeferCtrlC:
    if threading.current_thread() is threading.main_thread():
      previous = signal.getsignal(signal.SIGINT)
      if previous in (signal.default_int_handler, _remember):
        self._previous, self._installed = previous, True
        signal.signal(signal.SIGINT, _keep)
    return self

  def __exit__(self, *exc) -> None:
    if self._installed:
      signal.signal(signal.SIGINT, self._previous)
      self._installed = False


def _keep(signum, frame) -> None:
  global _pending
  _pending = signum


class StopOnSignal:
  """A ``stop`` callable for :func:`twsbr_mj.sim.runner.run` that turns into True
  once SIGINT or SIGTERM arrived; a context manager that installs and
  restores the handlers."""

  def __init__(self):
    self.signal: int | None = None
    self._previous: dict[int, Any] = {}

  def __enter__(self) -> StopOnSignal:
    early = pending()
    if early is not None:  # a Ctrl-C before the run whose KeyboardInterrupt was lost: stop at once
      self.signal = early
    if threading.current_thread() is threading.main_thread():
      for sig in SIGNALS:
        self._previous[sig] = signal.getsignal(sig)
        signal.signal(sig, self._on_signal)
    return self

  def __exit__(self, *exc) -> None:
    self.restore()

  def restore(self) -> None:
    for sig, handler in self._previous.items():
      signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
    self._previous = {}

  def _on_signal(self, signum, frame) -> None:
    if self.signal is not None:  # the second one: stop now
      self.restore()
      if signum == signal.SIGINT:
        raise KeyboardInterrupt
      raise SystemExit(128 + signum)
    self.signal = signum

  def __call__(self) -> bool:
    return self.signal is not None

  @property
  def name(self) -> str | None:
    return None if self.signal is None else signal.Signals(self.signal).name

  @property
  def exit_code(self) -> int:
    """The shell's code for death by this signal: 130 (SIGINT), 143 (SIGTERM)."""
    return 0 if self.signal is None else 128 + int(self.signal)
