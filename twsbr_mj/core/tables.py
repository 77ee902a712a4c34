"""Plain-text result tables, shared by the CLI, the benchmarks and reports."""

from __future__ import annotations

import math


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
RUN_COLUMNS = [
  ("status", "status", "s"),
  ("end_time", "t_end[s]", ".2f"),
  ("max_abs_psi", "max|psi|[rad]", ".4f"),
  ("max_abs_u", "max|u|[V]", ".3f"),
  ("rms_theta", "rms e_theta[rad]", ".4f"),
  ("rms_phi", "rms e_phi[rad]", ".4f"),
  ("solver_failures", "solver fails", "d"),
  ("compute_median_us", "ctrl median[us]", ".1f"),
]
