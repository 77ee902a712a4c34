"""A campaign worker designs each controller once (controllers.catalog's cache,
issue 24): the rows are those of controllers designed afresh for every episode,
in any order, delay predictors and MPC solvers included."""

from __future__ import annotations

import math

import pytest

from twsbr_mj.campaign import episode
from twsbr_mj.campaign import spec as specs
from twsbr_mj.campaign.schema import DETERMINISTIC
from twsbr_mj.controllers import catalog
from twsbr_mj.robot.params import RobotParams

SPEC = """
name = "design_cache"
samples = 2
seed = 3
sensing = [{profile = "ideal", delay = 0.0}, {profile = "ideal", delay = 0.1}]
[[scenario]]
name = "tilt3"
duration = 0.6
initial = {psi = 0.05}
[[controller]]
key = "lqr"
kind = "lqr"
[[controller]]
key = "lqt"
kind = "lqt"
[[controller]]
key = "mpc_u_psi"
kind = "mpc"
u_limit = 5.0
psi_limit = 0.01
[[controller]]
key = "mpc_pre"
kind = "mpc"
formulation = "prestabilised"
p = 10
u_limit = 5.0
psi_limit = 0.01
[[controller]]
key = "mpc_pred"
kind = "mpc"
u_limit = 5.0
compensate_delay = true
[factors]
"robot.M" = {dist = "relative", spread = 0.2}
"initial.psi" = {dist = "uniform", low = -0.08, high = 0.08}
"""


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
  path = tmp_path_factory.mktemp("spec") / "design_cache.toml"
  path.write_text(SPEC)
  return specs.load(path)


def _same(a: dict, b: dict) -> bool:
  return all(
    a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])) for k in DETERMINISTIC
  )


def test_cached_designs_give_the_rows_of_fresh_designs_in_any_order(spec, monkeypatch):
  n = spec.n_episodes
  cached = {r["episode"]: r for r in episode.run_batch(spec.identity(), spec.digest(), range(n))}
  backwards = {
    r["episode"]: r for r in episode.run_batch(spec.identity(), spec.digest(), range(n - 1, -1, -1))
  }
  monkeypatch.setattr(
    catalog, "_designed", lambda kind, params, options, slot=0: catalog._constructor(kind)(params, **options)
  )
  fresh = {k: episode.run_episode(spec, k) for k in range(n)}
  assert {r["status"] for r in fresh.values()} == {"completed"}
  for k in range(n):
    assert _same(cached[k], fresh[k]), (k, cached[k]["controller"], cached[k]["sensing"])
    assert _same(backwards[k], fresh[k]), (k, backwards[k]["controller"], backwards[k]["sensing"])


def test_the_cache_returns_the_designed_object_and_a_new_predictor():
  opts = {"u_limit": 5.0, "psi_limit": 0.01}
  a = catalog.build("mpc", RobotParams(), opts, cache=True)
  assert catalog.build("mpc", RobotParams(), dict(opts), cache=True) is a
  assert catalog.build("mpc", RobotParams(), opts) is not a  # no cache unless asked
  assert catalog.build("mpc", RobotParams(M=0.9), opts, cache=True) is not a  # another robot
  assert catalog.build("mpc", RobotParams(), {**opts, "u_limit": 4.0}, cache=True) is not a
  p1 = catalog.build("lqr", RobotParams(), {"compensate_delay": True}, cache=True)
  p2 = catalog.build("lqr", RobotParams(), {"compensate_delay": True}, cache=True)
  assert p1 is not p2 and p1.inner is p2.inner
