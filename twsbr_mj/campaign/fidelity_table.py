"""What ``twsbr validate --range`` writes and prints: the rows as Parquet, the
per-check table (worst robot, failures, the most sensitive factors)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
  from twsbr_mj.campaign.fidelity_box import BoxReport

_COLUMNS = ("value", "tolerance")


def write_rows(path: Path, rows: Sequence[dict[str, Any]]) -> Path:
  """``rows`` (one per robot and check) as a Parquet file at ``path``, atomically."""
  import pyarrow as pa
  import pyarrow.parquet as pq

  from twsbr_mj.core import outputs

  names: list[str] = []
  for r in rows:
    names += [k for k in r if k not in names]
  cols = {}
  for n in names:
    values = [r.get(n) for r in rows]
    if n in _COLUMNS or all(isinstance(v, float) or v is None for v in values):
      cols[n] = pa.array([float("nan") if v is None else float(v) for v in values], pa.float64())
    else:
      cols[n] = pa.array(values)
  with outputs.replacing("--out", path, force=True) as tmp:
    pq.write_table(pa.table(cols), tmp, compression="zstd")
  return Path(path)


def _fmt(v: float | None) -> str:
  if v is None:
    return "-"
  return f"{v:.3g}" if 1e-2 <= abs(v) < 1e4 else f"{v:.2e}"


def _sensitive(sens: dict[str, float] | None, k: int = 2) -> str:
  if not sens:
    return "-"
  top = sorted(sens.items(), key=lambda kv: -abs(kv[1]))[:k]
  return ", ".join(f"{f} {b:+.2f}" for f, b in top)


def format_box(report: BoxReport, out: Path | None = None) -> str:
  """The table: one line per check, its worst value and robot, how many robots
  fail it, and its two most sensitive factors (decades of error from the box's
  middle to the factor's upper end)."""
  from twsbr_mj.core.tables import format_table, left_column

  d = report.as_dict()
  box = ", ".join(f"{f} [{lo:.4g}, {hi:.4g}]" for f, (lo, hi) in report.ends.items())
  head = [
    f"twsbr validate --range {report.spec}: {d['corners']} corners + {d['samples']} samples of the box {box}",
  ]
  if report.physics:
    from twsbr_mj.fidelity.validate import describe_physics

    head.append(f"physics: {describe_physics(report.physics)}")
  if report.left_out:
    head.append(f"left out (not robot parameters): {', '.join(report.left_out)}")
  rows = [
    {
      "check": c["check"],
      "name": c["name"],
      "worst": _fmt(c["worst"]),
      "tolerance": _fmt(c["tolerance"]),
      "unit": c["unit"],
      "failed": f"{c['failed']}/{c['robots']}",
      "robot": c["worst_robot"]["label"],
      "sensitivity": _sensitive(c["sensitivity"]),
    }
    for c in d["checks"]
  ]

  def left(key: str, head: str) -> tuple[str, str, str]:
    return left_column(rows, key, head)

  columns = [
    left("check", "line"),
    left("name", "check"),
    ("worst", "worst", "s"),
    ("tolerance", "tolerance", "s"),
    left("unit", "unit"),
    ("failed", "failed", "s"),
    left("robot", "worst robot"),
    left("sensitivity", "most sensitive (log10 error per half-range)"),
  ]
  lines = head + [line.rstrip() for line in format_table(rows, columns).splitlines()]
  for e in d["errors"]:
    lines.append(f"ERROR: {e['label']}: {e['detail']}")
  failed = [c for c in d["checks"] if c["failed"]]
  verdict = (
    f"PASS: every check within tolerance on all {d['robots']} robots"
    if report.passed
    else f"FAIL: {len(failed)} checks fail on some robot"
    + (f"; {len(d['errors'])} robots could not be built" if d["errors"] else "")
  )
  lines.append(f"{verdict} ({report.wall_s:.1f} s on {report.workers} workers)")
  if out is not None:
    lines.append(f"rows: {out / 'rows.parquet'}; report: {out / 'report.json'}")
  return "\n".join(lines)
