"""The own-controller example (docs/controllers.md) runs and does what the docs say."""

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
    "tilt": "completed",
    "pulse": "completed",
    "push": "completed",
  }
  assert all(v["max_abs_u"] <= 5.0 + 1e-12 for v in results.values())
  # the gain really places the requested poles on the ZOH model
  from twsbr_mj.robot import analytic
  from twsbr_mj.robot.params import RobotParams

  ctrl = mod.PolePlacement(RobotParams())
  Ad, Bd, _ = analytic.discretize(RobotParams(), ctrl.Ts)
  poles = np.sort(np.linalg.eigvals(Ad - Bd @ ctrl.K).real)
  np.testing.assert_allclose(poles, [0.6, 0.65, 0.7, 0.75, 0.8, 0.85], atol=1e-8)
  assert "tilt" in capsys.readouterr().out


def test_the_docs_show_the_example_file():
  """docs/controllers.md's code block is the example file, from its first import on."""
  readme = (EXAMPLE.parent.parent / "docs" / "controllers.md").read_text()
  code = EXAMPLE.read_text()
  code = code[code.index("import control") :]
  assert f"```python\n{code}```" in readme


def test_the_listed_poles_are_the_models():
  """docs/model.md "The robot and its parameters": the poles it lists are the
  eigenvalues of the linearised model (4 sagittal states, 2 yaw states)."""
  from twsbr_mj.robot import analytic
  from twsbr_mj.robot.params import RobotParams

  A, _, _ = analytic.linearize(RobotParams())
  # listed as docs/model.md does: the zero pole first, then descending
  order = lambda ev: sorted(ev.real, key=lambda v: (abs(v) > 1e-9, -v))
  sag, yaw = order(np.linalg.eigvals(A[:4, :4])), order(np.linalg.eigvals(A[4:, 4:]))

  def fmt(v):
    return "0" if abs(v) < 1e-9 else f"{v:+.3g}".replace("-", "−").replace("+", "+" if v > 0 else "")

  text = ", ".join(fmt(v) for v in sag)
  readme = (EXAMPLE.parent.parent / "docs" / "model.md").read_text()
  assert f"poles {text} s⁻¹\n(sagittal) and {', '.join(fmt(v) for v in yaw)} s⁻¹" in readme, text


def test_the_linear_delay_margin_example_finds_the_tubes_margin(capsys):
  """docs/campaigns.md: with the predictor the tube's law is linearly stable on every
  corner of the box up to 0.08 s, not at 0.09 s (two corners), and on the 200 robots
  up to 0.09 s."""
  import importlib.util

  path = EXAMPLE.parent / "linear_delay_margin.py"
  spec = importlib.util.spec_from_file_location("linear_delay_margin", path)
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  rows = {r["delay"]: r for r in mod.main(["--delays", "0.08,0.09"])}
  assert rows[0.08]["corners"][0] < 1 and rows[0.08]["corners"][1] == 0
  assert rows[0.09]["corners"][1] == 2
  assert rows[0.09]["samples"][1] == 0
  assert "corners max rho" in capsys.readouterr().out
