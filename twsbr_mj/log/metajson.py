"""Strict JSON text for the log's metadata values, exact for every float.

Every value of every metadata record (and the ``config.json`` attachment) is
standard JSON (RFC 8259: what ``JSON.parse`` and other strict parsers
accept). JSON has no NaN or infinity, so a non-finite float is written as the
one-key object ``{"$float": "NaN"}`` (``"Infinity"``, ``"-Infinity"``);
:func:`loads` turns it back into the float. Finite floats are in repr
precision, so every value round-trips exactly.

Logs written before this format wrote Python's non-standard ``NaN`` /
``Infinity`` tokens; :func:`loads` still reads them (Python's parser accepts
them), so old logs read back exactly as before.
"""

from __future__ import annotations

import json
import math
from typing import Any

FLOAT_TAG = "$float"
_NAMES = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}

__all__ = ["FLOAT_TAG", "dumps", "loads", "strict_loads"]


def _tagged(o: Any) -> Any:
  """``o`` with non-finite floats replaced by their tagged objects (recursively)."""
  if isinstance(o, float):
    if math.isfinite(o):
      return o
    return {FLOAT_TAG: "NaN" if math.isnan(o) else ("Infinity" if o > 0 else "-Infinity")}
  if isinstance(o, dict):
    return {str(k): _tagged(v) for k, v in o.items()}
  if isinstance(o, (list, tuple)):
    return [_tagged(v) for v in o]
  if isinstance(o, (set, frozenset)):
    return [_tagged(v) for v in sorted(o, key=str)]
  if hasattr(o, "tolist"):  # NumPy scalars and arrays
    return _tagged(o.tolist())
  return o


def dumps(o: Any, **kwargs) -> str:
  """Standard JSON of ``o``; non-finite floats as ``{"$float": ...}``, other
  objects JSON cannot hold as their ``str``."""
  return json.dumps(_tagged(o), default=str, allow_nan=False, **kwargs)


def _untag(d: dict) -> Any:
  if len(d) == 1 and FLOAT_TAG in d and d[FLOAT_TAG] in _NAMES:
    return _NAMES[d[FLOAT_TAG]]
  return d


def loads(text: str | bytes) -> Any:
  """The value :func:`dumps` wrote (and old logs' ``NaN``/``Infinity`` tokens)."""
  return json.loads(text, object_hook=_untag)


def _refuse(token: str):
  raise ValueError(f"not standard JSON: {token}")


def strict_loads(text: str | bytes) -> Any:
  """Parse as a strict RFC 8259 parser does (``NaN``, ``Infinity`` refused)."""
  return json.loads(text, parse_constant=_refuse)
