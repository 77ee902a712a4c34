"""The deterministic figures the README and docs/ quote are what the code gives.

Each table named here is parsed from its page and every number in it is
recomputed (MuJoCo, seed 0) and compared at the precision the page prints:
the README's headline table, docs/paper.md's case 1 and case 2 tables (the
MuJoCo rows of ``twsbr bench paper``) and docs/sensing.md's table (the rows of
``python -m benchmarks.sensing``). A change that moves a figure fails here
until the page is updated with it. Timings are not checked (they are no
property of the code).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _table_after(text: str, marker: str) -> list[list[str]]:
  """The cells of the first markdown table after the line containing ``marker``."""
  lines = text[text.index(marker) :].splitlines()
  start = next(i for i, line in enumerate(lines) if line.startswith("|"))
  rows = []
  for line in lines[start + 2 :]:  # header and separator
    if not line.startswith("|"):
      break
    rows.append([c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]])
  return rows


def _agrees(cell: str, value) -> bool:
  """``cell`` shows ``value`` at the cell's own precision ("–" or "": not shown)."""
  cell = cell.replace("**", "").replace("−", "-").replace("%", "").strip()
  if cell in ("", "–", "-"):
    return True
  if value is None:
    return False
  m = re.fullmatch(r"([+-]?\d+)(?:\.(\d+))?(e[+-]?\d+)?", cell)
  assert m, f"not a number: {cell!r}"
  if m[3]:  # 1.26e-3
    mantissa = len(m[2] or "")
    return f"{value:.{mantissa}e}".replace("e-0", "e-").replace("e+0", "e+") == cell
  shown = f"{value:.{len(m[2] or '')}f}"
  return shown == cell or (shown.lstrip("-") == cell.lstrip("-") and float(cell) == 0.0)


def _status(cell: str, m: dict) -> bool:
  """'completed', 'fell at 1.04 s'; a '*' marks a run whose command exceeded the supply."""
  if cell.endswith("*") and not m.get("supply_saturated"):
    return False
  cell = cell.rstrip("*")
  if m["status"] == "fell":
    return cell == f"fell at {m['end_time']:.2f} s"
  return cell == m["status"]


@pytest.fixture(scope="module")
def paper_rows():
  """key -> metrics of ``twsbr bench paper``'s MuJoCo rows, both cases."""
  from twsbr_mj.paper import study
  from twsbr_mj.robot.mjmodel import RobotModel

  robot = RobotModel()
  out = {}
  for case in ("case1", "case2"):
    res = study.run_case(case, robot=robot)
    out[case] = {r["controller"]: r for r in res["rows"] if r["plant"] == "mujoco"}
    out[case].update({(r["controller"], r["plant"]): r for r in res["rows"]})
    for m in res["rows"]:  # the pages show the time at the input limit in %
      m["frac_at_limit_pct"] = None if m.get("frac_at_limit") is None else 100 * m["frac_at_limit"]
  return out


def _check(rows, keys, columns, paper_case):
  """rows: the page's table; keys: the controller of each row; columns: cell
  index -> metric name (or "status")."""
  assert len(rows) >= len(keys), rows
  bad = []
  for row, key in zip(rows, keys):
    m = paper_case[key]
    for i, name in columns.items():
      ok = _status(row[i], m) if name == "status" else _agrees(row[i], m.get(name))
      if not ok:
        bad.append(f"{key}: {name} page {row[i]!r}, code {m.get(name)!r}")
  assert bad == []


def test_the_readme_headline_table(paper_rows):
  text = (ROOT / "README.md").read_text()
  rows = _table_after(text, "**The paper's case 1 on the MuJoCo robot**")
  _check(
    rows,
    ["lqr", "lqr_cont", "lqt", "mpc"],
    {1: "max_abs_psi", 2: "max_abs_u_cmd", 3: "rms_theta"},
    paper_rows["case1"],
  )


def test_the_paper_case_tables(paper_rows):
  text = (ROOT / "docs" / "paper.md").read_text()
  case1 = _table_after(text, "**Case 1, no constraints**")
  _check(
    case1,
    ["lqr", "lqr_cont", "lqt", "mpc"],
    {1: "status", 2: "max_abs_psi", 3: "max_abs_u_cmd", 4: "rms_theta", 5: "rms_phi", 8: "final_pos_error_m"},
    paper_rows["case1"],
  )
  case2 = _table_after(text, "**Case 2, input limit ±5 V**")
  keys = [
    "mpc",
    "mpc_u",
    "mpc_u_psi",
    "mpc_u_psi_backoff",
    "mpc_pre_u_psi",
    "mpc_pre_u_psi_backoff",
    "lqr_u",
    "lqr",
  ]
  _check(
    case2,
    keys,
    {
      1: "status",
      2: "max_abs_psi",
      3: "max_abs_psi_ctrl",
      4: "max_abs_u_cmd",
      5: "frac_at_limit_pct",
      6: "rms_theta",
      9: "final_pos_error_m",
    },
    paper_rows["case2"],
  )


def test_the_paper_results_tables_of_both_plants(paper_rows):
  text = (ROOT / "docs" / "paper.md").read_text()
  text = text[text.index("## Results (`twsbr bench paper`)") :]
  both = [(k, p) for k in ("lqr", "lqr_cont", "lqt", "mpc") for p in ("mujoco", "analytic")]
  _check(
    _table_after(text, "**Case 1** (paper:"),
    both,
    {
      2: "status",
      3: "max_abs_psi",
      4: "max_abs_psi_ctrl",
      5: "max_abs_u_cmd",
      6: "rms_theta",
      7: "settling_theta_s",
      9: "rms_phi",
      10: "settling_phi_s",
    },
    paper_rows["case1"],
  )
  keys = [
    (k, p)
    for k in ("mpc", "mpc_u", "mpc_u_psi", "mpc_u_psi_backoff", "lqr_u")
    for p in ("mujoco", "analytic")
  ]
  _check(
    _table_after(text, "**Case 2** (paper:"),
    [*keys, ("lqr", "mujoco")],
    {
      2: "status",
      3: "max_abs_psi",
      4: "max_abs_psi_ctrl",
      5: "max_abs_u_cmd",
      6: "frac_at_limit_pct",
      7: "rms_theta",
      8: "overshoot_theta_pct",
      9: "rms_phi",
    },
    paper_rows["case2"],
  )


def test_the_sensing_table():
  from twsbr_mj import estimators
  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.controllers.mpc import MPCController
  from twsbr_mj.paper.study import U_LIMIT, metric_options
  from twsbr_mj.robot.mjmodel import RobotModel
  from twsbr_mj.sensing.profile import load as load_profile
  from twsbr_mj.sensing.quality import estimation_error
  from twsbr_mj.sim import runner, scenarios

  robot = RobotModel()
  nxt = load_profile("nxt")
  make = {
    "LQR": lambda: LQRController(robot.params),
    "MPC": lambda: MPCController(robot.params, u_limit=U_LIMIT),
  }
  loops = {
    "ideal": lambda: {},
    "nxt + KF": lambda: {"sensing": nxt, "estimator": estimators.make("kf", robot.params, nxt), "seed": 0},
    "nxt + complementary": lambda: {
      "sensing": nxt,
      "estimator": estimators.make("complementary", robot.params, nxt),
      "seed": 0,
    },
  }
  names = {"tilt": "tilt", "pulse": "pulse", "case 1": "paper_case1"}
  rows = _table_after((ROOT / "docs" / "sensing.md").read_text(), "python -m benchmarks.sensing")
  assert len(rows) >= 10
  bad = []
  for ctrl, scen, sensing, status, psi, rms, est in rows:
    c = make[ctrl]()
    rec = runner.run(robot, c, scenarios.load(names[scen]), metrics=metric_options(c), **loops[sensing]())
    m = {**rec.metrics(), **estimation_error(rec)}
    shown_est = est.split(" / ") if est != "–" else ["–", "–"]
    for cell, value in (
      (psi, m["max_abs_psi"]),
      (rms, m["rms_theta"]),
      (shown_est[0], m["psi_est_rms"]),
      (shown_est[1], m["psi_est_max"]),
    ):
      if not _agrees(cell, value):
        bad.append(f"{ctrl} {scen} {sensing}: page {cell!r}, code {value!r}")
    if status != m["status"]:
      bad.append(f"{ctrl} {scen} {sensing}: status {status!r} vs {m['status']!r}")
  assert bad == []


def test_the_comparison_can_fail():
  """The comparison is at the printed precision, and a wrong figure is caught."""
  assert _agrees("0.0453", 0.04534) and not _agrees("0.0486", 0.04534)
  assert _agrees("1.26e-3", 1.2612e-3) and not _agrees("1.34e-3", 1.2612e-3)
  assert _agrees("−0.387", -0.3871) and _agrees("0.000", -1e-9) and _agrees("–", None)
  assert not _agrees("0.0107", None)
