"""A one-line progress bar on a terminal: episodes done, falls so far, rate, ETA.

Quiet when the stream is not a TTY (CI logs, pipes) or when asked; the
campaign's summary line is printed either way by the CLI.
"""

from __future__ import annotations

import sys
import time

WIDTH = 24
MIN_INTERVAL = 0.2  # s between redraws


def _duration(s: float) -> str:
  if s != s or s == float("inf"):
    return "--"
  s = int(round(s))
  h, rest = divmod(s, 3600)
  m, sec = divmod(rest, 60)
  return f"{h}h{m:02d}m" if h else (f"{m}m{sec:02d}s" if m else f"{sec}s")


class Progress:
  """Call it as ``progress(done, total, falls)`` (the engine's ``on_progress``).

  The rate and ETA count only the episodes done since the first call (a
  resumed campaign's old rows do not inflate the rate).
  """

  def __init__(self, *, stream=None, enabled: bool | None = None):
    self.stream = stream if stream is not None else sys.stderr
    isatty = getattr(self.stream, "isatty", lambda: False)
    self.enabled = bool(isatty()) if enabled is None else bool(enabled)
    self._t0 = self._start = None
    self._last = 0.0
    self._drawn = False

  def line(self, done: int, total: int, falls: int, now: float | None = None) -> str:
    now = time.monotonic() if now is None else now
    if self._t0 is None:
      self._t0, self._start = now, done
    frac = done / total if total else 1.0
    bar = "#" * int(WIDTH * frac) + "-" * (WIDTH - int(WIDTH * frac))
    ran, dt = done - self._start, now - self._t0
    rate = ran / dt if dt > 0 and ran > 0 else float("nan")
    eta = (total - done) / rate if rate == rate and rate > 0 else float("nan")
    shown_rate = f"{rate:.2f} ep/s" if rate == rate else "-- ep/s"
    return (
      f"[{bar}] {done}/{total} episodes  falls {falls}  {shown_rate}  "
      f"ETA {_duration(eta if done < total else 0.0)}"
    )

  def __call__(self, done: int, total: int, falls: int) -> None:
    now = time.monotonic()
    text = self.line(done, total, falls, now)
    if not self.enabled:
      return
    if done < total and now - self._last < MIN_INTERVAL and self._drawn:
      return
    self._last = now
    self.stream.write("\r" + text + "\x1b[K")
    self.stream.flush()
    self._drawn = True

  def close(self) -> None:
    if self.enabled and self._drawn:
      self.stream.write("\n")
      self.stream.flush()
