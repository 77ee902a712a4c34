"""`twsbr bench paper` and `twsbr bench sweep`: the cases mean what they say,
the issue's done-when holds on the MuJoCo robot, and the outputs are written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from twsbr_mj import cli
from twsbr_mj.paper import study as bench
from twsbr_mj.sim import metrics
from twsbr_mj.sim import runner as sim


@pytest.fixture(scope="module")
def case2(robot):
  return bench.run_case("case2", robot=robot, plants=("mujoco",))


def _row(res, key, plant="mujoco"):
  return next(r for r in res["rows"] if r["controller"] == key and r["plant"] == plant)


def test_case1_stays_below_the_limit(robot):
  res = bench.run_case("case1", robot=robot, plants=("mujoco",))
  assert {r["controller"] for r in res["rows"]} >= {"lqr", "mpc", "lqr_cont", "lqt"}
  for r in res["rows"]:
    assert r["status"] == "completed"
    assert r["max_abs_u_cmd"] < bench.U_LIMIT  # "no controller reaches 5 V"
    assert r["pos_edges"] == 2
    if r["controller"] == "tube":  # its smooth plan has a slow tail (-3.3 mm at 15 s)
      assert abs(r["final_pos_error_m"]) < 5e-3 and r["max_abs_psi"] < 0.01
      continue
    # per-edge position figures: two edges of the pulse, settled, back at 0 at 15 s
    assert np.isfinite(r["settling2_pos_s"])
    assert abs(r["final_pos_error_m"]) < 1e-3
  # the rows say which LQR they are, and the tracker previews as far as the MPC
  assert "dlqr" in _row(res, "lqr")["label"] and "continuous" in _row(res, "lqr_cont")["label"]
  assert _row(res, "lqr_cont")["settings"]["continuous"] is True
  assert _row(res, "lqt")["preview_s"] == _row(res, "mpc")["preview_s"] > 0


def test_case2_unconstrained_controllers_exceed_the_limit(case2, robot):
  mpc, lqr = _row(case2, "mpc"), _row(case2, "lqr")
  assert mpc["max_abs_u_cmd"] > bench.U_LIMIT and lqr["max_abs_u_cmd"] > bench.U_LIMIT
  # the unconstrained MPC stays below the supply: it really runs unconstrained
  assert mpc["max_abs_u_cmd"] < robot.params.v_supply and not mpc["supply_saturated"]
  assert lqr["supply_saturated"] == (lqr["max_abs_u_cmd"] > robot.params.v_supply)


def test_case2_pitch_bounded_mpc_keeps_both_bounds(case2):
  """The paper's case 2 on MuJoCo: never more than 5 V, no fall, |psi| <= 0.011
  at every physics step; at the control instants the paper's bound is exceeded
  by the model error (measured 0.0101), the 2% back-off meets 0.01."""
  r = _row(case2, "mpc_u_psi")
  ep = case2["episodes"][("mpc_u_psi", "mujoco")]
  assert r["status"] == "completed" and r["solver_failures"] == 0
  assert np.abs(ep.u_cmd).max() <= bench.U_LIMIT and np.abs(ep.u).max() <= bench.U_LIMIT
  assert r["max_abs_u_cmd"] >= bench.U_LIMIT - 1e-6  # it runs at the limit
  assert r["max_abs_psi"] <= 0.011
  assert r["max_abs_psi_ctrl"] <= 0.0102
  b = _row(case2, "mpc_u_psi_backoff")
  assert b["status"] == "completed" and b["max_abs_psi_ctrl"] <= bench.PSI_BOUND
  assert b["max_abs_psi"] <= 0.011 and b["max_abs_u_cmd"] <= bench.U_LIMIT


def test_case2_prestabilised_mpc_holds_both_bounds_and_tracks(case2):
  """The prestabilised MPC's targets on MuJoCo: |u| <= 5 V; with the 5 % back-off |psi| <=
  0.01 rad at every physics step and at every control instant; no fall;
  position overshoot <= 10 % on both edges, |position error| <= 1 cm at 15 s,
  settled (2 %) within 5 s after the return edge. After the first edge the
  metric's window closes 3 s (the preview) before the return edge, at 6 s,
  and the 0.5 m move from rest needs at least 5.8 s under the pitch bound
  (twsbr_mj.paper.bounds): the robot is still overshooting then (measured 7.6 %
  peak at 6.3 s), so that edge is not asserted settled. The paper preset
  misses the tracking (measured 48 % / 77 % overshoot, -0.39 m at 15 s)."""
  key = "mpc_pre_u_psi_backoff"
  r = _row(case2, key)
  ep = case2["episodes"][(key, "mujoco")]
  assert r["status"] == "completed" and r["solver_failures"] == 0
  assert np.abs(ep.u_cmd).max() <= bench.U_LIMIT + 1e-9
  assert r["max_abs_psi"] <= bench.PSI_BOUND and r["max_abs_psi_ctrl"] <= bench.PSI_BOUND
  assert r["pos_edges"] == 2
  for i in (1, 2):
    assert r[f"overshoot_pos_edge{i}_pct"] <= 10.0
  assert r["settling2_pos_edge2_s"] <= 5.0
  assert abs(r["final_pos_error_m"]) <= 0.01
  paper = _row(case2, "mpc_u_psi")
  assert paper["overshoot_pos_edge2_pct"] > 50 and abs(paper["final_pos_error_m"]) > 0.1
  # without the back-off the bound holds at the instants within the model error only
  raw = _row(case2, "mpc_pre_u_psi")
  assert raw["status"] == "completed" and raw["max_abs_psi"] <= 0.011


def test_case2_tube_mpc_meets_the_nominal_targets(case2):
  """Issue 20's nominal case-2 targets for the tube MPC on MuJoCo: |psi| <= 0.01 rad at
  every physics step, |u| <= 5 V, overshoot <= 2 % on both edges, |error at 15 s| <= 5 mm,
  return-edge settling (2 %) <= 6 s (measured 0.0061 rad, 2.06 V, 0 / 0.8 %, -3.9 mm, 5.50 s).
  On the common window both edges enter the band (edge 1 at 5.85 s; it leaves the band
  again as the 3 s preview sees the return edge coming) and after the return edge it stays."""
  r = _row(case2, "tube")
  ep = case2["episodes"][("tube", "mujoco")]
  assert r["status"] == "completed" and r["solver_failures"] == 0
  assert np.abs(ep.x[:, 1]).max() <= bench.PSI_BOUND
  assert np.abs(ep.u_cmd).max() <= bench.U_LIMIT and np.abs(ep.u).max() <= bench.U_LIMIT
  for i in (1, 2):
    assert r[f"overshoot_pos_edge{i}_pct"] <= 2.0
    assert np.isfinite(r[f"entry2_edge{i}_s"])
  assert not r["left_band_edge2"]
  assert abs(r["final_pos_error_m"]) <= 0.005
  assert r["settling2_pos_edge2_s"] <= 6.0


def test_case2_input_bound_alone_and_clipped_lqr_fall(case2):
  for key in ("mpc_u", "lqr_u"):
    r = _row(case2, key)
    assert r["status"] == "fell" and r["fell_at"] is not None and r["max_abs_u_cmd"] <= 5.0


def test_run_paper_writes_tables_json_figures_and_logs(robot, tmp_path, capsys, monkeypatch):
  specs = {c: bench.case_controllers(c)[:2] for c in bench.CASES}
  monkeypatch.setattr(bench, "case_controllers", lambda case: specs[case])  # 2 per case: quick
  out = tmp_path / "paper"
  bench.run_paper(out=out, robot=robot, plants=("mujoco",), log_dir=out)
  text = capsys.readouterr().out
  assert "case1" in text and "case2" in text and "max|psi|@Ts" in text and str(out) in text
  assert "os_pos[%] per edge" in text and "e_pos(end)[m]" in text
  assert text.count("min-time bound") == 1  # beside case 2 only
  data = json.loads((out / "paper.json").read_text())
  b = data["cases"]["case2"]["min_time_bound"]
  assert "min_time_bound" not in data["cases"]["case1"]
  assert b["distance"] == 0.5 and b["psi_max"] == bench.PSI_BOUND and b["exact"]
  assert b["time"] == pytest.approx(2 * np.sqrt(0.5 / b["accel"])) and 5 < b["time"] < 7
  assert set(data["cases"]) == {"case1", "case2"}
  assert "NXTway-GS" in data["robot"]
  for case, entry in data["cases"].items():
    assert len(entry["rows"]) == 2
    for fig in entry["figures"]:
      assert Path(fig).exists()
    for r in entry["rows"]:
      assert r["log"].endswith(".mcap")
  assert len(list(out.glob("*.png"))) == 2
  assert len(list(out.glob("*.mcap"))) == 4
  assert not list(out.glob("*.part"))


@pytest.mark.parametrize("plants", ["gazebo", "mujoco,", ""])
def test_cli_rejects_bad_plants(capsys, plants):
  """Refused while parsing (before any work), one line naming --plants, exit 2."""
  with pytest.raises(SystemExit) as e:
    cli.main(["bench", "paper", "--plants", plants, "--no-log"])
  assert e.value.code == cli.EXIT_USAGE
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "--plants" in err[0], err


def test_cli_plants_are_case_insensitive():
  args = cli.build_parser().parse_args(["bench", "paper", "--plants", "MuJoCo, Analytic"])
  assert args.plants == ("mujoco", "analytic")
  assert cli.build_parser().parse_args(["bench", "paper"]).plants == ("mujoco", "analytic")


@pytest.mark.slow
def test_sweep_smoke(robot, tmp_path):
  res = bench.run_sweep(out=tmp_path, robot=robot, smoke=True, echo=lambda *_: None)
  assert (tmp_path / "sweep.json").exists()
  labels = [r["label"] for r in res["rows"]]
  # LQRs, the paper's variants at p = 10, m = 2, the prestabilised MPC at N = 30
  assert labels[:2] == ["LQR", "LQR clipped 5V"] and len(labels) == 3 + len(bench.sweep_variants())
  pre = res["rows"][-1]
  assert pre["p"] == pre["m"] == bench.PRESTAB_N and "pre-stabilised" in pre["label"]
  assert pre["cond_P"] < 10 and pre["largest_tracked_m"] == max(bench.SMOKE_AMPLITUDES)
  for r in res["rows"]:
    runs = r["runs"]
    # the scan stops at the first fall and reports the amplitude before it
    statuses = [x["status"] for x in runs]
    assert all(s == "completed" for s in statuses[:-1])
    if r["first_fall_m"] is None:  # survived the whole scan
      assert statuses[-1] == "completed" and r["largest_m"] == runs[-1]["amplitude_m"]
    else:
      assert statuses[-1] != "completed" and runs[-1]["amplitude_m"] == r["first_fall_m"]
    assert r["largest_tracked_m"] is None or r["largest_tracked_m"] <= r["largest_m"]
  falls = [r["first_fall_m"] is not None for r in res["rows"]]
  assert any(falls) and not all(falls)  # both branches above were taken
  bounded = next(r for r in res["rows"] if r["label"] == "MPC |u|<=5V |psi|<=0.01")
  lqr_u = next(r for r in res["rows"] if r["label"] == "LQR clipped 5V")
  assert bounded["largest_m"] == max(bench.SMOKE_AMPLITUDES)
  assert lqr_u["first_fall_m"] is not None


def test_step_response_lead_ignores_anticipation():
  """A previewing controller leaves the old reference before the next change."""
  t = np.arange(0, 10, 0.01)
  r = np.where((t >= 1) & (t < 6), 1.0, 0.0)
  y = np.clip((t - 1.0) / 0.5, 0, 1)  # reaches 1 at t = 1.5
  y = np.where(t >= 5.2, np.clip(1 - (t - 5.2) / 0.5, 0, 1), y)  # leaves 0.8 s early
  ov0, ts0 = metrics.step_response(t, y, r)
  ov1, ts1 = metrics.step_response(t, y, r, lead=1.0)
  assert ts0 == float("inf")  # judged up to the next change: never settled
  assert ts1 == pytest.approx(0.48, abs=0.011)  # |y - 1| <= 0.05 from t = 1.475 on
  assert ov1 == 0.0


def test_record_metrics_report_control_instant_pitch(robot):
  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.sim.scenarios import Scenario

  sc = Scenario(name="tilt", duration=1.0, initial=(0.0, 0.05, 0.0, 0.0, 0.0, 0.0))
  ep = sim.run(robot, LQRController(robot.params), sc)
  m = ep.metrics()
  assert m["max_abs_psi_ctrl"] == pytest.approx(np.abs(ep.xc[:, 1]).max())
  assert m["max_abs_psi_ctrl"] <= m["max_abs_psi"]
  assert m["max_abs_u_cmd"] == pytest.approx(np.abs(ep.u_cmd).max())


def test_a_policy_row_equals_the_controller_it_encodes(robot, tmp_path):
  """`bench paper --policy FILE` adds a row per case; a linear policy that
  encodes the dlqr gain gives the LQR's row (case 1: no input reaches the
  supply, so the policy's [-1, 1] clip never acts)."""
  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.controllers.policy import LinearPolicy

  lqr = LQRController(robot.params)
  path = LinearPolicy.from_gain(lqr.K, v_supply=robot.params.v_supply).save(tmp_path / "lqr.npz")
  specs = [s for s in bench.case_controllers("case1") if s.key == "lqr"] + [bench.policy_spec(path)]
  res = bench.run_case("case1", robot=robot, plants=("mujoco",), specs=specs)
  a, b = _row(res, "lqr"), _row(res, "policy")
  assert b["label"] == "policy (lqr.npz)" and b["status"] == "completed"
  for k in ("max_abs_psi", "max_abs_u_cmd", "rms_theta", "rms_phi", "final_pos_error_m"):
    assert b[k] == pytest.approx(a[k], rel=1e-9, abs=1e-12), k


def test_bench_paper_refuses_a_bad_policy_file_in_one_line(tmp_path, cli_run):
  bad = tmp_path / "nope.npz"
  bad.write_bytes(b"not a policy")
  code, out, err = cli_run(["bench", "paper", "--policy", str(bad), "--out", str(tmp_path / "o")])
  assert code == 2 and "--policy" in err and str(bad) in err and "Traceback" not in err
  assert len(err.strip().splitlines()) == 1
  assert not (tmp_path / "o" / "paper.json").exists()
