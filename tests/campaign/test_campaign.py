"""Campaign specs, factor draws and episodes (no cluster: tests/campaign/test_cluster.py)."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import pytest

from twsbr_mj.campaign import dataset, episode, factors, replay
from twsbr_mj.campaign import spec as specs
from twsbr_mj.campaign.factors import CampaignError
from twsbr_mj.robot.params import RobotParams

BASE = {
  "name": "t",
  "samples": 3,
  "seed": 7,
  "scenarios": [{"name": "short", "duration": 0.5, "initial": {"psi": 0.05}}],
  "controller": [{"key": "lqr", "kind": "lqr"}, {"key": "mpc_u", "kind": "mpc", "u_limit": 5.0}],
  "factors": {
    "robot.M": {"dist": "relative", "spread": 0.2},
    "initial.psi": {"dist": "uniform", "low": -0.05, "high": 0.05},
  },
}


def spec_with(**changes):
  d = json.loads(json.dumps(BASE))
  d.update(changes)
  return specs.from_dict(d)


# --- the spec: everything refused before any episode runs, naming the field ---


@pytest.mark.parametrize(
  "changes, expected",
  [
    ({"sampels": 3}, "unknown field 'sampels'"),
    ({"samples": 0}, "samples"),
    ({"factors": {"robot.M": {"dist": "relative", "spread": -0.2}}}, "factors.'robot.M'.spread"),
    (
      {"factors": {"robot.M": {"dist": "uniform", "low": -0.1, "high": 0.5}}},
      "reaches robot.M = -0.1, but robot.M must be > 0",
    ),
    ({"factors": {"robot.M": {"dist": "normal", "mean": 0.6, "std": 0.1}}}, "reaches robot.M = -inf"),
    ({"factors": {"robot.Mass": {"dist": "relative", "spread": 0.1}}}, "unknown factor 'robot.Mass'"),
    ({"factors": {"robot.M": {"dist": "triangular"}}}, "factors.'robot.M'.dist"),
    ({"factors": {"robot.M": {"dist": "uniform", "low": 0.5}}}, "missing field 'high'"),
    ({"factors": {"robot.M": {"dist": "uniform", "low": 0.7, "high": 0.5}}}, "must be below high"),
    (
      {"factors": {"push.force": {"dist": "uniform", "low": 0.0, "high": 1.0}}},
      "scenario 'short' has no push",
    ),
    ({"sweep": {"robot.M": [0.5, 0.7]}}, "both sampled"),
    ({"sweep": {"robot.H": [0.1, -0.1]}}, "robot.H = -0.1 is invalid"),
    ({"controller": [{"kind": "lqr", "psi_limit": 0.01}]}, "unknown field 'psi_limit'"),
    ({"controller": [{"kind": "mpc", "u_limit": -5}]}, "u_limit"),
    ({"controller": [{"kind": "pid"}]}, "controller[0].kind"),
    ({"controller": [{"kind": "lqr"}, {"kind": "lqr"}]}, "key 'lqr' appears twice"),
    ({"sensing": [{"profile": "nxt", "estimator": "none"}]}, "measures"),
    ({"sensing": ["nope"]}, "sensing[0]"),
    ({"scenarios": ["nope"]}, "scenarios[0]"),
    ({"factors": {"initial.psi": {"dist": "uniform", "low": -1.5, "high": 0.1}}}, "initial.psi"),
    ({"physics": {"integrater": "rk4"}}, "physics: unknown field 'integrater'"),
    ({"physics": {"integrator": "leapfrog"}}, "physics: SimOptions.integrator"),
    ({"physics": {"timestep": -0.001}}, "physics: SimOptions.timestep"),
    ({"physics": {"contact_cone": "round"}}, "physics: SimOptions.contact_cone"),
    ({"physics": {"timestep": 0.003}}, "physics.timestep with controller 'lqr'"),
    ({"physics": "rk4"}, "physics must be a table"),
  ],
)
def test_bad_specs_are_refused_naming_the_field(changes, expected):
  with pytest.raises(CampaignError) as e:
    spec_with(**changes)
  assert expected in str(e.value)
  assert "\n" not in str(e.value)


def test_builtin_campaigns_load_full_and_smoke():
  for name in specs.BUILTIN:
    full, smoke = specs.load(name), specs.load(name, smoke=True)
    assert smoke.n_episodes < full.n_episodes
    assert smoke.digest() != full.digest()
  rob = specs.load("robustness")
  assert [s.name for s in rob.scenarios] == ["paper_case1", "paper_case2"]
  assert set(rob.factors) == {"robot.M", "robot.H", "robot.R_m", "robot.K_t", "robot.R", "robot.m"}
  assert all(d.dist == "relative" and d.spread == 0.2 for d in rob.factors.values())
  assert rob.samples >= 200


def test_identity_round_trips_and_a_change_is_named():
  s = spec_with()
  again = specs.from_identity(json.loads(json.dumps(s.identity())))
  assert again.identity() == s.identity() and again.digest() == s.digest()
  other = spec_with(samples=4)
  assert specs.difference(s.identity(), other.identity()) == "samples: was 3, now 4"
  d = specs.difference(
    s.identity(), spec_with(factors={"robot.M": {"dist": "relative", "spread": 0.1}}).identity()
  )
  assert d.startswith("factors.robot.M.spread: was 0.2, now 0.1")


def test_changed_spec_under_an_existing_folder_is_refused(tmp_path):
  out = tmp_path / "c"
  dataset.open_folder(out, spec_with())
  dataset.open_folder(out, spec_with())  # the same spec: fine (resume)
  with pytest.raises(CampaignError, match=r"holds another campaign: seed: was 7, now 8"):
    dataset.open_folder(out, spec_with(seed=8))
  # the physics are part of what the rows depend on, defaults included
  with pytest.raises(CampaignError, match=r"holds another campaign: physics.integrator: was 'rk4', now"):
    dataset.open_folder(out, spec_with(physics={"integrator": "implicitfast", "timestep": 0.0005}))


def test_the_physics_table_sets_the_plant_and_is_recorded():
  from twsbr_mj.robot.mjmodel import SimOptions

  assert spec_with().physics == dataclasses.asdict(SimOptions())  # absent: the defaults, recorded
  old = {
    "integrator": "implicitfast",
    "timestep": 0.0005,
    "contact_timeconst": 0.001,
    "contact_cone": "pyramidal",
  }
  s = spec_with(physics=old)
  assert s.sim_options == SimOptions(**old)
  again = specs.from_identity(json.loads(json.dumps(s.identity())))
  assert again.sim_options == s.sim_options and again.digest() == s.digest()
  # an episode runs on those settings: its row is a direct run's on that plant
  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.robot.mjmodel import RobotModel
  from twsbr_mj.sim import runner as sim

  row = episode.run_episode(s, 0)
  values = episode.sample_values(s, 0, s.cells[0])
  robot = RobotModel(RobotParams(M=values["robot.M"]), SimOptions(**old))
  sc = s.scenarios[0].with_changes(initial=(0.0, values["initial.psi"], 0, 0, 0, 0))
  rec = sim.run(robot, LQRController(RobotParams()), sc)
  m = rec.metrics()
  assert (row["max_abs_psi"], row["rms_theta"], row["max_abs_u"]) == (
    m["max_abs_psi"],
    m["rms_theta"],
    m["max_abs_u"],
  )
  default = episode.run_episode(spec_with(), 0)
  assert default["rms_theta"] != row["rms_theta"]  # the settings matter


def test_an_identity_of_another_spec_version_is_refused_in_one_line():
  identity = spec_with().identity()
  identity["version"] = 1
  del identity["physics"]
  with pytest.raises(CampaignError, match=r"spec version 1; this version reads 2") as e:
    specs.from_identity(identity)
  assert "\n" not in str(e.value)


# --- factor draws ---------------------------------------------------------------


def test_draws_have_one_stream_per_factor():
  a = spec_with()
  b = spec_with(factors={**BASE["factors"], "robot.H": {"dist": "relative", "spread": 0.1}})
  cell = a.cells[0]
  for sample in range(5):
    va, vb = episode.sample_values(a, sample, cell), episode.sample_values(b, sample, cell)
    assert va["robot.M"] == vb["robot.M"] and va["initial.psi"] == vb["initial.psi"]
  # different samples, different robots; same sample, same values in every cell
  assert episode.sample_values(a, 0, cell) != episode.sample_values(a, 1, cell)


def test_distributions_against_closed_forms_and_scipy():
  from scipy import stats

  rel = factors.Distribution("relative", spread=0.2)
  uni = factors.Distribution("uniform", low=0.1, high=0.3)
  nrm = factors.Distribution("normal", mean=0.6, std=0.2, low=0.3, high=1.0)
  for u in (0.0, 0.1, 0.5, 0.9, 0.999):
    assert rel.draw(u, 0.6) == pytest.approx(0.6 * (0.8 + 0.4 * u), rel=1e-15)
    assert uni.draw(u, 99.0) == pytest.approx(0.1 + 0.2 * u, rel=1e-15)
    ref = stats.truncnorm.ppf(u, (0.3 - 0.6) / 0.2, (1.0 - 0.6) / 0.2, loc=0.6, scale=0.2)
    assert nrm.draw(u, 0.0) == pytest.approx(ref, abs=1e-9)
  # the streams are uniform: 4000 draws pass a Kolmogorov-Smirnov test
  q = [factors.quantile(0, k, "robot.M") for k in range(4000)]
  assert stats.kstest(q, "uniform").pvalue > 1e-3


def test_episode_index_is_sample_major():
  s = spec_with(
    sweep={"reference.theta.amplitude": [0.0, 0.1]},
    scenarios=[
      {
        "name": "short",
        "duration": 0.5,
        "reference": [{"signal": "theta", "shape": "step", "amplitude": 0.1}],
      }
    ],
  )
  assert s.n_episodes == 3 * 2 * 2
  seen = [s.locate(k) for k in range(s.n_episodes)]
  assert [x[0] for x in seen] == [0] * 4 + [1] * 4 + [2] * 4
  assert {(x[0], x[1].index, x[2].key) for x in seen} == {
    (a, b, c) for a in range(3) for b in range(2) for c in ("lqr", "mpc_u")
  }


# --- episodes -------------------------------------------------------------------


def test_episode_row_matches_a_direct_run():
  """A row's metrics are those of sim.run on the sampled robot, by hand."""
  from twsbr_mj.controllers.mpc import MPCController
  from twsbr_mj.robot.mjmodel import RobotModel
  from twsbr_mj.sim import runner as sim
  from twsbr_mj.sim.record import MetricOptions

  s = spec_with()
  row = episode.run_episode(s, 3)  # sample 1, mpc_u
  assert (row["sample"], row["controller"]) == (1, "mpc_u")
  sample_values = episode.sample_values(s, 1, s.cells[0])
  robot = RobotModel(RobotParams(M=sample_values["robot.M"]))
  sc = s.scenarios[0].with_changes(initial=(0.0, sample_values["initial.psi"], 0, 0, 0, 0))
  rec = sim.run(
    robot,
    MPCController(RobotParams(), u_limit=5.0),
    sc,
    metrics=MetricOptions(u_limit=5.0, lead=MPCController().preview * 0.1),
  )
  m = rec.metrics()
  for k in ("max_abs_psi", "max_abs_u", "max_abs_u_cmd", "rms_theta", "frac_at_limit", "periods"):
    assert row[k] == m[k], k
  assert row["status"] == rec.status.value == "completed"
  assert row["robot_M"] == sample_values["robot.M"]
  assert row["u_bound"] == 5.0 and math.isnan(row["psi_bound"])
  assert row["violates_u"] is False and row["violates_psi"] is False


def test_an_invalid_sampled_robot_is_a_row_not_a_crash():
  # bypass the load-time checks: a robot whose derived quantities are invalid
  s = spec_with()
  s = dataclasses.replace(s, factors={"robot.M": factors.Distribution("uniform", low=-2, high=-1)})
  row = episode.run_episode(s, 0)
  assert row["status"] == "invalid" and "'M'" in row["message"]
  assert row["robot_M"] < 0


@pytest.mark.parametrize("where", ["plan", "run"])
def test_a_raising_episode_is_a_row_with_status_error(monkeypatch, where):
  from twsbr_mj.sim import lockstep
  from twsbr_mj.sim import runner as sim

  def broken(*a, **k):
    raise RuntimeError("boom")

  def broken_loop(*a, **k):
    yield from ()
    raise RuntimeError("boom")

  if where == "plan":
    monkeypatch.setattr(sim, "plan", broken)
  else:
    monkeypatch.setattr(lockstep, "closed_loop", broken_loop)
  s = spec_with()
  rows = episode.run_episodes(s, range(s.n_episodes))
  assert len(rows) == s.n_episodes >= 2
  for row in rows:
    assert row["status"] == "error" and row["message"] == "RuntimeError: boom", row
    assert row["wall_s"] >= 0


def test_rows_fit_the_schema_and_parquet_round_trips(tmp_path):
  import pyarrow.parquet as pq

  s = spec_with()
  out = tmp_path / "c"
  dataset.open_folder(out, s)
  w = dataset.RowWriter(out, s)
  rows = episode.run_batch(s.identity(), s.digest(), range(s.n_episodes))
  assert len(w.add(rows)) == s.n_episodes
  assert w.add(rows[:2]) == []  # a row twice is never written twice
  w.flush()
  dataset.finalise(out, s)
  t = pq.read_table(out / "episodes.parquet").sort_by("episode")
  assert t.column("episode").to_pylist() == list(range(s.n_episodes))
  assert [replay.compare(a, b) for a, b in zip(rows, t.to_pylist())] == [[]] * len(rows)
  assert [r["wall_s"] for r in rows] == t.column("wall_s").to_pylist()
  meta = json.loads(t.schema.metadata[b"twsbr.campaign"])
  assert meta == json.loads(json.dumps(s.identity(), sort_keys=True))
  assert json.loads(t.schema.metadata[b"twsbr.factors"]) == ["robot.M", "initial.psi"]


def test_finalise_refuses_missing_and_repeated_episodes(tmp_path):
  s = spec_with()
  rows = episode.run_batch(s.identity(), s.digest(), range(s.n_episodes))
  out = tmp_path / "c"
  dataset.open_folder(out, s)
  first = dataset.RowWriter(out, s)
  first.add(rows[:-1])
  first.flush()
  with pytest.raises(CampaignError, match="5 rows for 5 of 6 episodes"):
    dataset.finalise(out, s)
  second = dataset.RowWriter(out, s)  # a writer that does not know what is written
  second.add(rows[-2:])
  second.flush()
  with pytest.raises(CampaignError, match="7 rows for 6 of 6 episodes"):
    dataset.finalise(out, s)
  assert not dataset.is_complete(out)


def test_duckdb_reads_the_dataset_without_twsbr(tmp_path):
  duckdb = pytest.importorskip("duckdb")
  s = spec_with()
  out = tmp_path / "c"
  dataset.open_folder(out, s)
  w = dataset.RowWriter(out, s)
  w.add(episode.run_batch(s.identity(), s.digest(), range(s.n_episodes)))
  w.flush()
  dataset.finalise(out, s)
  con = duckdb.connect()
  n, distinct, fell = con.execute(
    f"SELECT count(*), count(DISTINCT episode), sum(CASE WHEN status = 'fell' THEN 1 ELSE 0 END) "
    f"FROM '{out / 'episodes.parquet'}'"
  ).fetchone()
  assert (n, distinct) == (s.n_episodes, s.n_episodes) and fell == 0


# --- the command line -------------------------------------------------------------


def _twsbr(*args, cwd=None):
  return subprocess.run(
    [sys.executable, "-m", "twsbr_mj.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
  )


@pytest.mark.parametrize(
  "args, expected",
  [
    (["campaign", "nope"], "unknown campaign 'nope'"),
    (["campaign", "push", "--workers", "0"], "--workers"),
    (["campaign", "push", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "give one of them"),
    (["campaign", "push", "--episode", "3"], "--episode does not apply"),
    (["campaign", "run", "push", "--episode", "3"], "--episode does not apply to twsbr campaign run"),
    (["campaign", "run"], "needs a spec"),
    (["campaign", "report", "x", "--smoke"], "--smoke does not apply to twsbr campaign report"),
    (["campaign", "report"], "needs the campaign's folder"),
    (["campaign", "replay", ".", "--episode", "0"], "no campaign folder"),
    (["campaign", "replay", "."], "needs --episode K"),
  ],
)
def test_cli_refuses_bad_input_with_one_line(args, expected, tmp_path):
  r = _twsbr(*args, cwd=tmp_path)
  assert r.returncode == 2, r.stderr
  assert expected in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
  assert "Traceback" not in r.stderr


def test_cli_refuses_a_bad_spec_file_naming_the_factor(tmp_path):
  path = tmp_path / "bad.toml"
  path.write_text(
    '[[controller]]\nkind = "lqr"\n[factors]\n"robot.M" = {dist = "normal", mean = 0.6, std = 0.1}\n'
  )
  r = _twsbr("campaign", str(path), "--out", str(tmp_path / "o"), cwd=tmp_path)
  assert r.returncode == 2 and "robot.M" in r.stderr and "Traceback" not in r.stderr
  assert not (tmp_path / "o" / "parts").exists()  # refused before anything ran


def test_progress_line():
  from twsbr_mj.campaign.progress import Progress

  p = Progress(enabled=False)
  assert p.line(0, 100, 0, now=0.0).startswith("[------------------------] 0/100")
  line = p.line(50, 100, 3, now=10.0)
  assert "50/100 episodes" in line and "falls 3" in line and "5.00 ep/s" in line
  assert "ETA 10s" in line


def test_docs_print_the_schema_as_declared():
  from pathlib import Path

  from twsbr_mj.campaign.schema import describe

  docs = (Path(__file__).resolve().parents[2] / "docs" / "campaigns.md").read_text()
  assert describe() in docs


def test_the_policy_example_draws_the_robustness_robots(tmp_path, monkeypatch):
  """examples/robustness_policy.toml pairs a policy with the model-based
  controllers on the robots of `twsbr campaign robustness`: the same draws."""
  from pathlib import Path

  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.controllers.policy import LinearPolicy

  example = Path(__file__).resolve().parents[2] / "examples" / "robustness_policy.toml"
  monkeypatch.chdir(tmp_path)  # the spec's policy path is the working directory's
  (tmp_path / "out" / "ars").mkdir(parents=True)
  LinearPolicy.from_gain(LQRController(RobotParams()).K, v_supply=RobotParams().v_supply).save(
    tmp_path / "out" / "ars" / "policy.npz"
  )
  spec, rob = specs.load(example), specs.load("robustness")
  assert [c.key for c in spec.controllers] == ["lqr", "mpc_u_psi", "tube", "policy"]
  assert spec.factors == rob.factors and spec.seed == rob.seed and spec.samples == rob.samples
  for k in (0, 7, 199):
    assert episode.sample_values(spec, k, spec.cells[1]) == episode.sample_values(rob, k, rob.cells[1])
