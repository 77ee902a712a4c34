"""twsbr campaign report: statistics against independent references, the
summary against rows counted by hand, strict JSON and real PNGs."""

import dataclasses
import json
import math

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from scipy import stats as sst

from twsbr_mj.campaign import dataset, report, stats
from twsbr_mj.campaign.schema import FIELDS

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# --- statistics ---------------------------------------------------------------
def test_wilson_textbook_values():
  # the closed form's known values: k = 0 of 10 gives hi = z^2 / (n + z^2)
  p, lo, hi = stats.wilson(0, 10)
  assert (p, lo) == (0.0, 0.0)
  assert hi == pytest.approx(0.2775, abs=5e-5)
  z2 = stats.Z95**2
  assert hi == pytest.approx(z2 / (10 + z2), rel=1e-12)
  p, lo, hi = stats.wilson(5, 10)
  assert p == 0.5
  assert lo == pytest.approx(0.2366, abs=5e-5) and hi == pytest.approx(0.7634, abs=5e-5)
  assert stats.wilson(10, 10)[2] == 1.0
  assert all(math.isnan(v) for v in stats.wilson(0, 0))


@pytest.mark.parametrize(
  "k,n",
  [
    (0, 1),
    (1, 1),
    (0, 7),
    (3, 7),
    (7, 7),
    (1, 40),
    (17, 40),
    (39, 40),
    (0, 200),
    (5, 200),
    (123, 1000),
    (999, 1000),
  ],
)
def test_wilson_against_scipy(k, n):
  _, lo, hi = stats.wilson(k, n)
  ref = sst.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
  assert lo == pytest.approx(ref.low, abs=1e-12)
  assert hi == pytest.approx(ref.high, abs=1e-12)


@pytest.mark.parametrize(
  "b,c", [(0, 0), (0, 1), (1, 0), (3, 10), (10, 3), (6, 6), (0, 9), (25, 40), (400, 460)]
)
def test_mcnemar_against_scipy_binomtest(b, c):
  p = stats.mcnemar_exact(b, c)
  ref = 1.0 if b + c == 0 else sst.binomtest(b, b + c, 0.5, alternative="two-sided").pvalue
  assert p == pytest.approx(ref, rel=1e-10, abs=1e-300)


def test_paired_falls_counts_by_hand():
  rng = np.random.default_rng(3)
  a = rng.random(57) < 0.4
  b = rng.random(57) < 0.2
  r = stats.paired_falls(a, b)
  pairs = list(zip(a.tolist(), b.tolist()))
  assert r["a_only"] == pairs.count((True, False))
  assert r["b_only"] == pairs.count((False, True))
  assert r["both"] == pairs.count((True, True)) and r["neither"] == pairs.count((False, False))
  assert r["p_value"] == pytest.approx(
    sst.binomtest(r["a_only"], r["a_only"] + r["b_only"]).pvalue, rel=1e-10
  )


def test_quantiles_against_numpy():
  rng = np.random.default_rng(0)
  for n in (1, 2, 5, 101, 1000):
    x = rng.lognormal(size=n)
    x[rng.random(n) < 0.1] = np.nan
    q = stats.quantiles(x)
    if np.isfinite(x).any():
      assert q["p50"] == pytest.approx(np.nanquantile(x, 0.5), rel=1e-14)
      assert q["p95"] == pytest.approx(np.nanquantile(x, 0.95), rel=1e-14)
      assert q["max"] == np.nanmax(x)
    assert q["n"] + q["n_nan"] == n and q["n_nan"] == int(np.isnan(x).sum())
  q = stats.quantiles([np.nan, np.nan])
  assert math.isnan(q["p50"]) and math.isnan(q["max"]) and q["n"] == 0


def test_sign_test_interval_ranks_and_coverage():
  # textbook ranks of the 95 % distribution-free interval of a median
  assert stats.sign_ci_ranks(5) is None
  assert stats.sign_ci_ranks(6) == (1, 6)
  assert stats.sign_ci_ranks(10) == (2, 9)
  assert stats.sign_ci_ranks(20) == (6, 15)
  assert stats.sign_ci_ranks(100) == (40, 61)
  for n in (6, 13, 50, 333):
    r, s = stats.sign_ci_ranks(n)
    assert s == n + 1 - r
    assert 1 - 2 * sst.binom.cdf(r - 1, n, 0.5) >= 0.95  # covers
    assert 1 - 2 * sst.binom.cdf(r, n, 0.5) < 0.95  # the narrowest that does


def test_paired_difference():
  rng = np.random.default_rng(1)
  a = rng.normal(1.0, 0.3, 40)
  b = a + rng.normal(0.2, 0.1, 40)  # B is worse by about 0.2
  a[3] = np.nan  # a pair with a NaN is left out
  d = stats.paired_difference(a, b)
  ok = np.isfinite(a)
  diff = np.sort(a[ok] - b[ok])
  assert d["n"] == 39
  assert d["median_diff"] == pytest.approx(np.median(diff), rel=1e-14)
  r, s = stats.sign_ci_ranks(39)
  assert (d["lo"], d["hi"]) == (diff[r - 1], diff[s - 1])
  assert d["lo"] <= d["median_diff"] <= d["hi"] < 0
  assert d["frac_a_less"] == pytest.approx(np.mean(a[ok] < b[ok]))
  few = stats.paired_difference([1.0, 2.0], [0.0, 0.5])
  assert few["n"] == 2 and math.isnan(few["lo"]) and few["median_diff"] == pytest.approx(1.25)


def test_bins_against_numpy_histogram():
  rng = np.random.default_rng(2)
  x = rng.uniform(0.48, 0.72, 203)
  fell = rng.random(203) < x - 0.4
  psi = rng.random(203)
  for mode in ("equal_width", "equal_count"):
    edges = stats.bin_edges(x, bins=5, mode=mode)
    if mode == "equal_width":
      np.testing.assert_allclose(edges, np.linspace(x.min(), x.max(), 6))
    else:
      np.testing.assert_allclose(edges, np.quantile(x, np.linspace(0, 1, 6)))
    b = stats.binned(x, fell, psi, edges=edges)
    counts, _ = np.histogram(x, bins=edges)  # numpy: [e_i, e_i+1), last bin closed
    falls, _ = np.histogram(x[fell], bins=edges)
    assert [e["n"] for e in b] == counts.tolist()
    assert [e["falls"] for e in b] == falls.tolist()
    for e in b:
      last = e["hi"] == edges[-1]
      inside = (x >= e["lo"]) & ((x < e["hi"]) | (last & (x == e["hi"])))
      assert e["metric_p50"] == pytest.approx(np.median(psi[inside]))
      assert (e["p"], e["p_lo"], e["p_hi"]) == stats.wilson(e["falls"], e["n"])
  assert max(e["n"] for e in stats.binned(x, fell, psi, bins=4)) <= 203 // 4 + 1


# --- synthetic campaigns ------------------------------------------------------
@pytest.fixture(scope="module")
def push_spec():
  from twsbr_mj.campaign import spec as S

  return dataclasses.replace(S.load("push", smoke=True), samples=24)


def _synthetic_rows(spec, *, episodes, seed=0, estimated=False):
  """Rows of ``spec`` for ``episodes`` with random statuses (invalid and error
  included) and metrics; the factors as the engine samples them."""
  from twsbr_mj.campaign.episode import sample_values

  rng = np.random.default_rng(seed)
  blank = {f.name: {"int64": 0, "float64": math.nan, "string": "", "bool": False}[f.type] for f in FIELDS}
  rows = []
  for k in episodes:
    sample, cell, entry = spec.locate(k)
    values = sample_values(spec, sample, cell)
    row = dict(
      blank,
      episode=k,
      sample=sample,
      cell=cell.index,
      cell_label=cell.label,
      controller=entry.key,
      scenario=cell.scenario.name,
      sensing=cell.sensing.label,
    )
    row.update({n.replace(".", "_"): v for n, v in values.items()})
    u = rng.random()
    status = (
      "invalid"
      if u < 0.05
      else "error"
      if u < 0.1
      else "fell"
      if u < 0.1 + 0.15 * values["push.force"]
      else "completed"
    )
    row["status"] = status
    if status in ("completed", "fell"):
      row["max_abs_psi"] = 1.0 + rng.random() * 0.01 if status == "fell" else rng.random() * 0.3
      row["max_abs_psi_ctrl"] = row["max_abs_psi"] * 0.9
      row["rms_theta"] = rng.random() if rng.random() > 0.1 else math.nan
      row["final_pos_error_m"] = rng.normal(0, 0.05)
      row["compute_median_us"] = rng.uniform(50, 300)
      row["compute_p99_us"] = row["compute_median_us"] * rng.uniform(1, 5)
      if estimated:  # a sensing campaign's estimation errors, some undefined
        row["psi_est_rms"] = rng.uniform(1e-3, 1e-2) if rng.random() > 0.1 else math.nan
        row["psi_est_bias"] = rng.normal(0, 1e-3)
      if entry.options.get("u_limit") is not None:
        row["u_bound"] = float(entry.options["u_limit"])
        row["violates_u"] = bool(rng.random() < 0.3)
    rows.append(row)
  return rows


def _write_folder(tmp_path, spec, rows):
  out = tmp_path / "camp"
  dataset.open_folder(out, spec)
  w = dataset.RowWriter(out, spec, flush_rows=10_000)
  w.add(rows)
  w.flush()
  return out


def _by_hand(table):
  """(cell, controller) -> {status: count}, counted with pyarrow group_by."""
  g = table.group_by(["cell", "controller", "status"]).aggregate([("episode", "count")])
  out = {}
  for r in g.to_pylist():
    out.setdefault((r["cell"], r["controller"]), {})[r["status"]] = r["episode_count"]
  return out


def test_summary_counts_against_rows(push_spec, tmp_path):
  n = push_spec.n_episodes
  keep = [k for k in range(n) if k % 7 != 3]  # a partial campaign, with holes
  rows = _synthetic_rows(push_spec, episodes=keep)
  out = _write_folder(tmp_path, push_spec, rows)
  table = dataset.read_rows(out)
  summary = report.summarise(table, dataset.read_record(out))
  assert all(r["estimation"] is None for r in summary["per_cell"])  # the exact state: none
  c = summary["campaign"]
  assert c["episodes_present"] == len(keep) and c["episodes_expected"] == n
  assert c["complete"] is False
  hand = _by_hand(table)
  assert {(r["cell"], r["controller"]) for r in summary["per_cell"]} == set(hand)
  for r in summary["per_cell"]:
    counts = hand[(r["cell"], r["controller"])]
    assert r["status"] == counts
    assert r["episodes"] == sum(counts.values())
    n_out = counts.get("completed", 0) + counts.get("fell", 0)
    assert r["outcomes"] == n_out
    assert r["not_outcome"] == counts.get("invalid", 0) + counts.get("error", 0)
    assert r["falls"]["k"] == counts.get("fell", 0) and r["falls"]["n"] == n_out
    if n_out:
      ref = sst.binomtest(counts.get("fell", 0), n_out).proportion_ci(method="wilson")
      assert (r["falls"]["lo"], r["falls"]["hi"]) == pytest.approx((ref.low, ref.high), abs=1e-12)
    # the quantiles over the outcomes only, against numpy
    sel = pc.and_(
      pc.and_(pc.equal(table["cell"], r["cell"]), pc.equal(table["controller"], r["controller"])),
      pc.is_in(table["status"], value_set=pa.array(["completed", "fell"])),
    )
    sub = table.filter(sel)
    psi = sub["max_abs_psi"].to_numpy()
    assert r["quantiles"]["max_abs_psi"]["p95"] == pytest.approx(np.quantile(psi, 0.95))
    assert r["quantiles"]["max_abs_psi"]["max"] == psi.max()
    rms = sub["rms_theta"].to_numpy()
    assert r["quantiles"]["rms_theta"]["p50"] == pytest.approx(np.nanmedian(rms), nan_ok=True)
    pos = np.abs(sub["final_pos_error_m"].to_numpy())
    assert r["quantiles"]["abs_final_pos_error_m"]["max"] == pytest.approx(pos.max())
    assert r["compute_us"]["median_p50"] == pytest.approx(np.median(sub["compute_median_us"].to_numpy()))
    assert r["compute_us"]["p99_max"] == pytest.approx(sub["compute_p99_us"].to_numpy().max())
    # violation rates only for a controller with the bound
    has_u = (
      push_spec.controllers[[e.key for e in push_spec.controllers].index(r["controller"])].options.get(
        "u_limit"
      )
      is not None
    )
    if has_u:
      v = r["violations"]["violates_u"]
      assert v["n"] == n_out and v["k"] == int(pc.sum(sub["violates_u"]).as_py() or 0)
    else:
      assert r["violations"]["violates_u"] is None
    assert r["violations"]["violates_psi"] is None  # no controller has a pitch bound
  # survival: one series per controller, its points the cells' falls
  assert {s["controller"] for s in summary["survival"]} == {e.key for e in push_spec.controllers}
  for s in summary["survival"]:
    assert [p["value"] for p in s["points"]] == [0.5, 2.0]
    for p in s["points"]:
      counts = hand[(p["cell"], s["controller"])]
      assert p["k"] == counts.get("fell", 0)
      assert p["n"] == counts.get("completed", 0) + counts.get("fell", 0)
  # paired: the samples both controllers have an outcome for, joined by hand
  status = {(r["cell"], r["controller"], r["sample"]): r["status"] for r in table.to_pylist()}
  for p in summary["paired"]:
    common = [
      s
      for s in range(push_spec.samples)
      if status.get((p["cell"], p["a"], s)) in ("completed", "fell")
      and status.get((p["cell"], p["b"], s)) in ("completed", "fell")
    ]
    assert p["n"] == len(common)
    a_only = sum(
      status[(p["cell"], p["a"], s)] == "fell" and status[(p["cell"], p["b"], s)] == "completed"
      for s in common
    )
    assert p["falls"]["a_only"] == a_only
  assert len({(p["a"], p["b"]) for p in summary["paired"]}) == 6  # every pair of 4
  # sensitivity: each sampled factor's bins hold every outcome of the cell once
  for s in summary["sensitivity"]:
    counts = hand[(s["cell"], s["controller"])]
    assert sum(b["n"] for b in s["bins"]) == counts.get("completed", 0) + counts.get("fell", 0)
  assert {s["factor"] for s in summary["sensitivity"]} == set(push_spec.factors)


def test_the_estimation_errors_are_summarised_over_completed_episodes(push_spec, tmp_path):
  rows = _synthetic_rows(push_spec, episodes=range(push_spec.n_episodes), estimated=True)
  out = _write_folder(tmp_path, push_spec, rows)
  table = dataset.read_rows(out)
  summary = report.summarise(table, dataset.read_record(out))
  for r in summary["per_cell"]:
    sub = [x for x in rows if x["cell"] == r["cell"] and x["controller"] == r["controller"]]
    done = [x for x in sub if x["status"] == "completed"]
    rms = np.array([x["psi_est_rms"] for x in done])
    bias = np.abs([x["psi_est_bias"] for x in done])
    e = r["estimation"]
    if e is None:  # no completed episode with an estimate
      assert not np.isfinite(rms).any()
      continue
    assert e["psi_est_rms"]["n"] == np.isfinite(rms).sum()
    assert e["psi_est_rms"]["p50"] == pytest.approx(np.nanmedian(rms))
    assert e["abs_psi_est_bias"]["p95"] == pytest.approx(np.quantile(bias, 0.95))
    assert e["abs_psi_est_bias"]["max"] == pytest.approx(bias.max())
  assert "pitch estimate error after 1 s, completed episodes" in report.format_report(summary)


def _check_png(path):
  from matplotlib import image

  assert path.read_bytes()[:8] == PNG_SIGNATURE
  img = image.imread(path)
  assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
  assert float(img[..., :3].var()) > 1e-3  # not blank


def test_write_report_strict_json_and_pngs(push_spec, tmp_path):
  rows = _synthetic_rows(push_spec, episodes=range(push_spec.n_episodes), seed=5)
  rows[0]["status"], rows[0]["message"] = "error", "RuntimeError: boom"
  out = _write_folder(tmp_path, push_spec, rows)
  summary, paths = report.write_report(out)
  names = {p.name for p in paths}
  assert {
    "summary.json",
    "report.txt",
    "max_abs_psi.png",
    "survival_push.force.png",
    "sensitivity_cell0.png",
    "sensitivity_cell1.png",
  } <= names
  for p in paths:
    assert p.exists() and p.parent == out / "report"

  def refuse(token):
    raise ValueError(f"non-standard JSON token {token}")

  text = (out / "report" / "summary.json").read_text()
  loaded = json.loads(text, parse_constant=refuse)
  assert loaded["campaign"]["complete"] is True
  assert loaded["campaign"]["status"]["error"] >= 1
  assert "null" in text  # undefined values are null, not NaN
  for p in paths:
    if p.suffix == ".png":
      _check_png(p)
  txt = (out / "report" / "report.txt").read_text()
  assert "error" in txt and "survival" in txt and "McNemar" in txt
  assert report.format_report(summary) == txt
  assert loaded["campaign"] == json.loads(json.dumps(summary["campaign"]))


def test_report_on_bad_rows_only(push_spec, tmp_path):
  """Every episode invalid or an error: no outcome, nothing NaN in the JSON,
  the counts still shown."""
  rows = _synthetic_rows(push_spec, episodes=range(8), seed=1)
  for i, r in enumerate(rows):
    r["status"] = "invalid" if i % 2 else "error"
    for k in (
      "max_abs_psi",
      "max_abs_psi_ctrl",
      "rms_theta",
      "final_pos_error_m",
      "compute_median_us",
      "compute_p99_us",
      "u_bound",
    ):
      r[k] = math.nan
  out = _write_folder(tmp_path, push_spec, rows)
  summary, paths = report.write_report(out)
  for r in summary["per_cell"]:
    assert r["outcomes"] == 0 and r["not_outcome"] == r["episodes"] > 0
    assert math.isnan(r["falls"]["p"])
  assert summary["paired"] == []
  json.loads(
    (out / "report" / "summary.json").read_text(),
    parse_constant=lambda t: (_ for _ in ()).throw(ValueError(t)),
  )
  assert "invalid" in (out / "report" / "report.txt").read_text()
  assert not any(p.name == "max_abs_psi.png" for p in paths)  # nothing to draw


def test_report_on_real_partial_campaign(tmp_path):
  """Real episodes (sample 0 of the robustness smoke, cell 0: the LQR, no
  bound, and the MPC with |u| and |psi| bounds) written as the engine writes
  parts: a partial campaign."""
  from twsbr_mj.campaign import spec as S
  from twsbr_mj.campaign.episode import run_episode

  spec = S.load("robustness", smoke=True)
  keys = [c.key for c in spec.controllers]
  episodes = [keys.index("lqr"), keys.index("mpc_u_psi")]
  rows = [run_episode(spec, k) for k in episodes]
  out = _write_folder(tmp_path, spec, rows)
  summary, paths = report.write_report(out, figures=False)  # (figures: test above)
  assert [p.name for p in paths] == ["summary.json", "report.txt"]
  table = dataset.read_rows(out)
  hand = _by_hand(table)
  assert summary["campaign"]["episodes_present"] == 2 < spec.n_episodes
  assert [r["controller"] for r in summary["per_cell"]] == ["lqr", "mpc_u_psi"]
  assert [r["u_bound"] for r in rows][1] == 5.0 and math.isnan(rows[0]["psi_bound"])
  for r, row in zip(summary["per_cell"], rows):
    assert r["status"] == hand[(0, row["controller"])]
    if row["status"] in ("completed", "fell"):
      assert r["quantiles"]["max_abs_psi"]["max"] == row["max_abs_psi"]
      assert r["falls"]["k"] == (row["status"] == "fell")
    has_psi = math.isfinite(row["psi_bound"])
    v = r["violations"]["violates_psi"]
    assert (v is not None) == has_psi
    if has_psi:
      assert v["k"] == int(row["violates_psi"]) and v["bound"] == row["psi_bound"]


def test_survival_with_two_swept_factors(push_spec, tmp_path):
  """Each swept factor's curves are split by the other's values."""
  spec = dataclasses.replace(
    push_spec,
    samples=3,
    factors={k: v for k, v in push_spec.factors.items() if k != "push.start"},  # swept here instead
    sweep={"push.force": (0.5, 2.0, 3.0), "push.start": (1.0, 1.5)},
  )
  rows = _synthetic_rows(spec, episodes=range(spec.n_episodes), seed=2)
  out = _write_folder(tmp_path, spec, rows)
  summary = report.summarise(dataset.read_rows(out), dataset.read_record(out))
  n_ctrl = len(spec.controllers)
  force = [s for s in summary["survival"] if s["factor"] == "push.force"]
  start = [s for s in summary["survival"] if s["factor"] == "push.start"]
  assert len(force) == 2 * n_ctrl and len(start) == 3 * n_ctrl
  assert {s["fixed"]["push.start"] for s in force} == {1.0, 1.5}
  for s in force:
    assert [p["value"] for p in s["points"]] == [0.5, 2.0, 3.0]
    for p in s["points"]:
      mine = [r for r in rows if r["cell"] == p["cell"] and r["controller"] == s["controller"]]
      assert all(r["push_force"] == p["value"] and r["push_start"] == s["fixed"]["push.start"] for r in mine)
      assert p["k"] == sum(r["status"] == "fell" for r in mine)
  assert "push.start" in report.format_report(summary)
