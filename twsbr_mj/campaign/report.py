"""``twsbr campaign report DIR``: a campaign's rows as statistics a reader can trust.

:func:`summarise` turns the rows (complete or partial campaign) into a
JSON-ready dict; :func:`format_report` prints it as text tables;
:func:`write_report` writes ``DIR/report/summary.json`` (strict JSON:
undefined values are ``null``), ``DIR/report/report.txt`` and the figures
(:mod:`.figures`).

What counts:

* an *outcome* is an episode that ran to its end (``completed``) or fell
  (``fell``); fall rates, violation rates, quantiles and paired comparisons
  are over outcomes only;
* every other status (``invalid``, ``error``, ``diverged``,
  ``controller_error``) is counted per controller and cell in ``status``
  and ``not_outcome``, never silently dropped;
* a violation rate is reported only for a controller that has the bound
  (``u_bound`` / ``psi_bound`` not NaN), over its outcomes (a fall counts:
  it leaves every pitch bound);
* paired comparisons join two controllers' outcomes on the same ``sample``
  in the same ``cell`` (the same robot, initial state and noise).
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from twsbr_mj.campaign import stats
from twsbr_mj.campaign.factors import CampaignError
from twsbr_mj.campaign.schema import factor_columns
from twsbr_mj.core import jsonio
from twsbr_mj.core.tables import format_table

REPORT_DIR = "report"
SUMMARY_FILE = "summary.json"
TEXT_FILE = "report.txt"
FORMAT = "twsbr-campaign-report"
VERSION = 1
OUTCOMES = ("completed", "fell")
VIOLATIONS = (("violates_u", "u_bound"), ("violates_psi_ctrl", "psi_bound"), ("violates_psi", "psi_bound"))
QUANTILE_METRICS = ("max_abs_psi", "max_abs_psi_ctrl", "rms_theta", "abs_final_pos_error_m")
PAIR_ALL_MAX = 4  # every pair up to this many controllers, else each vs the first
SENS_BINS = 4
COLUMNS = (
  "episode",
  "sample",
  "cell",
  "cell_label",
  "controller",
  "scenario",
  "sensing",
  "status",
  "u_bound",
  "psi_bound",
  "violates_u",
  "violates_psi_ctrl",
  "violates_psi",
  "max_abs_psi",
  "max_abs_psi_ctrl",
  "rms_theta",
  "final_pos_error_m",
  "compute_median_us",
  "compute_p99_us",
  "psi_est_rms",
  "psi_est_bias",
)


def _arrays(table) -> dict[str, np.ndarray]:
  """The table's columns as numpy arrays (strings as str arrays), plus
  ``abs_final_pos_error_m`` = |final_pos_error_m| [m] and the masks
  ``_outcome`` (completed or fell) and ``_fell``."""
  import pyarrow as pa

  out = {}
  for name in table.column_names:
    col = table.column(name)
    if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
      out[name] = np.asarray(col.to_numpy(zero_copy_only=False).astype(str))
    else:
      out[name] = col.to_numpy(zero_copy_only=False)
  out["abs_final_pos_error_m"] = np.abs(out["final_pos_error_m"].astype(float))
  out["abs_psi_est_bias"] = np.abs(out["psi_est_bias"].astype(float))
  out["_outcome"] = np.isin(out["status"], OUTCOMES)
  out["_fell"] = out["status"] == "fell"
  return out


def _expected_episodes(identity: dict) -> int:
  n_cells = len(identity.get("scenarios", [])) * len(identity.get("sensing", []))
  for values in identity.get("sweep", {}).values():
    n_cells *= len(values)
  return int(identity.get("samples", 0)) * n_cells * len(identity.get("controllers", []))


def _rate(k: int, n: int) -> dict[str, Any]:
  p, lo, hi = stats.wilson(k, n)
  return {"k": int(k), "n": int(n), "p": p, "lo": lo, "hi": hi}


def _controllers(identity: dict, present) -> list[dict[str, str]]:
  """The spec's controllers in its order (then any in the rows but not the spec)."""
  out = [
    {"key": c["key"], "label": c.get("label", c["key"]), "kind": c.get("kind", "")}
    for c in identity.get("controllers", [])
  ]
  known = {c["key"] for c in out}
  out += [{"key": k, "label": k, "kind": ""} for k in sorted(set(present) - known)]
  return [c for c in out if c["key"] in set(present)]


def _cell_stats(a: dict[str, np.ndarray], sel: np.ndarray) -> dict[str, Any]:
  status = a["status"][sel]
  names, counts = np.unique(status.astype(str), return_counts=True)
  outcome = np.isin(status.astype(str), OUTCOMES)
  fell = status.astype(str) == "fell"
  n_out = int(outcome.sum())
  entry: dict[str, Any] = {
    "episodes": int(sel.sum()),
    "status": {str(k): int(v) for k, v in zip(names, counts)},
    "outcomes": n_out,
    "not_outcome": int(sel.sum()) - n_out,
    "falls": _rate(int(fell.sum()), n_out),
  }
  viol = {}
  for col, bound in VIOLATIONS:
    b = a[bound][sel].astype(float)[outcome]
    has = np.isfinite(b)
    # a controller has the bound if any of its outcomes has it (constant per controller)
    if has.any():
      v = a[col][sel].astype(bool)[outcome][has]
      viol[col] = _rate(int(v.sum()), int(has.sum())) | {"bound": float(b[has][0])}
    else:
      viol[col] = None
  entry["violations"] = viol
  entry["quantiles"] = {m: stats.quantiles(a[m][sel].astype(float)[outcome]) for m in QUANTILE_METRICS}
  cm = a["compute_median_us"][sel].astype(float)[outcome]
  cp = a["compute_p99_us"][sel].astype(float)[outcome]
  entry["compute_us"] = {
    "median_p50": stats.quantile(cm, 0.5),
    "p99_max": float(np.nanmax(cp)) if np.isfinite(cp).any() else math.nan,
  }
  # the pitch estimate's error after 1 s on the completed episodes (a fall's is its fall's);
  # None with the exact state (ideal sensing)
  done = status.astype(str) == "completed"
  rms = a["psi_est_rms"][sel].astype(float)[done]
  entry["estimation"] = (
    {
      "psi_est_rms": stats.quantiles(rms),
      "abs_psi_est_bias": stats.quantiles(a["abs_psi_est_bias"][sel].astype(float)[done]),
    }
    if np.isfinite(rms).any()
    else None
  )
  return entry


def _outcome_by_sample(a, cell: int, key: str) -> dict[int, int]:
  """sample -> row index of controller ``key``'s outcome in ``cell``."""
  sel = np.flatnonzero((a["cell"] == cell) & (a["controller"] == key) & a["_outcome"])
  return {int(a["sample"][i]): int(i) for i in sel}


def _pairs(keys: list[str]) -> list[tuple[str, str]]:
  if len(keys) <= PAIR_ALL_MAX:
    return list(itertools.combinations(keys, 2))
  return [(keys[0], k) for k in keys[1:]]


def summarise(table, record: dict) -> dict[str, Any]:
  """The statistics of a campaign's rows (module docstring for what counts).

  Args:
    table: pyarrow Table of the rows (``dataset.read_rows``), complete or
      partial; its factor columns are named in the ``twsbr.factors``
      metadata or, failing that, derived from the record's identity.
    record: the folder's ``campaign.json`` record (``dataset.read_record``).
  Returns a JSON-ready dict (NaN where undefined; :func:`write_report`
  writes it as strict JSON with null): ``campaign``, ``controllers``,
  ``cells``, ``per_cell``, ``survival``, ``sensitivity``, ``paired``.
  Rates are fractions in [0, 1] with 95 % Wilson intervals; angles in rad,
  positions in m, compute times in us.
  """
  identity = record.get("identity", {})
  sweep_names = list(identity.get("sweep", {}))
  factor_names = _factor_names(table, identity)
  sampled = [n for n in identity.get("factors", {}) if n not in sweep_names]
  a = _arrays(table)
  keys = [c["key"] for c in _controllers(identity, set(a["controller"].tolist()))]
  controllers = _controllers(identity, set(keys))
  cells = []
  for c in sorted(set(int(v) for v in a["cell"])):
    i = int(np.flatnonzero(a["cell"] == c)[0])
    sw = {n: float(a[col][i]) for n, col in zip(sweep_names, factor_columns(sweep_names)) if col in a}
    cells.append(
      {
        "cell": c,
        "label": str(a["cell_label"][i]),
        "scenario": str(a["scenario"][i]),
        "sensing": str(a["sensing"][i]),
        "sweep": sw,
      }
    )
  statuses = np.unique(a["status"].astype(str), return_counts=True) if table.num_rows else ([], [])
  expected = _expected_episodes(identity)
  summary: dict[str, Any] = {
    "format": FORMAT,
    "version": VERSION,
    "campaign": {
      "name": identity.get("name", ""),
      "description": identity.get("description", ""),
      "digest": record.get("digest", ""),
      "samples": identity.get("samples"),
      "seed": identity.get("seed"),
      "smoke": identity.get("smoke", False),
      "episodes_expected": expected,
      "episodes_present": int(table.num_rows),
      "complete": int(table.num_rows) == expected,
      "status": {str(k): int(v) for k, v in zip(*statuses)},
      "factors": factor_names,
      "sampled": sampled,
      "sweep": identity.get("sweep", {}),
    },
    "controllers": controllers,
    "cells": cells,
  }
  per_cell = []
  for cell in cells:
    for k in keys:
      sel = (a["cell"] == cell["cell"]) & (a["controller"] == k)
      if sel.any():
        per_cell.append(
          {"cell": cell["cell"], "cell_label": cell["label"], "controller": k} | _cell_stats(a, sel)
        )
  summary["per_cell"] = per_cell
  summary["survival"] = _survival(a, cells, keys, sweep_names)
  summary["sensitivity"] = _sensitivity(a, cells, keys, sampled)
  summary["paired"] = _paired(a, cells, keys)
  return summary


def _factor_names(table, identity) -> list[str]:
  meta = table.schema.metadata or {}
  if b"twsbr.factors" in meta:
    return list(json.loads(meta[b"twsbr.factors"]))
  names = list(identity.get("factors", {}))
  return names + [n for n in identity.get("sweep", {}) if n not in names]


def _survival(a, cells, keys, sweep_names) -> list[dict[str, Any]]:
  """Fall probability against each swept factor, one series per controller
  and per group of cells equal in everything but that factor."""
  out = []
  for f in sweep_names:
    groups: dict[tuple, list[dict]] = {}
    for cell in cells:
      others = tuple((n, v) for n, v in cell["sweep"].items() if n != f)
      groups.setdefault((cell["scenario"], cell["sensing"], others), []).append(cell)
    for (scenario, sensing, others), members in groups.items():
      members = sorted(members, key=lambda c: c["sweep"].get(f, math.nan))
      for k in keys:
        points = []
        for cell in members:
          sel = (a["cell"] == cell["cell"]) & (a["controller"] == k)
          st = a["status"][sel].astype(str)
          n_out = int(np.isin(st, OUTCOMES).sum())
          if not sel.any():
            continue
          points.append(
            {
              "value": cell["sweep"].get(f, math.nan),
              "cell": cell["cell"],
              "not_outcome": int(sel.sum()) - n_out,
            }
            | _rate(int((st == "fell").sum()), n_out)
          )
        if points:
          out.append(
            {
              "factor": f,
              "scenario": scenario,
              "sensing": sensing,
              "fixed": dict(others),
              "controller": k,
              "points": points,
            }
          )
  return out


def _sensitivity(a, cells, keys, sampled) -> list[dict[str, Any]]:
  """Per cell, controller and sampled factor: fall rate and median max|psi|
  by equal-count bin of the factor (bins shared by the controllers of a cell)."""
  out = []
  outcome = a["_outcome"]
  for cell in cells:
    in_cell = (a["cell"] == cell["cell"]) & outcome
    for f, col in zip(sampled, factor_columns(sampled)):
      if col not in a:
        continue
      edges = stats.bin_edges(a[col][in_cell], bins=SENS_BINS, mode="equal_count")
      for k in keys:
        sel = in_cell & (a["controller"] == k)
        if not sel.any():
          continue
        bins = stats.binned(a[col][sel], a["_fell"][sel], a["max_abs_psi"][sel], edges=edges)
        out.append(
          {
            "cell": cell["cell"],
            "cell_label": cell["label"],
            "factor": f,
            "controller": k,
            "mode": "equal_count",
            "bins": bins,
          }
        )
  return out


def _paired(a, cells, keys) -> list[dict[str, Any]]:
  out = []
  fell_all = a["_fell"]
  for cell in cells:
    for ka, kb in _pairs(keys):
      ia = _outcome_by_sample(a, cell["cell"], ka)
      ib = _outcome_by_sample(a, cell["cell"], kb)
      common = sorted(set(ia) & set(ib))
      if not common:
        continue
      ra = np.array([ia[s] for s in common])
      rb = np.array([ib[s] for s in common])
      out.append(
        {
          "cell": cell["cell"],
          "cell_label": cell["label"],
          "a": ka,
          "b": kb,
          "n": len(common),
          "falls": stats.paired_falls(fell_all[ra], fell_all[rb]),
          "max_abs_psi": stats.paired_difference(
            a["max_abs_psi"][ra].astype(float), a["max_abs_psi"][rb].astype(float)
          ),
        }
      )
  return out


# --- text ---------------------------------------------------------------------
def _pct(p) -> str:
  return "-" if p is None or (isinstance(p, float) and math.isnan(p)) else f"{100 * p:.1f}"


def _ci(r) -> str:
  """'k/n p% [lo, hi]' of a rate dict, '-' without one."""
  if r is None:
    return "-"
  if not r["n"]:
    return "0/0"
  return f"{r['k']}/{r['n']} {_pct(r['p'])}% [{_pct(r['lo'])}, {_pct(r['hi'])}]"


def _num(v, fmt=".4f") -> str:
  if v is None or (isinstance(v, float) and not math.isfinite(v)):
    return "-"
  return format(v, fmt)


def _spread(q: dict) -> str:
  """ "p50 / p95 / max" of a :func:`~.stats.quantiles` result."""
  return " / ".join(_num(q[k]) for k in ("p50", "p95", "max"))


def _cell_sections(summary: dict[str, Any]) -> list[str]:
  """Per cell: falls and bound violations, then the quantiles and compute times."""
  lines: list[str] = []
  for cell in summary["cells"]:
    rows = [r for r in summary["per_cell"] if r["cell"] == cell["cell"]]
    lines.append(f"== cell {cell['cell']}: {cell['label']}")
    t1 = []
    for r in rows:
      st = r["status"]
      other = {k: v for k, v in st.items() if k not in OUTCOMES}
      t1.append(
        {
          "ctrl": r["controller"],
          "episodes": r["episodes"],
          "falls": _ci(r["falls"]),
          "other": ", ".join(f"{k} {v}" for k, v in sorted(other.items())) or "0",
          "vu": _ci(r["violations"]["violates_u"]),
          "vpc": _ci(r["violations"]["violates_psi_ctrl"]),
          "vp": _ci(r["violations"]["violates_psi"]),
        }
      )
    lines.append(
      format_table(
        t1,
        [
          ("ctrl", "controller", "s"),
          ("episodes", "episodes", "d"),
          ("falls", "falls", "s"),
          ("other", "other", "s"),
          ("vu", "|u|>u_bound", "s"),
          ("vpc", "|psi|>bound @Ts", "s"),
          ("vp", "|psi|>bound every step", "s"),
        ],
      )
    )
    t2 = []
    for r in rows:
      q = r["quantiles"]
      t2.append(
        {
          "ctrl": r["controller"],
          "psi": _spread(q["max_abs_psi"]),
          "rms": _spread(q["rms_theta"]),
          "pos": _spread(q["abs_final_pos_error_m"]),
          "cm": _num(r["compute_us"]["median_p50"], ".1f"),
          "cp": _num(r["compute_us"]["p99_max"], ".1f"),
        }
      )
    lines.append("")
    lines.append(
      format_table(
        t2,
        [
          ("ctrl", "controller", "s"),
          ("psi", "max|psi| p50/p95/max [rad]", "s"),
          ("rms", "rms e_theta p50/p95/max [rad]", "s"),
          ("pos", "|final pos err| p50/p95/max [m]", "s"),
          ("cm", "ctrl median p50 [us]", "s"),
          ("cp", "ctrl p99 max [us]", "s"),
        ],
      )
    )
    t3 = [
      {
        "ctrl": r["controller"],
        "n": r["estimation"]["psi_est_rms"]["n"],
        "rms": _spread(r["estimation"]["psi_est_rms"]),
        "bias": _spread(r["estimation"]["abs_psi_est_bias"]),
      }
      for r in rows
      if r.get("estimation")
    ]
    if t3:
      lines.append("")
      lines.append("pitch estimate error after 1 s, completed episodes:")
      lines.append(
        format_table(
          t3,
          [
            ("ctrl", "controller", "s"),
            ("n", "completed", "d"),
            ("rms", "RMS p50/p95/max [rad]", "s"),
            ("bias", "|bias| p50/p95/max [rad]", "s"),
          ],
        )
      )
    lines.append("")
  return lines


def _survival_section(summary: dict[str, Any]) -> list[str]:
  """Fall probability against a swept factor (none for an unswept campaign)."""
  lines: list[str] = []
  lines.append("== survival: fall probability vs the swept factor (95 % Wilson)")
  groups: dict[tuple, list] = {}
  for s in summary["survival"]:
    groups.setdefault(
      (s["factor"], s["scenario"], s["sensing"], json.dumps(s["fixed"], sort_keys=True)), []
    ).append(s)
  for (f, sc, se, fixed), series in groups.items():
    values = sorted({p["value"] for s in series for p in s["points"]})
    rows = []
    for v in values:
      row = {"value": v}
      for s in series:
        row[s["controller"]] = next((_ci(p) for p in s["points"] if p["value"] == v), "-")
      rows.append(row)
    fx = "" if fixed == "{}" else f" {fixed}"
    lines.append(f"-- {f}: {sc} {se}{fx}")
    lines.append(
      format_table(rows, [("value", f, "g")] + [(s["controller"], s["controller"], "s") for s in series])
    )
    lines.append("")
  return lines


def _sensitivity_section(summary: dict[str, Any]) -> list[str]:
  """Falls and median max|psi| per equal-count bin of each sampled factor."""
  lines: list[str] = []
  lines.append(
    "== sensitivity: falls k/n and median max|psi| [rad] by equal-count bin of each sampled factor"
  )
  by_cell: dict[int, list] = {}
  for s in summary["sensitivity"]:
    by_cell.setdefault(s["cell"], []).append(s)
  for cell, items in by_cell.items():
    keys = list(dict.fromkeys(s["controller"] for s in items))
    rows = []
    for f in dict.fromkeys(s["factor"] for s in items):
      per = {s["controller"]: s["bins"] for s in items if s["factor"] == f}
      nb = max(len(b) for b in per.values())
      for i in range(nb):
        b0 = next(b[i] for b in per.values() if len(b) > i)
        row = {"factor": f, "bin": f"{b0['lo']:.4g}..{b0['hi']:.4g}"}
        for k in keys:
          b = per.get(k, [])
          row[k] = f"{b[i]['falls']}/{b[i]['n']} {_num(b[i]['metric_p50'])}" if len(b) > i else "-"
        rows.append(row)
    lines.append(f"-- cell {cell}: {items[0]['cell_label']}")
    lines.append(
      format_table(rows, [("factor", "factor", "s"), ("bin", "bin", "s")] + [(k, k, "s") for k in keys])
    )
    lines.append("")
  return lines


def _paired_section(summary: dict[str, Any]) -> list[str]:
  """Every pair of controllers on the same samples: McNemar and the sign-test CI."""
  lines: list[str] = []
  lines.append(
    "== paired: the same samples (robot, initial state, noise) for A and B; "
    "falls: A only / B only, exact McNemar p; d = max|psi|_A - max|psi|_B [rad], "
    "median with sign-test 95 % CI"
  )
  rows = []
  for p in summary["paired"]:
    d = p["max_abs_psi"]
    rows.append(
      {
        "cell": p["cell"],
        "a": p["a"],
        "b": p["b"],
        "n": p["n"],
        "disc": f"{p['falls']['a_only']} / {p['falls']['b_only']}",
        "pv": _num(p["falls"]["p_value"], ".3g"),
        "d": f"{_num(d['median_diff'], '+.4f')} [{_num(d['lo'], '+.4f')}, {_num(d['hi'], '+.4f')}]",
        "less": _pct(d["frac_a_less"]),
      }
    )
  lines.append(
    format_table(
      rows,
      [
        ("cell", "cell", "d"),
        ("a", "A", "s"),
        ("b", "B", "s"),
        ("n", "n", "d"),
        ("disc", "falls A/B only", "s"),
        ("pv", "McNemar p", "s"),
        ("d", "median d [CI]", "s"),
        ("less", "A<B %", "s"),
      ],
    )
  )
  lines.append("")
  return lines


# (summary key, section): a section is printed when its part of the summary is not empty
_SECTIONS = (
  ("cells", _cell_sections),
  ("survival", _survival_section),
  ("sensitivity", _sensitivity_section),
  ("paired", _paired_section),
)


def format_report(summary: dict[str, Any]) -> str:
  """The summary as plain-text tables (``twsbr campaign report``): the
  campaign's header, then one section per part of the summary."""
  c = summary["campaign"]
  labels = {x["key"]: x["label"] for x in summary["controllers"]}
  lines = [
    f"campaign {c['name']} ({c['digest']}): {c['episodes_present']} of "
    f"{c['episodes_expected']} episodes"
    + ("" if c["complete"] else " (PARTIAL: statistics of the rows present)"),
    "statuses: " + ", ".join(f"{k} {v}" for k, v in sorted(c["status"].items())),
    "falls: k/n outcomes (completed + fell), % with 95 % Wilson interval; other statuses "
    "counted in 'other', never dropped",
    "",
  ]
  for key, section in _SECTIONS:
    if summary[key]:
      lines += section(summary)
  lines.append("controllers: " + "; ".join(f"{k} = {v}" for k, v in labels.items()))
  return "\n".join(lines) + "\n"


def write_report(out: Path, *, figures: bool = True) -> tuple[dict[str, Any], list[Path]]:
  """Read ``out``'s rows and write ``out/report/``: summary.json (strict
  JSON, null where undefined), report.txt and (``figures``) the PNGs.
  Returns (summary, paths written). Raises CampaignError for a folder that
  is no campaign or holds no rows yet."""
  from twsbr_mj.campaign.dataset import read_record, read_rows

  out = Path(out)
  record = read_record(out)
  table = read_rows(out)
  summary = summarise(table, record)
  rdir = out / REPORT_DIR
  try:
    rdir.mkdir(parents=True, exist_ok=True)
    paths = []
    spath = rdir / SUMMARY_FILE
    text = json.dumps(jsonio.json_safe(summary), indent=2, allow_nan=False)
    tmp = spath.with_suffix(".json.tmp")
    tmp.write_text(text + "\n")
    tmp.replace(spath)
    paths.append(spath)
    tpath = rdir / TEXT_FILE
    tpath.write_text(format_report(summary))
    paths.append(tpath)
    if figures:
      from twsbr_mj.campaign import figures as figs

      paths += figs.write_figures(summary, table, rdir)
  except OSError as e:  # a read-only folder, a full disk, a file named report
    where = e.filename if isinstance(e.filename, str) else str(rdir)
    raise CampaignError(f"cannot write the report: {where!r}: {e.strerror or e}") from None
  return summary, paths
