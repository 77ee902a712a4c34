"""Scenarios at their edges (regressions): a disturbance shorter than a physics step
keeps its impulse; an initial pitch beyond the fall limit is refused."""

import textwrap

import numpy as np
import pytest

from twsbr_mj import cli
from twsbr_mj.core.errors import InputError
from twsbr_mj.sim import scenarios
from twsbr_mj.sim.scenarios import Disturbance, Scenario, ScenarioError

DEFAULT_PSI_LIMIT = 1.0  # twsbr_mj.sim.scenarios.DEFAULT_PSI_LIMIT, checked below

DT = 0.0005  # the default physics step


def _steps(duration: float, dt: float = DT) -> np.ndarray:
  """Start times of the physics steps of a run of ``duration``."""
  return dt * np.arange(round(duration / dt))


def test_scenario_error_is_an_input_error():
  assert issubclass(ScenarioError, InputError)


# --- defect 13: a push shorter than a physics step ----------------------------


@pytest.mark.parametrize(
  "start, duration",
  [
    (1.0, 1e-4),  # 0.1 ms: a fifth of one step, inside it
    (1.00049, 1e-4),  # straddles a step boundary
    (0.3, 0.1),  # whole steps: unchanged
    (0.12345, 0.0123456),  # arbitrary
    (0.0, 2.5e-4),  # at t = 0
  ],
)
def test_push_keeps_its_impulse(start, duration):
  s = Scenario(
    name="p",
    duration=2.0,
    disturbances=(Disturbance(kind="push", value=(1.0, -2.0), start=start, duration=duration),),
  )
  t = _steps(2.0)
  force = s.push_force(t, DT)
  impulse = force.sum(axis=0) * DT
  np.testing.assert_allclose(impulse, [1.0 * duration, -2.0 * duration, 0.0], rtol=1e-9, atol=1e-15)
  # never more than the push's force in any step
  assert np.all(np.abs(force[:, 0]) <= 1.0 + 1e-12)


def test_short_push_is_not_five_times_its_impulse():
  # 0.1 ms at 1 N is 1e-4 N s; sampling at the step starts gave a whole 0.5 ms step
  s = Scenario(
    name="p",
    duration=2.0,
    disturbances=(Disturbance(kind="push", value=(1.0, 0.0), start=1.0, duration=1e-4),),
  )
  force = s.push_force(_steps(2.0), DT)
  assert force[:, 0].sum() * DT == pytest.approx(1e-4, rel=1e-9)
  assert np.count_nonzero(force[:, 0]) == 1 and force[:, 0].max() == pytest.approx(0.2)


def test_voltage_offset_is_averaged_the_same_way():
  s = Scenario(
    name="v",
    duration=1.0,
    disturbances=(Disturbance(kind="voltage", value=(0.3, -0.6), start=0.25, duration=3e-4),),
  )
  off = s.voltage_offset(_steps(1.0), DT)
  np.testing.assert_allclose(off.sum(axis=0) * DT, [0.3 * 3e-4, -0.6 * 3e-4], rtol=1e-9)


def test_built_in_push_unchanged_by_averaging():
  # a push on whole steps gives the same force sampled or averaged
  s = scenarios.BUILTIN["push"]
  t = _steps(s.duration)
  np.testing.assert_array_equal(s.push_force(t, DT), s.push_force(t))


def test_step_length_is_validated():
  s = scenarios.BUILTIN["push"]
  with pytest.raises(ScenarioError, match="dt"):
    s.push_force(_steps(1.0), 0.0)


# --- defect 14: initial pitch beyond the fall limit ---------------------------


@pytest.mark.parametrize("psi", [1.5, -1.5, DEFAULT_PSI_LIMIT, -DEFAULT_PSI_LIMIT])
def test_initial_pitch_beyond_the_fall_limit_refused(tmp_path, capsys, psi):
  f = tmp_path / "lean.toml"
  f.write_text(
    textwrap.dedent(f"""\
      duration = 2
      [initial]
      psi = {psi!r}
      """)
  )
  with pytest.raises(ScenarioError) as e:
    scenarios.load(f)
  assert "initial.psi" in str(e.value) and repr(psi) in str(e.value)
  assert "fall limit" in str(e.value)
  code = cli.main(["run", "--scenario", str(f)])
  err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
  assert code == 2 and len(err) == 1 and "initial.psi" in err[0] and repr(psi) in err[0]


def test_initial_pitch_inside_the_limit_accepted():
  s = Scenario(name="lean", duration=1.0, initial=(0, 0.99 * DEFAULT_PSI_LIMIT, 0, 0, 0, 0))
  assert s.x0[1] == pytest.approx(0.99)
  assert scenarios.DEFAULT_PSI_LIMIT == DEFAULT_PSI_LIMIT
