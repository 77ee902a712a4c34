"""Every file a command writes goes through here: regular files only, parent
folders checked, atomic replacement, and every ``OSError`` as one line.

* :func:`check_file`: a file about to be written, checked before any work: a
  name (not empty, not too long), a parent that is (or can be) a folder, and,
  if it exists, a *regular* file that ``force`` allows replacing. A device
  (``/dev/null``, ``/dev/full``), a FIFO, a socket, a folder or a symbolic link
  to one of them is never replaced, ``force`` or not.
* :func:`create_new`: a new file, created exclusively (``O_EXCL``).
* :func:`put_in_place`: a complete file moved onto its final name in the same
  folder (``os.replace``; without ``force`` a hard link, so that a file that
  appeared meanwhile is never replaced), the target checked again first.
* :func:`replacing` / :func:`writing`: write to a temporary name in the
  target's folder, then :func:`put_in_place`; the temporary file is removed
  if anything fails.
* :func:`output_dir` / :func:`folder_option`: the folder validators of
  :mod:`twsbr_mj.core.validators`, with the ``OSError`` they may let escape
  (a name too long, a loop of links) turned into the same one line.

Every error is an :class:`~twsbr_mj.core.errors.InputError` (the class given
as ``error``, :class:`~twsbr_mj.core.errors.UsageError` by default) whose
message names the option and the path and, for an OS error, its ``strerror``
(``File name too long``, ``Permission denied``, ``No space left on device``).
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from twsbr_mj.core import validators
from twsbr_mj.core.errors import InputError, UsageError

__all__ = [
  "check_file",
  "create_new",
  "describe",
  "folder_option",
  "kind_of",
  "make_parent",
  "os_error",
  "output_dir",
  "put_in_place",
  "quote",
  "replacing",
  "writing",
]

PathLike = str | os.PathLike
_PATH_SHOWN = 160  # characters of a path quoted in a message (one line, however long the name)


def quote(path: PathLike) -> str:
  """``path`` as a message quotes it: ``repr`` of its text (a non-UTF-8 byte
  shows as ``\\udcff``), cut to a readable length."""
  return validators.show(os.fspath(path) if not isinstance(path, bytes) else os.fsdecode(path), _PATH_SHOWN)


def os_error(option: str, path: PathLike, e: OSError, *, error: type[InputError] = UsageError) -> InputError:
  """The one-line error for ``e`` on ``path``: the option, the path, the strerror."""
  reason = e.strerror or (os.strerror(e.errno) if e.errno else None) or str(e) or type(e).__name__
  return error(f"{option} {quote(path)}: {reason}")


def describe(mode: int) -> str:
  """What a file of st_mode ``mode`` is, for a message ("a folder", "a FIFO", ...)."""
  if stat.S_ISDIR(mode):
    return "a folder"
  if stat.S_ISCHR(mode):
    return "a character device"
  if stat.S_ISBLK(mode):
    return "a block device"
  if stat.S_ISFIFO(mode):
    return "a FIFO"
  if stat.S_ISSOCK(mode):
    return "a socket"
  if stat.S_ISLNK(mode):
    return "a symbolic link"
  return "not a regular file"


def kind_of(option: str, path: PathLike, *, error: type[InputError] = UsageError) -> str | None:
  """None if nothing is at ``path``; "file" for a regular file (or a link to
  one); otherwise what is there ("a folder", "a FIFO", "a broken symbolic
  link", ...). An OSError other than "no such file" is one line."""
  try:
    st = os.lstat(path)
  except (FileNotFoundError, NotADirectoryError):
    return None  # a parent that is a file is refused by make_parent / check_file
  except OSError as e:
    raise os_error(option, path, e, error=error) from None
  if stat.S_ISLNK(st.st_mode):
    try:
      st = os.stat(path)
    except FileNotFoundError:
      return "a broken symbolic link"
    except OSError as e:
      raise os_error(option, path, e, error=error) from None
  return "file" if stat.S_ISREG(st.st_mode) else describe(st.st_mode)


def _not_regular(option: str, path: PathLike, kind: str, error: type[InputError]) -> InputError:
  return error(f"{option} {quote(path)} is {kind}, not a regular file: it is never replaced")


def _name_max(folder: Path) -> int:
  """The longest file name [bytes] the nearest existing folder up from ``folder`` takes."""
  for f in (folder, *folder.parents):
    try:
      return os.pathconf(f, "PC_NAME_MAX")
    except (OSError, ValueError):
      continue
  return 255


def _parent(path: Path) -> Path:
  return path.parent if str(path.parent) else Path(".")


def check_file(
  option: str,
  path: PathLike | None,
  *,
  force: bool = False,
  reserve: int = 0,
  error: type[InputError] = UsageError,
) -> Path:
  """``path`` as a file about to be written, checked before any work (nothing
  is created). Refused, with one line naming ``option`` and the path: an
  empty name, a name longer than the folder takes (with ``reserve`` more bytes,
  e.g. for a ``.part`` suffix), a parent that is not a folder, anything at
  ``path`` that is not a regular file (even with ``force``), and a regular file
  without ``force``."""
  if path is None or not isinstance(path, (str, os.PathLike)) or not os.fspath(path):
    raise error(f"{option} must be a file name, got {validators.show(path)}")
  p = Path(path)
  if p.name in ("", ".", "..") or os.fspath(path).endswith(os.sep):
    raise error(f"{option} {quote(path)} is a folder, not a file name")
  if len(os.fsencode(p.name)) + reserve > _name_max(_parent(p)):
    raise error(f"{option} {quote(path)}: {os.strerror(errno.ENAMETOOLONG)}")
  kind = kind_of(option, p, error=error)
  if kind is not None and kind != "file":
    raise _not_regular(option, p, kind, error)
  if kind == "file" and not force:
    raise error(f"{option} {quote(path)} exists; pass --force to replace it")
  try:
    _folder_checked(option, os.fspath(_parent(p)))
  except OSError as e:
    raise os_error(option, path, e, error=error) from None
  except InputError as e:
    raise error(f"{option} {quote(path)}: {e}") from None
  return p


def make_parent(option: str, path: PathLike, *, error: type[InputError] = UsageError) -> Path:
  """Create the folder of ``path`` if missing; one line if it cannot be."""
  parent = _parent(Path(path))
  try:
    parent.mkdir(parents=True, exist_ok=True)
  except FileExistsError:
    raise error(f"{option} {quote(path)}: {quote(parent)} is not a folder") from None
  except OSError as e:
    raise os_error(option, path, e, error=error) from None
  return parent


def create_new(
  option: str, path: PathLike, *, mode: int = 0o644, error: type[InputError] = UsageError
) -> int:
  """A new file at ``path``, created exclusively and opened for writing; its
  descriptor. ``FileExistsError`` is left to the caller (what is in the way
  decides the message); any other OSError is one line."""
  try:
    return os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY | os.O_CLOEXEC, mode)
  except FileExistsError:
    raise
  except OSError as e:
    raise os_error(option, path, e, error=error) from None


_NO_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK, errno.EXDEV}


def put_in_place(
  option: str,
  src: PathLike,
  dst: PathLike,
  *,
  force: bool,
  appeared: str = "appeared meanwhile; it was not replaced: pass --force to replace it",
  error: type[InputError] = UsageError,
) -> Path:
  """Move the complete file ``src`` onto ``dst`` (the same folder) atomically.
  ``dst`` is checked again first: anything there that is not a regular file
  is never replaced; without ``force`` nor is a regular file (a hard link
  that fails if ``dst`` appeared since it was checked; ``appeared`` ends that
  message). ``src`` is left where it is when refused."""
  kind = kind_of(option, dst, error=error)
  if kind is not None and kind != "file":
    raise _not_regular(option, dst, kind, error)
  try:
    if force:
      os.replace(src, dst)
      return Path(dst)
    if kind is not None:
      raise error(f"{option} {quote(dst)} {appeared}")
    try:
      os.link(src, dst)
    except FileExistsError:
      raise error(f"{option} {quote(dst)} {appeared}") from None
    except OSError as e:
      if e.errno not in _NO_LINKS:
        raise
      os.replace(src, dst)  # a file system without hard links: checked just above
      return Path(dst)
    os.unlink(src)
  except InputError:
    raise
  except OSError as e:
    raise os_error(option, dst, e, error=error) from None
  return Path(dst)


def _temp_name(path: Path) -> Path:
  """A fresh hidden name in ``path``'s folder, short whatever ``path``'s name,
  with its suffix (matplotlib chooses the format by it)."""
  suffix = path.suffix if len(path.suffix) <= 16 else ""
  return path.with_name(f".{path.stem[:32]}.{os.urandom(4).hex()}.tmp{suffix}")


@contextlib.contextmanager
def replacing(
  option: str,
  path: PathLike,
  *,
  force: bool = False,
  appeared: str = "appeared meanwhile; it was not replaced: pass --force to replace it",
  error: type[InputError] = UsageError,
) -> Iterator[Path]:
  """A temporary path in ``path``'s folder to write the file at; when the
  block ends it is put in place (:func:`put_in_place`, ``appeared`` ending the
  message if ``path`` appeared meanwhile without ``force``); if anything
  raises, the temporary file is removed and ``path`` is untouched. An OSError
  in the block is one line naming ``path``."""
  p = check_file(option, path, force=force, error=error)
  make_parent(option, p, error=error)
  while True:
    tmp = _temp_name(p)
    try:
      os.close(create_new(option, tmp, mode=0o666, error=error))
      break
    except FileExistsError:
      continue
  try:
    try:
      yield tmp
    except OSError as e:
      raise os_error(option, p, e, error=error) from None
    put_in_place(option, tmp, p, force=force, appeared=appeared, error=error)
  finally:
    with contextlib.suppress(OSError):
      os.unlink(tmp)


@contextlib.contextmanager
def writing(
  option: str,
  path: PathLike,
  *,
  force: bool = False,
  mode: str = "w",
  error: type[InputError] = UsageError,
  **open_kwargs: Any,
) -> Iterator[IO[Any]]:
  """:func:`replacing`, with the temporary file open (``open(tmp, mode)``)."""
  with replacing(option, path, force=force, error=error) as tmp:
    try:
      with open(tmp, mode, **open_kwargs) as f:
        yield f
    except OSError as e:
      raise os_error(option, path, e, error=error) from None


def _folder_checked(option: str, value: str) -> str:
  path = Path(value)
  if path.exists() and not path.is_dir():
    raise UsageError(f"{option} {value!r} exists and is not a folder")
  for parent in path.parents:
    if parent.exists():
      if not parent.is_dir():
        raise UsageError(f"{option} {value!r}: {str(parent)!r} is not a folder")
      break
  return value


def folder_option(option: str, value: str) -> str:
  """An output folder given on the command line, checked while parsing (with
  :class:`twsbr_mj.cli.options.Checked`, before the command imports anything
  heavy): a path that is a file, or lies below one, or cannot even be looked
  at (a name too long), is one :class:`UsageError` line. Nothing is created;
  :func:`output_dir` does that when the command starts."""
  try:
    return _folder_checked(option, value)
  except OSError as e:
    raise os_error(option, value, e) from None


def output_dir(option: str, path: PathLike, *, error: type[InputError] = UsageError) -> Path:
  """``path`` as an output folder, checked before any work: created if missing
  and written to once; one line naming ``option`` and the path (``error``) if
  it is not a folder or cannot be created or written to."""
  import tempfile

  p = Path(path)
  try:
    if p.exists() and not p.is_dir():
      raise error(f"{option} {str(p)!r} exists and is not a folder")
    p.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=p):
      pass
  except OSError as e:
    raise error(f"{option} {str(p)!r}: cannot write there: {e.strerror or e}") from None
  return p
