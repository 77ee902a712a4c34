"""Scenario and run inputs at their limits (regressions): a field that does
not belong to a disturbance's kind, values near the float maximum, a control
period that is a multiple of the physics step only within 1e-9, option limits,
messages that double their prefix or break over lines."""

import re
import textwrap
import warnings

import numpy as np
import pytest

from twsbr_mj import cli
from twsbr_mj.core.errors import InputError
from twsbr_mj.sim import runner, scenarios
from twsbr_mj.sim.scenarios import ScenarioError


def _run(capsys, argv: list[str]) -> tuple[int, str, str, list[str]]:
  """``twsbr ARGV`` in-process: exit code, stdout, stderr, the warnings emitted."""
  capsys.readouterr()
  with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    try:
      code = cli.main(argv)
    except SystemExit as e:
      code = e.code
  out, err = capsys.readouterr()
  return code, out, err, [str(w.message) for w in caught]


def _refused(capsys, argv, *needles) -> str:
  code, out, err, caught = _run(capsys, argv)
  assert not caught, caught
  assert code == 2, (code, out, err)
  lines = err.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith("twsbr"), err
  for n in needles:
    assert re.search(n, lines[0]), (n, lines[0])
  return lines[0]


def _completed(capsys, argv) -> str:
  code, out, err, caught = _run(capsys, argv)
  assert (code, err, caught) == (0, "", []), (code, err, caught)
  assert out.splitlines()[0].endswith(": completed"), out
  return out


def _file(tmp_path, text: str, name="s.toml"):
  path = tmp_path / name
  path.write_text(textwrap.dedent(text))
  return path


# --- 11: a field of another kind of disturbance ---------------------------------


@pytest.mark.parametrize(
  "kind, fields, stray",
  [
    ("push", "force = [1.0, 0.0]\noffset = [5, -5]", "offset"),
    ("voltage", "offset = [0.5, 0.0]\nforce = [1.0, 0.0]", "force"),
    (None, "force = [1.0, 0.0]\noffset = [5, -5]", "offset"),  # kind defaults to push
  ],
)
def test_field_of_another_kind_is_refused(tmp_path, capsys, kind, fields, stray):
  kind_line = "" if kind is None else f'kind = "{kind}"\n'
  path = _file(tmp_path, f"duration = 1.0\n[[disturbance]]\n{kind_line}{fields}\nduration = 0.1\n")
  with pytest.raises(ScenarioError, match=rf"disturbance\[0\].*'{stray}'.*{kind or 'push'}"):
    scenarios.load(path)
  _refused(capsys, ["run", "--scenario", str(path)], rf"'{stray}'", r"disturbance\[0\]")


# --- 12: values near the float maximum -------------------------------------------


def test_disturbance_after_the_run_is_a_correct_run(tmp_path, capsys):
  """start = duration = 1e308: the coverage's (end - start) / dt overflowed (a
  RuntimeWarning); the push starts after any run ends, so it never acts."""
  path = _file(
    tmp_path, "duration = 1.0\n[[disturbance]]\nforce = [1.0, 0.0]\nstart = 1e308\nduration = 1e308\n"
  )
  s = scenarios.load(path)
  t = 0.0005 * np.arange(2000)
  with warnings.catch_warnings():
    warnings.simplefilter("error")
    assert not s.push_force(t, 0.0005).any() and not s.push_force(t).any()
  _completed(capsys, ["run", "--scenario", str(path)])


def test_huge_disturbance_end_keeps_acting(tmp_path):
  """start = 0.5, duration = 1.8e308 (end = inf): on from 0.5 s to the end of any run."""
  d = scenarios.Disturbance(kind="voltage", value=(1.0, 0.0), start=0.5, duration=1.7e308)
  s = scenarios.Scenario(name="x", duration=1.0, disturbances=(d,))
  t = 0.0005 * np.arange(2000)
  with warnings.catch_warnings():
    warnings.simplefilter("error")
    v = s.voltage_offset(t, 0.0005)
  assert np.array_equal(v[:, 0], (t >= 0.5).astype(float))


@pytest.mark.parametrize(
  "text, where",
  [
    ('[[reference]]\nsignal = "theta"\nshape = "step"\namplitude = 1e308\n', r"reference\[0\]\.amplitude"),
    ('[[reference]]\nsignal = "position"\nshape = "step"\namplitude = 1e308\n', r"reference\[0\]\.amplitude"),
    (
      '[[reference]]\nsignal = "theta"\nshape = "constant"\namplitude = 1e308\n'
      '[[reference]]\nsignal = "theta"\nshape = "step"\namplitude = 1e308\n',
      r"reference\[0\]\.amplitude",
    ),
    ("[initial]\ndtheta = 1e308\n", r"initial\.dtheta"),
    ("[initial]\ntheta = 1e300\n", r"initial\.theta"),
    ("[initial]\ndphi = -1e308\n", r"initial\.dphi"),
    ("[initial]\nphi = 2e6\n", r"initial\.phi"),
  ],
)
def test_values_near_the_float_maximum_are_refused(tmp_path, capsys, text, where):
  """Overflow RuntimeWarnings before (the reference's sum, / R, the state map's sum)."""
  path = _file(tmp_path, "duration = 1.0\n" + text)
  allowed = r"\[-1e\+(06|300), 1e\+(06|300)\]"
  line = _refused(capsys, ["run", "--scenario", str(path)], where, allowed, r"e\+30\d|2000000\.0")
  assert "reference[0]: reference" not in line


def test_known_invalid_fields_come_before_magnitudes(tmp_path, capsys):
  """The fuzzing's rule: a wrong name, a duration shorter than a step, are refused
  before a value that is only too large."""
  with pytest.raises(ScenarioError, match="name"):
    scenarios.from_dict({"name": "", "duration": 1.0, "initial": {"theta": 1e300}})
  ref = '[[reference]]\nsignal = "theta"\nshape = "step"\namplitude = 1e300\n'
  path = _file(tmp_path, "duration = 1e-300\n" + ref)
  _refused(capsys, ["run", "--scenario", str(path)], "duration")


def test_bounds_themselves_are_accepted():
  s = scenarios.from_dict(
    {
      "duration": 1.0,
      "initial": {"theta": 1e6, "dphi": -1e300, "dtheta": 1e300},
      "reference": [{"signal": "position", "shape": "step", "amplitude": -1e6}],
    }
  )
  assert s.initial[0] == 1e6 and s.references[0].amplitude == -1e6


# --- 15: a prefix doubled -------------------------------------------------------


@pytest.mark.parametrize(
  "ref, expected",
  [
    ('amplitude = "x"', "reference[0].amplitude must be a finite number"),
    ("amplitude = 1.0\nwidth = -1.0", "reference[0].width must be a non-negative number"),
    ('amplitude = 1.0\nstart = "s"', "reference[0].start must be a finite number"),
  ],
)
def test_reference_messages_name_the_field_once(tmp_path, ref, expected):
  path = _file(tmp_path, f'duration = 1.0\n[[reference]]\nsignal = "theta"\nshape = "pulse"\n{ref}\n')
  with pytest.raises(ScenarioError) as e:
    scenarios.load(path)
  assert str(e.value).startswith(expected), str(e.value)
  assert str(e.value).count("reference") == 1, str(e.value)


def test_pulse_width_zero_names_the_reference(tmp_path):
  path = _file(
    tmp_path, 'duration = 1.0\n[[reference]]\nsignal = "theta"\nshape = "pulse"\namplitude = 1.0\n'
  )
  with pytest.raises(ScenarioError, match=r"^reference\[0\]\.width must be positive for a pulse"):
    scenarios.load(path)


# --- 14: a control period a multiple of the step only within 1e-9 -----------------


@pytest.mark.parametrize("Ts", [0.1000000001, 0.0999999999, 0.1 + 1e-14])
def test_control_period_off_the_grid_is_refused(Ts):
  with pytest.raises(InputError, match=r"Ts = .* not an integer multiple"):
    runner.compute_n_steps(Ts, 0.0005)


@pytest.mark.parametrize(
  "Ts, dt, n", [(0.1, 0.0005, 200), (0.3, 0.0001, 3000), (0.1, 1 / 3000, 300), (0.02, 0.00025, 80)]
)
def test_control_period_on_the_grid_within_rounding(Ts, dt, n):
  assert runner.compute_n_steps(Ts, dt) == n


def test_control_period_off_the_grid_is_refused_by_the_cli(capsys):
  _refused(capsys, ["run", "--Ts", "0.1000000001"], r"\bTs\b", r"0\.1000000001", r"0\.1 s")


# --- 12: options near the float maximum ---------------------------------------------


@pytest.mark.parametrize(
  "argv, option, allowed",
  [
    (["--controller", "mpc", "--u-limit", "1e308"], "--u-limit", r"\(0, 1e\+06\]"),
    (["--controller", "mpc", "--psi-limit", "1e308"], "--psi-limit", r"\(0, 3\.14159"),
    (["--u-limit", "1e7"], "--u-limit", r"\(0, 1e\+06\]"),
  ],
)
def test_option_limits(capsys, argv, option, allowed):
  """--u-limit / --psi-limit 1e308: the MPC's box width (upper - lower) overflowed."""
  _refused(capsys, ["run", *argv], re.escape(option), allowed, r"1e\+308|10000000\.0")


def test_option_limits_at_their_bounds_run(capsys, tmp_path):
  short = _file(tmp_path, "duration = 0.3\n[initial]\npsi = 0.05\n")
  _completed(
    capsys,
    ["run", "--scenario", str(short), "--controller", "mpc", "--u-limit", "1e6", "--psi-limit", "3.14"],
  )


# --- 12: a parameter key with a line break ------------------------------------------


@pytest.mark.parametrize("text", ['["M\\nx"]\na = 1\n', '[robot."M\\nx"]\na = 1\n', '"M\\nx" = 1.0\n'])
def test_parameter_key_with_a_line_break_is_shown_with_repr(capsys, tmp_path, text):
  path = _file(tmp_path, text, "p.toml")
  line = _refused(capsys, ["run", "--params", str(path)], re.escape(repr("M\nx")))
  assert "M x" not in line, line
