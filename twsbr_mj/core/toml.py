"""TOML input, one way everywhere: read a file, check a table's keys, resolve a name.

Every room that takes TOML (robot parameters, scenarios, sensing profiles,
campaign specs) uses these three, so that the same mistake gives the same
one-line message wherever it is made. Each raises the room's own
:class:`~twsbr_mj.core.errors.InputError` subclass, given as ``error``:

- :func:`read_toml`: a file as a dict; a missing, unreadable or invalid file
  names the file (and, for invalid TOML, the line and column);
- :func:`check_keys`: a table whose keys must be among ``allowed``;
  ``WHERE: unknown field 'KEY'; allowed: A, B, C``;
- :func:`resolve`: "a built-in name or a path to a .toml file", with one case
  rule: built-in names match in any case (``TILT``, ``Tilt`` and ``tilt`` are
  one scenario), anything ending in ``.toml`` or existing on disk is a path,
  anything else is refused, listing the built-ins.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from twsbr_mj.core.errors import InputError
from twsbr_mj.core.validators import show


def read_toml(path: str | Path, what: str, error: type[InputError]) -> dict[str, Any]:
  """The TOML file at ``path`` as a dict; any failure raises ``error`` with a
  one-line message starting with ``what`` (e.g. "parameter file 'x.toml'")."""
  try:
    return tomllib.loads(Path(path).read_text())
  except FileNotFoundError:
    raise error(f"{what} does not exist") from None
  except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
    raise error(f"{what} is not valid TOML: {e}") from None
  except OSError as e:  # a directory, no permission, ...
    raise error(f"{what} cannot be read: {e.strerror or e}") from None


def check_keys(where: str, table: Any, allowed: Iterable[str], error: type[InputError]) -> Mapping[str, Any]:
  """``table`` if it is a mapping whose keys are all in ``allowed``; else
  ``error``: "WHERE must be a table, got ..." or "WHERE: unknown field 'KEY';
  allowed: A, B" (the first unknown key, the allowed ones in the order given).
  Keys are matched exactly (TOML keys are case-sensitive)."""
  if not isinstance(table, Mapping):
    raise error(f"{where} must be a table, got {show(table)}")
  names = tuple(allowed)
  for key in table:
    if key not in names:
      raise error(f"{where}: unknown field {show(key)}; allowed: {', '.join(names)}")
  return table


def resolve(
  name_or_path: str | Path,
  builtins: Iterable[str],
  what: str,
  error: type[InputError],
  *,
  base: str | Path | None = None,
) -> str | Path:
  """The built-in ``name_or_path`` names (its key in ``builtins``, spelled as
  there), or the path it names.

  A built-in name matches in any case and with surrounding blanks (``" Tilt"``
  is ``"tilt"``); it wins over a file of the same name. Otherwise a name ending
  in ``.toml`` (any case), or one that exists on disk, is a path, relative to
  ``base`` if given and not absolute (a campaign's files are relative to the
  campaign file); whether the file exists is :func:`read_toml`'s to say. Anything
  else (a blank name too) raises ``error``: "unknown WHAT 'x'; built-in: a, b;
  or give a path to a .toml file".
  """
  names = tuple(builtins)
  text = str(name_or_path)
  wanted = text.strip().lower()
  for key in names:
    if key.lower() == wanted:
      return key
  if wanted:
    path = Path(text)
    if base is not None and not path.is_absolute():
      path = Path(base) / path
    if path.suffix.lower() == ".toml" or _exists(path):
      return path
  raise error(f"unknown {what} {show(text)}; built-in: {', '.join(names)}; or give a path to a .toml file")


def _exists(path: Path) -> bool:
  try:
    return path.exists()
  except (OSError, ValueError):  # a name too long for the file system, a NUL byte
    return False
