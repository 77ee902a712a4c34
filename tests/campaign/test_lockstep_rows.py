"""A task's episodes run in lock step (issue 24): its rows equal, in every
deterministic column, the rows of each episode run alone in a fresh process
state, also when several episodes of one controller are under way at once
(each holds its own controller object: catalog's slots), with sensing and a
sampled robot the campaign refuses in the same task."""

from __future__ import annotations

import dataclasses
import math

from twsbr_mj.campaign import episode, factors
from twsbr_mj.campaign import spec as specs
from twsbr_mj.campaign.schema import DETERMINISTIC
from twsbr_mj.controllers import catalog
from twsbr_mj.robot.params import RobotParams

SPEC = {
  "name": "lockstep",
  "samples": 5,
  "seed": 11,
  "sensing": [{"profile": "ideal"}, {"profile": "nxt", "estimator": "kf"}],
  "scenarios": [{"name": "tilt2", "duration": 1.0, "initial": {"psi": 0.06}}],
  "controller": [
    {"key": "lqr", "kind": "lqr"},
    {"key": "mpc", "kind": "mpc", "u_limit": 5.0, "psi_limit": 0.01},
  ],
  "factors": {
    "robot.M": {"dist": "relative", "spread": 0.3},
    "initial.psi": {"dist": "uniform", "low": -0.1, "high": 0.1},
  },
}


def _same(a: dict, b: dict) -> list[str]:
  return [
    k
    for k in DETERMINISTIC
    if not (a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])))
  ]


def test_a_task_in_lock_step_gives_the_rows_of_its_episodes_alone(monkeypatch):
  spec = specs.from_dict(SPEC)
  n = spec.n_episodes
  together = episode.run_batch(spec.identity(), spec.digest(), range(n))
  alone = []
  for k in range(n):
    monkeypatch.setattr(catalog, "_DESIGNED", {})  # alone: nothing designed before
    alone.append(episode.run_episode(spec, k))
  assert {r["status"] for r in alone} == {"completed"}
  assert {r["sensing"] for r in alone} == {"ideal", "nxt+kf"}
  for a, b in zip(alone, together):
    assert _same(a, b) == [], (a["episode"], _same(a, b))
    assert b["wall_s"] > 0


def test_episodes_under_way_at_once_hold_their_own_controllers():
  a = catalog.build("lqr", RobotParams(), cache=True)
  assert catalog.build("lqr", RobotParams(), cache=True) is a
  b = catalog.build("lqr", RobotParams(), cache=True, slot=1)
  assert b is not a and catalog.build("lqr", RobotParams(), cache=True, slot=1) is b
  assert (b.K == a.K).all()


def test_a_refused_robot_in_the_task_is_its_row_and_the_others_run():
  spec = specs.from_dict(SPEC)
  # a factor that makes every second sample's robot invalid (M < 0): refused in the task, not run
  bad = dataclasses.replace(spec, factors={"robot.M": factors.Distribution("uniform", low=-0.5, high=1.0)})
  rows = episode.run_episodes(bad, range(bad.n_episodes))
  statuses = [r["status"] for r in rows]
  assert "invalid" in statuses and "completed" in statuses, statuses
  for r in rows:
    if r["status"] == "invalid":
      assert r["robot_M"] <= 0 and "'M'" in r["message"]


def test_tasks_are_the_specs_size_cut_to_keep_every_worker_fed():
  from twsbr_mj.campaign import engine

  per_worker = engine.MIN_TASKS_PER_WORKER
  assert engine.task_size(12, 2400, 2) == 12  # the robustness campaign: one sample's episodes
  assert engine.task_size(12, 150, 2) == 4  # 150 // 32: 38 tasks, 19 per worker
  assert engine.task_size(12, 150, 1) == 9
  assert engine.task_size(12, 3, 2) == 1
  for n, w in [(150, 2), (200, 2), (2400, 2), (97, 3), (5, 4)]:
    size = engine.task_size(12, n, w)
    tasks = list(engine.batches(range(n), size))
    assert sum(map(len, tasks)) == n and 1 <= size <= 12
    assert len(tasks) >= min(n, per_worker * w)  # every worker gets its share of tasks
    assert size == 12 or math.ceil(n / (size + 1)) < per_worker * w  # cut no further than needed


def test_a_task_of_long_episodes_runs_in_groups_within_the_memory_bound(monkeypatch):
  from twsbr_mj.sim import lockstep

  spec = specs.from_dict(SPEC)
  widths = []
  real = lockstep.execute_together

  def counting(plans, **kw):
    widths.append(len(plans))
    return real(plans, **kw)

  monkeypatch.setattr(lockstep, "execute_together", counting)
  rows = episode.run_episodes(spec, range(8))
  assert widths == [8]
  one = episode._start(spec, 0, slot=0, observers_for=None, robot_cache=None).plan.size
  widths.clear()
  monkeypatch.setattr(episode, "LOCKSTEP_MEMORY", int(3.5 * one))  # three records fit, not four
  again = episode.run_episodes(spec, range(8))
  assert widths == [3, 3, 2]
  assert [_same(a, b) for a, b in zip(rows, again)] == [[]] * 8
