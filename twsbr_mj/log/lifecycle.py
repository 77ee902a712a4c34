"""The life of a log file: written as NAME.mcap.part, locked while it is written,
renamed to NAME.mcap once the run has finished.

The writer holds an exclusive ``flock`` on its ``.part`` for as long as it
writes, so ``twsbr recover`` can tell a file still being written (refused)
from one left by a killed run (the lock dies with the process).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from pathlib import Path

from twsbr_mj.core import outputs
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

  Every path goes through :mod:`twsbr_mj.core.outputs`: NAME.mcap and its
  ``.part`` must be regular files or absent (a device, a FIFO or a folder is
  never replaced, ``force`` or not), their folder a folder, their names short
  enough; each refusal and each OSError is one :class:`LogWriteError` line
  naming ``option`` and the path.

  Args:
    path: the final name (NAME.mcap).
    force: allow replacing an existing regular NAME.mcap (otherwise refused
      here, before any work, and again when the run ends: a file that
      appeared meanwhile is not replaced either).
    option: how the path is named in messages ("log", "--log").
  """

  def __init__(self, path: str | os.PathLike, *, force: bool = False, option: str = "log"):
    self._fd: int | None = None
    self.committed = False
    self.option, self.force = option, force
    self.path = outputs.check_file(option, path, force=force, reserve=len(PART_SUFFIX), error=LogWriteError)
    self.part = part_path(self.path)
    kind = outputs.kind_of(option, self.part, error=LogWriteError)
    if kind is not None and kind != "file":
      raise LogWriteError(f"{option} {outputs.quote(self.part)} is {kind}, not a regular file: remove it")
    outputs.make_parent(option, self.path, error=LogWriteError)
    try:
      self._fd = outputs.create_new(option, self.part, error=LogWriteError)
    except FileExistsError:
      if is_locked(self.part):  # a live log: never advise deleting it
        raise LogWriteError(
          f"{outputs.quote(self.part)} is being written by another run: wait until that run ends "
          f"(it then renames it to {outputs.quote(self.path)}) or stop it first"
        ) from None
      raise LogWriteError(
        f"{outputs.quote(self.part)} exists (left by an interrupted run?): recover it with "
        f"'twsbr recover {self.part}' or delete it"
      ) from None
    try:
      fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
      self.release()
      with contextlib.suppress(OSError):
        os.unlink(self.part)
      raise outputs.os_error(option, self.part, e, error=LogWriteError) from None

  @property
  def fd(self) -> int | None:
    """The open, locked descriptor of the ``.part`` (None once released)."""
    return self._fd

  def commit(self) -> Path:
    """The run finished: NAME.mcap.part -> NAME.mcap; the lock is released.
    Refused (:class:`LogWriteError`, the ``.part`` kept) if something that is
    not a regular file took NAME.mcap meanwhile, or, without ``force``, any
    file did."""
    outputs.put_in_place(
      self.option,
      self.part,
      self.path,
      force=self.force,
      appeared=f"appeared while the run was written; it was not replaced (the run is in {self.part})",
      error=LogWriteError,
    )
    self.committed = True
    self.release()
    return self.path

  def release(self) -> None:
    """Drop the lock (the file stays where it is). Safe to call twice."""
    fd, self._fd = getattr(self, "_fd", None), None
    if fd is not None:
      os.close(fd)
