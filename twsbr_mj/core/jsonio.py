"""The one JSON helper of the package (CLI, benchmarks, reports, log metadata).

NumPy scalars and arrays become plain numbers and lists, tuples and sets
lists, anything else its ``str``; :func:`dumps` gives standard JSON for people
and other tools (JSON has no NaN or infinity: non-finite floats become null).
The log's metadata has its own exact encoding (:mod:`twsbr_mj.log.metajson`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any


def json_safe(o: Any) -> Any:
  """``o`` with every value JSON can hold (recursively)."""
  if isinstance(o, float):
    return o if math.isfinite(o) else None
  if isinstance(o, dict):
    return {str(k): json_safe(v) for k, v in o.items()}
  if isinstance(o, (list, tuple)):
    return [json_safe(v) for v in o]
  if isinstance(o, set):
    return [json_safe(v) for v in sorted(o, key=str)]
  if hasattr(o, "tolist"):  # NumPy scalars and arrays
    return json_safe(o.tolist())
  return o


def _plain(o: Any) -> Any:
  """json.dumps ``default``: NumPy to Python, sets to lists, else ``str``."""
  if hasattr(o, "tolist"):
    return o.tolist()
  if isinstance(o, (set, frozenset)):
    return sorted(o, key=str)
  return str(o)


def dumps(o: Any, **kwargs) -> str:
  """Standard JSON (non-finite floats as null)."""
  return json.dumps(json_safe(o), default=_plain, **kwargs)


def write_json(path: str | Path, data: Any, *, option: str = "--out") -> Path:
  """Write ``data`` as indented JSON at ``path`` (its folder created),
  atomically: a temporary file in the folder, then renamed, so a full disk
  leaves the previous file whole; an OSError is one line naming ``option``
  and the path. Returns the path."""
  from twsbr_mj.core import outputs

  with outputs.writing(option, path, force=True) as f:
    f.write(dumps(data, indent=2) + "\n")
  return Path(path)
