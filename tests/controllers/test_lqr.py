"""LQR designs against SciPy's Riccati solvers and the paper's printed gains; Bryson's
per-unit weights; the options from Python and from the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.signal import cont2discrete

from twsbr_mj.cli import options as cli_args
from twsbr_mj.controllers import lqr
from twsbr_mj.controllers.base import DesignError
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

TS = 0.1


def _scipy_continuous_gain(A, B, Q, R):
  P = sla.solve_continuous_are(A, B, Q, R)
  return np.linalg.solve(R, B.T @ P)


def _scipy_discrete_gain(A, B, Q, R):
  P = sla.solve_discrete_are(A, B, Q, R)
  return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def _scipy_zoh(p):
  A, B, C = analytic.linearize(p)
  Ad, Bd, *_ = cont2discrete((A, B, C, np.zeros((3, 2))), TS, method="zoh")
  return Ad, Bd


@pytest.mark.parametrize("weights", ["paper", "bryson"])
def test_continuous_design_is_scipy_care_and_stable_at_ts(weights):
  p = RobotParams()
  # Bryson's continuous design has a pole at -1122 1/s: a hold of 1 ms keeps it stable
  d = lqr.design_lqr(p, continuous=True, weights=weights, Ts=0.1 if weights == "paper" else 1e-3)
  A, B, _ = analytic.linearize(p)
  np.testing.assert_allclose(d.K, _scipy_continuous_gain(A, B, d.Q, d.R), rtol=1e-6, atol=1e-9)
  if weights == "paper":
    # applied at Ts with a ZOH (scipy's c2d, not the project's discretize): stable
    Ad, Bd = _scipy_zoh(p)
    assert np.abs(np.linalg.eigvals(Ad - Bd @ d.K)).max() < 1


def test_continuous_design_reproduces_the_papers_printed_gains():
  """The paper printed K = [-.632 -85.4 -42 -11 -2.2 -3.6] (OCR, SEED_NOTES.md):
  its theta and phi gains are set by q_theta/r and q_phi/r, which we take from it."""
  K = lqr.design_lqr(RobotParams(), continuous=True).K
  assert K[0, 0] == pytest.approx(-0.632, abs=5e-4)
  assert K[0, 4] == pytest.approx(-2.2, abs=0.05) and K[1, 4] == pytest.approx(2.2, abs=0.05)
  # the default dlqr is a different controller: much softer on position
  Kd = lqr.design_lqr(RobotParams()).K
  assert Kd[0, 0] == pytest.approx(-0.283, abs=5e-4)


@pytest.mark.parametrize("weights", ["paper", "bryson"])
def test_dlqr_design_is_scipy_dare_on_scipy_zoh(weights):
  p = RobotParams()
  d = lqr.design_lqr(p, Ts=TS, weights=weights)
  Ad, Bd = _scipy_zoh(p)
  np.testing.assert_allclose(d.K, _scipy_discrete_gain(Ad, Bd, d.Q, d.R), rtol=1e-6, atol=1e-9)


def test_bryson_weights_are_per_unit():
  Q, R = lqr.bryson_weights()
  xm = np.array(lqr.BRYSON_STATE_MAX)
  # a deviation of exactly x_max in one state costs 1, as does u_max on one input
  for i in range(6):
    e = np.zeros(6)
    e[i] = xm[i]
    assert e @ Q @ e == pytest.approx(1.0)
  assert np.array([lqr.BRYSON_U_MAX, 0]) @ R @ np.array([lqr.BRYSON_U_MAX, 0]) == pytest.approx(1.0)
  # the option is the same design as giving those matrices explicitly
  a = lqr.design_lqr(RobotParams(), weights="bryson")
  b = lqr.design_lqr(RobotParams(), Q=Q, R=R)
  np.testing.assert_array_equal(a.K, b.K)
  assert a.weights == "bryson" and b.weights == "paper"
  assert a.label == "dlqr, Bryson weights"


@pytest.mark.parametrize(
  "kw, field",
  [
    ({"weights": "si"}, "weights"),
    ({"weights": 3}, "weights"),
    ({"weights": "bryson", "Q": 1.0}, "weights"),
    ({"continuous": "yes"}, "continuous"),
    ({"continuous": 1}, "continuous"),
  ],
)
def test_bad_design_options_are_named(kw, field):
  with pytest.raises(DesignError, match=field):
    lqr.LQRController(RobotParams(), **kw)


@pytest.mark.parametrize(
  "state_max, u_max, field",
  [
    ((1.0,) * 5, 5.0, "state_max"),
    ((1.0, 0.0, 1, 1, 1, 1), 5.0, "state_max"),
    ((1.0,) * 6, -5.0, "u_max"),
    (("a",) * 6, 5.0, "state_max"),
  ],
)
def test_bad_bryson_maxima_are_named(state_max, u_max, field):
  with pytest.raises(DesignError, match=field):
    lqr.bryson_weights(state_max, u_max)


def test_settings_record_the_design():
  s = lqr.LQRController(RobotParams(), Ts=1e-3, continuous=True, weights="Bryson").settings()
  assert s["continuous"] is True and s["weights"] == "bryson"
  assert s["design"] == "continuous lqr, Bryson weights"


def test_cli_lists_agree_with_the_controller_module():
  assert cli_args.LQR_DESIGNS == lqr.DESIGNS and cli_args.LQR_WEIGHTS == lqr.WEIGHTS


def test_cli_reaches_the_design_options(cli_run, tmp_path):
  scenario = tmp_path / "short.toml"
  scenario.write_text("duration = 0.5\n[initial]\npsi = 0.05\n")
  runs = {}
  for extra in (
    [],
    ["--lqr-design", "continuous"],
    ["--lqr-weights", "bryson"],
    ["--controller", "lqt", "--lqr-weights", "BRYSON"],
  ):
    code, out, err = cli_run(["run", "--scenario", str(scenario), "--plant", "analytic", "--json", *extra])
    assert code == 0, err
    runs[tuple(extra)] = json.loads(out)
  names = [m["controller"] for m in runs.values()]
  assert names == [
    "LQR",
    "LQR (continuous design)",
    "LQR (Bryson weights)",
    "LQ tracker (preview 10, Bryson weights)",
  ]
  u = [m["max_abs_u"] for m in runs.values()]
  assert len(set(u[:3])) == 3  # different gains, different runs
  assert u[3] == pytest.approx(u[2], rel=1e-9)  # no reference change: the tracker is the LQR


@pytest.mark.parametrize(
  "argv, field",
  [
    (["--lqr-weights", "si"], "--lqr-weights"),
    (["--lqr-design", "lqg"], "--lqr-design"),
    (["--controller", "mpc", "--lqr-weights", "bryson"], "--lqr-weights"),
    (["--controller", "lqt", "--lqr-design", "continuous"], "--lqr-design"),
  ],
)
def test_cli_rejects_bad_design_options(cli_run, argv, field):
  code, out, err = cli_run(["run", "--scenario", "tilt", *argv])
  assert code == cli_args.EXIT_USAGE
  lines = err.strip().splitlines()
  assert len(lines) == 1 and field in lines[0] and "Traceback" not in err


def test_a_continuous_design_unstable_at_ts_is_refused():
  """Bryson's weights give the continuous design gains too high for a 0.1 s hold:
  by SciPy's CARE and c2d the held loop diverges, and the design says so."""
  p = RobotParams()
  Q, R = lqr.bryson_weights()
  A, B, _ = analytic.linearize(p)
  Ad, Bd = _scipy_zoh(p)
  assert np.abs(np.linalg.eigvals(Ad - Bd @ _scipy_continuous_gain(A, B, Q, R))).max() > 1
  with pytest.raises(DesignError, match=r"continuous .* Ts = 0\.1 s is unstable"):
    lqr.LQRController(p, continuous=True, weights="bryson")
  with pytest.raises(DesignError, match="unstable"):
    lqr.LQRController(p, Ts=0.005, continuous=True, weights="bryson")
  d = lqr.LQRController(p, Ts=0.002, continuous=True, weights="bryson").design
  assert np.sort(d.E.real)[0] == pytest.approx(-1.1e3, rel=0.05)  # the fast pole
