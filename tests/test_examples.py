"""The README's own-controller example runs and does what the README says."""

import importlib.util
from pathlib import Path

import numpy as np

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "pole_placement.py"


def test_pole_placement_example_balances_and_places_its_poles(capsys):
  spec = importlib.util.spec_from_file_location("pole_placement", EXAMPLE)
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  results = mod.main()
  assert {k: v["status"] for k, v in results.items()} == {
      "tilt": "completed", "pulse": "completed", "push": "completed"}
  assert all(v["max_abs_u"] <= 5.0 + 1e-12 for v in results.values())
  # the gain really places the requested poles on the ZOH model
  from twsbr_mj import analytic
  from twsbr_mj.params import RobotParams
  ctrl = mod.PolePlacement(RobotParams())
  Ad, Bd, _ = analytic.discretize(RobotParams(), ctrl.Ts)
  poles = np.sort(np.linalg.eigvals(Ad - Bd @ ctrl.K).real)
  np.testing.assert_allclose(poles, [0.6, 0.65, 0.7, 0.75, 0.8, 0.85], atol=1e-8)
  assert "tilt" in capsys.readouterr().out
