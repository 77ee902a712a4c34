"""The life of a log file: written as NAME.mcap.part, locked while it is written,
renamed to NAME.mcap once the run has finished.

The writer holds an exclusive ``flock`` on its ``.part`` for as long as it
writes, so ``twsbr recover`` can tell a file still being written (refused)
from one left by a killed run (the lock dies with the process).
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from twsbr_mj.core.errors import InputError

PART_SUFFIX = ".part"


class LogWriteError(InputError):
  """The log cannot be written (bad path, a file in the way); one line."""


def part_path(path: str | os.PathLike) -> Path:
  """Where a log is written until it is complete: NAME.mcap -> NAME.mcap.part."""
  p = Path(path)
  return p.with_name(p.name + PART_SUFFIX)


def is_locked(path: str | os.PathLike) -> bool:
  """True while a writer holds the lock on ``path`` (another process or this one)."""
  try:
    fd = os.open(path, os.O_RDONLY)
  except OSError:
    return False
  try:
    fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
  except OSError as e:
    if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
      return True
    raise
  finally:
    os.close(fd)  # closing drops our shared lock, if we got it
  return False


class PartFile:
  """NAME.mcap.part, created exclusively and locked; :meth:`commit` renames it.

  Args:
    path: the final name (NAME.mcap).
    force: allow replacing an existing NAME.mcap (otherwise refused here,
      before any work).
  """

  def __init__(self, path: str | os.PathLike, *, force: bool = False):
    self.path = Path(path)
    self.part = part_path(self.path)
    if not str(path) or self.path.is_dir():
      raise LogWriteError(f"log path {str(self.path)!r} is a directory or empty")
    if self.path.exists() and not force:
      raise LogWriteError(f"log {str(self.path)!r} exists; pass --force to replace it")
    try:
      self.path.parent.mkdir(parents=True, exist_ok=True)
      self._fd = os.open(self.part, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
      how = (
        "is being written by another run" if is_locked(self.part) else "exists (left by an interrupted run?)"
      )
      raise LogWriteError(
        f"{str(self.part)!r} {how}: recover it with 'twsbr recover {self.part}' or delete it"
      ) from None
    except OSError as e:
      raise LogWriteError(f"cannot write log {str(self.part)!r}: {e.strerror or e}") from None
    fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    self.committed = False

  def commit(self) -> Path:
    """The run finished: NAME.mcap.part -> NAME.mcap; the lock is released."""
    os.replace(self.part, self.path)
    self.committed = True
    self.release()
    return self.path

  def release(self) -> None:
    """Drop the lock (the file stays where it is). Safe to call twice."""
    fd, self._fd = getattr(self, "_fd", None), None
    if fd is not None:
      os.close(fd)
