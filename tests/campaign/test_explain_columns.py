"""The campaign columns that explain a fall, and the built-in specs of issue 20.

* ``spectral_radius``: against the eigenvalues of Ad - Bd K on the sampled
  robot, discretised here by scipy's matrix exponential (an LQR row), and
  against linear_law on a delayed cell;
* the solver-failure split: against a count by hand on a stub record.
"""

import types

import numpy as np
import pytest
from scipy import linalg

from twsbr_mj.campaign import episode
from twsbr_mj.campaign import spec as specs
from twsbr_mj.campaign.schema import FIELD
from twsbr_mj.controllers import catalog, linear_law
from twsbr_mj.controllers.base import ControlStatus
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams


def _spec(**changes):
  d = {
    "name": "explain",
    "samples": 2,
    "seed": 3,
    "scenarios": [{"name": "short", "duration": 0.3, "initial": {"psi": 0.03}}],
    "controller": [{"key": "lqr", "kind": "lqr"}],
    "factors": {"robot.H": {"dist": "relative", "spread": 0.2}},
  }
  d.update(changes)
  return specs.from_dict(d)


def test_the_spectral_radius_column_is_the_sampled_robots_closed_loop():
  s = _spec()
  row = episode.run_episode(s, 1)
  H = episode.sample_values(s, 1, s.cells[0])["robot.H"]
  A, B, _ = analytic.linearize(RobotParams(H=H))
  M = np.zeros((8, 8))
  M[:6, :6], M[:6, 6:] = A, B
  E = linalg.expm(M * 0.1)
  K = catalog.build("lqr", RobotParams()).K  # designed on the nominal robot
  expect = float(np.abs(np.linalg.eigvals(E[:6, :6] - E[:6, 6:] @ K)).max())
  assert row["spectral_radius"] == pytest.approx(expect, abs=1e-9)
  assert FIELD["spectral_radius"].type == "float64"


def test_a_delayed_cell_gets_the_delayed_loop_and_the_predictor_changes_it():
  s = _spec(
    sensing=[{"profile": "ideal", "delay": 0.05}],
    controller=[{"key": "lqr", "kind": "lqr"}, {"key": "lqr_pred", "kind": "lqr", "compensate_delay": True}],
  )
  plain, pred = episode.run_episode(s, 0), episode.run_episode(s, 1)
  H = episode.sample_values(s, 0, s.cells[0])["robot.H"]
  c = catalog.build("lqr", RobotParams())
  assert plain["spectral_radius"] == pytest.approx(
    linear_law.spectral_radius(c, RobotParams(H=H), delay=0.05), abs=1e-12
  )
  assert plain["spectral_radius"] != pytest.approx(pred["spectral_radius"], abs=1e-3)
  assert plain["status"] == pred["status"] == "completed"


def test_solver_failures_are_split_at_the_unrecoverable_pitch():
  status = np.array([0, 2, 2, 0, 2, 2, 2])
  psi = np.array([0.0, 0.01, 0.09, 0.2, 0.1, 0.3, -0.5])
  xc = np.zeros((7, 6))
  xc[:, 1] = psi
  rec = types.SimpleNamespace(ctrl_status=status, xc=xc)
  row = {}
  episode._explain(row, rec, catalog.build("lqr", RobotParams()), RobotParams(), 0.0)
  failed = status == int(ControlStatus.FAILED)
  assert row["solver_failures_unrecoverable"] == 3 == int(np.sum(failed & (np.abs(psi) >= 0.1)))
  assert row["solver_failures_real"] == 2
  assert row["solver_failures_real"] + row["solver_failures_unrecoverable"] == failed.sum()


def test_a_controller_without_a_linear_law_gets_nan():
  rec = types.SimpleNamespace(ctrl_status=np.zeros(2, dtype=int), xc=np.zeros((2, 6)))
  row = {}
  stub = types.SimpleNamespace(Ts=0.1, preview=0)
  episode._explain(row, rec, stub, RobotParams(), 0.0)
  assert np.isnan(row["spectral_radius"]) and row["solver_failures_real"] == 0


def test_the_builtin_campaigns_hold_the_tube_the_robust_gain_and_the_delay_sweep():
  rob = specs.load("robustness")
  kinds = {c.key: c.kind for c in rob.controllers}
  assert kinds["tube"] == "tube" and kinds["robust"] == "robust"
  d = specs.load("delay")
  assert sorted({s.delay for s in d.sensing}) == [0.0, 0.02, 0.05, 0.1]
  keys = [c.key for c in d.controllers]
  for base in ("lqr", "mpc_u_psi", "mpc_pre_u_psi", "tube"):
    assert base in keys and f"{base}_pred" in keys
    assert next(c for c in d.controllers if c.key == f"{base}_pred").options["compensate_delay"] is True
  assert d.seed == rob.seed and d.factors == rob.factors  # the robustness robots
