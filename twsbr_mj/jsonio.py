"""JSON output shared by the CLI, the benchmarks and the validation report.

JSON has no NaN or infinity: non-finite floats become null. NumPy scalars and
arrays become plain numbers and lists.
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
  if hasattr(o, "tolist"):  # NumPy scalars and arrays
    return json_safe(o.tolist())
  return o


def dumps(o: Any, **kwargs) -> str:
  return json.dumps(json_safe(o), **kwargs)


def write_json(path: str | Path, data: Any) -> Path:
  """Write ``data`` as indented JSON, creating the folder; returns the path."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  path.write_text(dumps(data, indent=2) + "\n")
  return path
