"""Augmented random search: its parts against closed forms, its runs against themselves and the CLI."""

import json

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from twsbr_mj.controllers.lqr import LQRController  # noqa: E402
from twsbr_mj.controllers.policy import LinearPolicy  # noqa: E402
from twsbr_mj.rl import ars  # noqa: E402

# a tiny budget: a few directions on the short tilt scenario, started within +-0.03 rad
SMALL_TILT = {"factors": {"initial.psi": {"dist": "uniform", "low": -0.03, "high": 0.03}}}
TINY = dict(iterations=6, directions=6, top=3, scenarios=("tilt",), eval_every=6, env=SMALL_TILT)


def test_the_normaliser_merges_to_the_mean_and_variance_of_all_the_data():
  rng = np.random.default_rng(0)
  parts = [rng.normal(loc=3, scale=2, size=(k, 4)) for k in (5, 1, 17, 9)]
  parts[2][:, 3] = 7.0  # a constant entry: not normalised
  norm = ars.Normaliser.empty(4)
  for p in parts:
    norm.merge(len(p), p.sum(axis=0), (p * p).sum(axis=0))
  data = np.vstack(parts)
  np.testing.assert_allclose(norm.centre(), data.mean(axis=0), rtol=1e-12)
  np.testing.assert_allclose(norm.std()[:3], data.std(axis=0)[:3], rtol=1e-10)
  one = ars.Normaliser.empty(2)
  one.merge(3, np.array([6.0, 3.0]), np.array([14.0, 3.0]))  # entry 0 is 1, 2, 3; entry 1 is 1, 1, 1
  assert one.std()[1] == 1.0 and one.varied().tolist() == [True, False]


def test_the_settings_refuse_bad_values_naming_them():
  with pytest.raises(ars.TrainingError, match="top = 5 must be at most directions = 2"):
    ars.ARSSettings(directions=2, top=5)
  with pytest.raises(ars.TrainingError, match="step_size"):
    ars.ARSSettings(step_size=-1)


@pytest.mark.parametrize("normalise", ["v2", "scale", "none"])
def test_an_update_is_the_ars_v2t_step(monkeypatch, normalise):
  """One iteration against the update written out by hand from the returns it saw."""
  s = ars.ARSSettings(**{**TINY, "iterations": 1, "eval_every": 1, "normalise": normalise, "features": "raw"})
  seen = {}
  real = ars.rollout_task

  def spy(*args):
    out = real(*args)
    seen.setdefault("calls", []).append((args, out))
    return out

  monkeypatch.setattr(ars, "rollout_task", spy)
  res = ars.train(s)
  calls = seen["calls"]
  rollouts = [c for c in calls if len(c[0][4]) > 1]
  returns = np.array([r for _, out in rollouts for r in out["returns"]]).reshape(-1, 2)
  deltas = np.random.default_rng([s.seed, 0]).standard_normal((s.directions, 2, 9))
  top = np.argsort(-returns.max(axis=1), kind="stable")[: s.top]
  sigma = np.std(returns[top].ravel())
  step = sum((returns[i, 0] - returns[i, 1]) * deltas[i] for i in top)
  norm = ars.Normaliser.empty(9)
  for _, out in rollouts:
    norm.merge(out["count"], out["sum"], out["squares"])
  step[:, ~norm.varied()] = 0
  want = s.step_size / (s.top * sigma) * step
  if normalise == "scale":  # rescaled from the first iteration's std (1) to the statistics' std
    want = want * norm.std()
  np.testing.assert_allclose(res.policy.M, want, rtol=1e-12)
  # the policy saved normalises as the mode says
  if normalise == "v2":
    np.testing.assert_allclose(res.policy.mean, norm.centre(), rtol=1e-12)
  else:
    assert not res.policy.mean.any()
  np.testing.assert_allclose(res.policy.std, norm.std() if normalise != "none" else 1.0, rtol=1e-12)
  # every +/- pair ran on the same seeds (the same robot and start)
  for args, _ in rollouts:
    seeds = args[5]
    assert all(seeds[j] == seeds[j + 1] for j in range(0, len(seeds), 2))


def test_error_features_and_the_exported_policy_are_the_same_linear_map():
  T = ars.features("error", 1)
  rng = np.random.default_rng(2)
  obs = rng.normal(size=12)
  z = T @ obs
  x, y = obs[:6], obs[6:9]
  np.testing.assert_allclose(z[:6], x - np.array([y[0], y[1], 0, 0, y[2], 0]), rtol=1e-15)
  np.testing.assert_array_equal(z[6:], obs[6:])
  M, mean, std = rng.normal(size=(2, 12)), rng.normal(size=12), rng.uniform(0.5, 2, 12)
  for kind in ("error", "raw"):
    Tk = ars.features(kind, 1)
    p = ars.export(M, mean, std, Tk, preview=1, Ts=0.1)
    zk = obs if Tk is None else Tk @ obs
    np.testing.assert_allclose(p(obs), M @ ((zk - mean) / std), rtol=1e-10)


@pytest.mark.slow
def test_ars_on_a_tiny_budget_improves_on_the_zero_policy_and_is_reproducible(tmp_path):
  s = ars.ARSSettings(**TINY)
  a = ars.train(s, out=tmp_path)
  zero = a.curve[0]["eval_return"]  # the evaluation at the start is of M = 0
  final = a.curve[-1]["eval_return"]
  assert final > zero + 10.0, (zero, final)  # measured: -430 -> -1.5
  b = ars.train(s)
  np.testing.assert_array_equal(a.policy.M, b.policy.M)
  np.testing.assert_array_equal(a.policy.std, b.policy.std)
  saved = LinearPolicy.load(tmp_path / "policy.npz")
  np.testing.assert_array_equal(saved.M, a.policy.M)
  doc = json.loads((tmp_path / "curve.json").read_text())
  assert [c["iteration"] for c in doc["curve"]] == [1, 2, 3, 4, 5, 6]
  assert (tmp_path / "curve.png").stat().st_size > 0


@pytest.mark.slow
def test_a_resumed_run_is_the_run_it_would_have_been(tmp_path):
  s4 = ars.ARSSettings(**{**TINY, "iterations": 3})
  s2 = ars.ARSSettings(**{**TINY, "iterations": 2})
  ars.train(s2, out=tmp_path)
  resumed = ars.train(s4, out=tmp_path, resume=True)
  straight = ars.train(s4)
  np.testing.assert_array_equal(resumed.policy.M, straight.policy.M)
  assert len(resumed.curve) == 3
  with pytest.raises(ars.TrainingError, match="noise"):
    ars.train(ars.ARSSettings(**{**TINY, "noise": 0.5}), out=tmp_path, resume=True)


@pytest.mark.slow
def test_ars_from_a_perturbed_lqr_improves_it(robot):
  lqr = LQRController(robot.params, Ts=0.1)
  init = LinearPolicy.from_gain(0.5 * lqr.K, v_supply=robot.params.v_supply)  # 0.5 K falls on tilt
  s = ars.ARSSettings(iterations=3, directions=4, top=2, scenarios=("tilt",), eval_every=3, env={})
  res = ars.train(s, init=init)
  start, end = res.curve[0]["eval_return"], res.curve[-1]["eval_return"]
  assert start < -100 and end > start + 100, (start, end)  # measured: -281 -> -22


@pytest.mark.slow
def test_train_ars_smoke_writes_a_policy_that_runs_as_controller_policy(cli_run, tmp_path):
  code, out, err = cli_run(["train", "ars", "--smoke", "--workers", "0", "--out", str(tmp_path), "--quiet"])
  assert code == 0, err
  assert "policy: " in out and (tmp_path / "policy.npz").exists()
  code, out, err = cli_run(
    [
      "run",
      "--scenario",
      "tilt",
      "--controller",
      "policy",
      "--policy",
      str(tmp_path / "policy.npz"),
      "--json",
    ]
  )
  assert code == 0, err
  assert json.loads(out)["status"] in ("completed", "fell")


@pytest.mark.parametrize(
  "argv, message",
  [
    (["--top", "5", "--directions", "2"], "--top = 5 must be at most directions = 2"),
    (["--scenarios", "nowhere"], "--scenarios: "),
    (["--factors", "robot.M"], "--factors: "),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "give one of them"),
    (["--init", "/no/such.npz"], "--init: "),
  ],
)
def test_bad_training_options_exit_2_with_one_line(cli_run, tmp_path, argv, message):
  code, out, err = cli_run(["train", "ars", "--out", str(tmp_path), "--workers", "0", *argv][:None])
  if "--scheduler" in argv:
    code, out, err = cli_run(["train", "ars", "--out", str(tmp_path), *argv])
  assert code == 2, (out, err)
  assert message in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.slow
@pytest.mark.cluster
def test_rollouts_on_a_two_worker_dask_cluster_give_the_same_policy(tmp_path):
  s = ars.ARSSettings(**{**TINY, "iterations": 2})
  runner = ars.DaskRunner(workers=2)
  try:
    on_dask = ars.train(s, runner=runner)
  finally:
    runner.close()
  here = ars.train(s)
  np.testing.assert_array_equal(on_dask.policy.M, here.policy.M)
  assert on_dask.workers == 2


@pytest.mark.slow
@pytest.mark.cluster
def test_train_ars_smoke_on_two_dask_workers_gives_the_in_process_policy(cli_run, tmp_path):
  code, out, err = cli_run(
    ["train", "ars", "--smoke", "--workers", "2", "--out", str(tmp_path / "d"), "--quiet"]
  )
  assert code == 0, err
  assert "on 2 workers" in out
  code, out, err = cli_run(
    ["train", "ars", "--smoke", "--workers", "0", "--out", str(tmp_path / "l"), "--quiet"]
  )
  assert code == 0, err
  a, b = LinearPolicy.load(tmp_path / "d" / "policy.npz"), LinearPolicy.load(tmp_path / "l" / "policy.npz")
  np.testing.assert_array_equal(a.M, b.M)
  np.testing.assert_array_equal(a.mean, b.mean)
