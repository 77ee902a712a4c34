"""Results of deterministic designs kept on disk, bit for bit, between processes.

Why (issue 24): a ``twsbr run`` designs its controller in a new process each
time, and SciPy's linear algebra costs ~0.3 s to import for ~1 ms of work
(``scipy.linalg`` clones NumPy's namespace and parses its docstrings on
import); a campaign's robust gain takes ~5 s in every process that designs it.
A stored result is the arrays the computation returned (``.npz``, loaded
without pickle), so a hit gives the same floats as computing.

The key is a SHA-256 of the computation's name, its inputs (dtype, shape and
bytes of every array; exact values of every number), and what could change
its floats: NumPy's and SciPy's versions, the CPU (OpenBLAS picks its kernels
by it), the Python version and the source of the rooms a design runs
(``core``, ``robot``, ``controllers``: by the package's layering they hold all
the code a controller design can call). An edit of any of those files makes
every entry a miss. Only computations that return without an exception or a
warning, and arrays in C or Fortran order (the file keeps which), are stored;
warnings pass through on a miss.

:func:`arrays` with ``first_calls=True`` (the library routines of
:mod:`.lazy_linalg` and :mod:`twsbr_mj.controllers.dare`) looks a name up only
until its first miss in the process: the disk stands in for the import, and
once the process has paid it, computing is cheaper than a file. That also
bounds what a process writes: one entry per name. With ``first_calls=False``
(a design of seconds) every call looks up.

Where: ``$TWSBR_CACHE_DIR``, else ``$XDG_CACHE_HOME/twsbr-mj``, else
``~/.cache/twsbr-mj``; ``TWSBR_CACHE_DIR=off`` turns the cache off. At most
:data:`MAX_ENTRIES` files (the least recently used go first). Writes are
atomic (a temporary file renamed), so processes may share the directory; a
file that cannot be read or written is a miss, never an error.
"""

from __future__ import annotations

import functools
import hashlib
import os
import platform
import sys
import warnings
import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

ENV = "TWSBR_CACHE_DIR"
FORMAT = 1  # of the key and the file: a change makes every old entry a miss
MAX_ENTRIES = 256
# the rooms whose source enters every key (their imports stay within them, tests/test_layering.py)
ROOMS = ("core", "robot", "controllers")
_FILE_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)

_missed: set[str] = set()  # names with first_calls=True that have missed in this process


def directory() -> Path | None:
  """The cache directory (module docstring), or None when the cache is off."""
  where = os.environ.get(ENV)
  if where is not None:
    return None if where.strip().lower() in ("off", "") else Path(where)
  base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
  return Path(base) / "twsbr-mj"


def arrays(
  name: str,
  inputs: Iterable[Any],
  compute: Callable[[], Iterable[Any]],
  *,
  first_calls: bool = True,
) -> tuple[np.ndarray, ...]:
  """``compute()``'s results as arrays, from the disk when a call of ``name``
  with the same ``inputs`` stored them (module docstring).

  ``inputs``: arrays, numbers, strings, None and tuples of them: everything
  ``compute`` depends on besides the code and the libraries. Exceptions of
  ``compute`` pass through (nothing is stored).
  """
  where = directory()
  if where is None or (first_calls and name in _missed):
    return _as_arrays(compute())
  try:
    path = where / f"{_key(name, inputs)}.npz"
  except OSError:  # the package's source unreadable (a zip import): no key, no cache
    return _as_arrays(compute())
  hit = _load(path)
  if hit is not None:
    return hit
  if first_calls:
    _missed.add(name)
  with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    out = _as_arrays(compute())
  for w in caught:  # as if they had not been caught; a result that warned is not stored
    warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
  # a strided view would load contiguous: its layout (hence a later BLAS call's order of
  # operations) would differ from a computed one's, so it is not stored
  if not caught and all(a.flags.c_contiguous or a.flags.f_contiguous for a in out):
    _store(where, path, out)
  return out


def _as_arrays(values: Iterable[Any]) -> tuple[np.ndarray, ...]:
  return tuple(np.asarray(v) for v in values)


def _key(name: str, inputs: Iterable[Any]) -> str:
  h = hashlib.sha256()
  h.update(f"{FORMAT}\0{name}\0".encode())
  h.update(_environment())
  for value in inputs:
    _feed(h, value)
  return h.hexdigest()


def _feed(h, value) -> None:
  """Add ``value`` to the digest, its type and exact value (floats by their hex form)."""
  if value is None or isinstance(value, (bool, int, str)):
    h.update(f"{type(value).__name__}:{value!r};".encode())
  elif isinstance(value, float):
    h.update(f"float:{value.hex()};".encode())
  elif isinstance(value, tuple):
    h.update(f"tuple:{len(value)}(".encode())
    for v in value:
      _feed(h, v)
    h.update(b")")
  else:
    a = np.ascontiguousarray(value)
    if a.dtype.hasobject:
      raise TypeError(f"diskcache: cannot key an object array ({a.dtype})")
    h.update(f"array:{a.dtype.str}:{a.shape};".encode())
    h.update(a.tobytes())


@functools.cache
def _environment() -> bytes:
  """What besides the inputs could change a result's floats (module docstring)."""
  h = hashlib.sha256()
  h.update(f"numpy {np.__version__}\0python {sys.version_info[:2]}\0{platform.machine()}\0".encode())
  h.update(_scipy_version())
  h.update(_cpu())
  package = Path(__file__).resolve().parents[1]
  for room in ROOMS:
    folder = package / room
    for file in sorted(os.listdir(folder)):
      if file.endswith(".py"):
        h.update(f"{room}/{file}\0".encode())
        h.update((folder / file).read_bytes())
  return h.digest()


def _scipy_version() -> bytes:
  """scipy/version.py's text (version and git revision), without importing SciPy
  (``import scipy`` alone costs ~15 ms)."""
  for entry in sys.path:
    try:
      return Path(entry or ".", "scipy", "version.py").read_bytes()
    except OSError:
      continue
  return b"no scipy"


def _cpu() -> bytes:
  """The CPU's model and flags (Linux), else the processor's name."""
  try:
    with open("/proc/cpuinfo", "rb") as f:
      lines = f.read().split(b"\n\n", 1)[0].splitlines()
  except OSError:
    return platform.processor().encode()
  return b"\n".join(line for line in lines if line.startswith((b"model name", b"flags", b"vendor_id")))


def _load(path: Path) -> tuple[np.ndarray, ...] | None:
  """The arrays stored at ``path``, or None (absent, unreadable, damaged)."""
  try:
    with np.load(path, allow_pickle=False) as z:
      out = tuple(z[f"arr_{i}"] for i in range(len(z.files)))
  except _FILE_ERRORS:
    return None
  try:
    os.utime(path)  # recently used: the eviction keeps it
  except OSError:
    pass
  return out


def _store(where: Path, path: Path, out: tuple[np.ndarray, ...]) -> None:
  """Write ``out`` to ``path`` atomically; evict beyond MAX_ENTRIES; never raises for the disk."""
  tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp")
  try:
    where.mkdir(parents=True, exist_ok=True)
    with open(tmp, "wb") as f:
      np.savez(f, *out)
    os.replace(tmp, path)
    _evict(where)
  except OSError:
    try:
      tmp.unlink()
    except OSError:
      pass


def _evict(where: Path) -> None:
  """Delete the least recently used entries while more than MAX_ENTRIES remain."""
  entries = []
  for e in os.scandir(where):
    if e.name.endswith(".npz"):
      try:
        entries.append((e.stat().st_mtime, e.path))
      except OSError:
        continue
  for _, old in sorted(entries)[: max(0, len(entries) - MAX_ENTRIES)]:
    try:
      os.unlink(old)
    except OSError:
      pass
