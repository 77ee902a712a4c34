"""Plain-text result tables, shared by the CLI, the benchmarks and reports."""

from __future__ import annotations

import math

from twsbr_mj.core.metrics import columns


def format_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
  """A plain-text table. columns: (key, header, format spec); a missing or NaN
  value shows as "-"."""

  def cell(row, key, fmt):
    v = row.get(key)
    if v is None:
      return "-"
    if isinstance(v, float) and math.isnan(v):
      return "-"
    try:
      return format(v, fmt)
    except (TypeError, ValueError):
      return str(v)

  body = [[cell(r, k, f) for k, _, f in columns] for r in rows]
  heads = [h for _, h, _ in columns]
  widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(heads)]
  lines = ["  ".join(h.ljust(w) for h, w in zip(heads, widths)), "  ".join("-" * w for w in widths)]
  lines += ["  ".join(c.rjust(w) for c, w in zip(b, widths)) for b in body]
  return "\n".join(lines)


# The metrics table of one run: ``twsbr run`` and ``twsbr report``.
RUN_COLUMNS = columns(
  "status",
  "end_time",
  "max_abs_psi",
  "max_abs_u",
  "rms_theta",
  "rms_phi",
  "solver_failures",
  "compute_median_us",
)


def left_column(rows: list[dict], key: str, head: str) -> tuple[str, str, str]:
  """A :func:`format_table` column of text cells, left-aligned (the table
  right-aligns by default, which suits numbers, not words)."""
  width = max([len(head)] + [len(str(r.get(key, ""))) for r in rows])
  return (key, head, f"<{width}s")
