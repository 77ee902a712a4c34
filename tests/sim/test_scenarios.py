"""Scenarios: built-ins, the TOML schema, validation errors naming the field."""

import textwrap

import numpy as np
import pytest

from twsbr_mj.core.errors import InputError
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import scenarios
from twsbr_mj.sim.scenarios import Disturbance, Reference, Scenario, ScenarioError

R = RobotParams().R


def _write(tmp_path, text: str, name="s.toml"):
  f = tmp_path / name
  f.write_text(textwrap.dedent(text))
  return f


@pytest.mark.parametrize("name", list(scenarios.BUILTIN))
def test_builtins_validate_and_round_trip(name):
  s = scenarios.BUILTIN[name]
  assert isinstance(s, Scenario) and s.name == name and s.duration > 0 and s.description
  assert scenarios.load(name) is s
  # the TOML schema as a dict rebuilds the same scenario (a second path through validation)
  assert scenarios.from_dict(s.as_dict()) == s


def test_required_builtins():
  tilt = scenarios.BUILTIN["tilt"]
  np.testing.assert_array_equal(tilt.x0, [0, 0.1, 0, 0, 0, 0])
  assert tilt.references == () and tilt.disturbances == ()
  pulse = scenarios.BUILTIN["pulse"]
  signals = {r.signal for r in pulse.references}
  assert signals == {"position", "phi"} and all(r.shape == "pulse" for r in pulse.references)


def test_pulse_reference_by_hand():
  s = scenarios.BUILTIN["pulse"]  # 0.1 m on [1, 7) s, 0.5 rad on [8, 14) s
  t = np.array([0.0, 0.999, 1.0, 4.0, 6.999, 7.0, 8.0, 13.999, 14.0, 15.0])
  y = s.reference(t, R)
  assert y.shape == (10, 3)
  np.testing.assert_allclose(y[:, 0], [0, 0, 0.1 / R, 0.1 / R, 0.1 / R, 0, 0, 0, 0, 0])
  np.testing.assert_array_equal(y[:, 1], 0.0)
  np.testing.assert_allclose(y[:, 2], [0, 0, 0, 0, 0, 0, 0.5, 0.5, 0, 0])


def test_reference_shapes_add_up():
  s = Scenario(
    name="sum",
    duration=5.0,
    references=(
      Reference(signal="theta", shape="constant", amplitude=1.0),
      Reference(signal="theta", shape="step", amplitude=2.0, start=2.0),
      Reference(signal="position", shape="step", amplitude=0.04, start=3.0),
      Reference(signal="phi", shape="pulse", amplitude=-0.5, start=1.0, width=0.5),
    ),
  )
  y = s.reference([0.0, 1.2, 2.0, 3.5], R)
  np.testing.assert_allclose(y[:, 0], [1.0, 1.0, 3.0, 3.0 + 0.04 / R])
  np.testing.assert_allclose(y[:, 2], [0.0, -0.5, 0.0, 0.0])
  # steps at k*Ts computed in floating point still switch on time
  assert s.reference([0.1 * 20], R)[0, 0] == 3.0


def test_disturbance_signals():
  s = Scenario(
    name="d",
    duration=3.0,
    disturbances=(
      Disturbance(kind="push", value=(1.0, -2.0), start=1.0, duration=0.1),
      Disturbance(kind="voltage", value=(0.3, 0.0), start=0.5, duration=1.0),
    ),
  )
  t = np.array([0.0, 0.5, 1.0, 1.05, 1.1, 1.5])
  np.testing.assert_allclose(
    s.push_force(t), [[0, 0, 0], [0, 0, 0], [1, -2, 0], [1, -2, 0], [0, 0, 0], [0, 0, 0]]
  )
  np.testing.assert_allclose(s.voltage_offset(t), [[0, 0], [0.3, 0], [0.3, 0], [0.3, 0], [0.3, 0], [0, 0]])


def _doc_example() -> str:
  """The schema example of the scenarios module's docstring, dedented: the
  test loads what the documentation shows, not a copy of it."""
  import textwrap

  doc = scenarios.__doc__
  start = doc.index("Schema (all SI; angles in rad)::") + len("Schema (all SI; angles in rad)::")
  end = doc.index("References add up")
  return textwrap.dedent(doc[start:end]).strip() + "\n"


DOC_EXAMPLE = _doc_example()


def test_documented_schema_loads(tmp_path):
  # the example of the module's docstring, verbatim
  assert DOC_EXAMPLE.splitlines()[0] in scenarios.__doc__
  s = scenarios.load(_write(tmp_path, DOC_EXAMPLE))
  assert s.name == "my_pulse" and s.description == "free text" and s.duration == 12.0
  np.testing.assert_array_equal(s.x0, [0, 0.05, 0, 0, 0, 0])
  assert s.references == (Reference(signal="position", shape="pulse", amplitude=0.2, start=1.0, width=4.0),)
  assert s.disturbances == (
    Disturbance(kind="push", value=(1.0, 0.0), start=2.0, duration=0.1),
    Disturbance(kind="voltage", value=(0.3, 0.0), start=0.0, duration=1e9),
  )


def test_minimal_file_takes_its_name_from_the_file(tmp_path):
  s = scenarios.load(_write(tmp_path, "duration = 2\n", name="short_one.toml"))
  assert s.name == "short_one" and s.duration == 2.0 and s.references == ()
  np.testing.assert_array_equal(s.x0, np.zeros(6))


@pytest.mark.parametrize(
  "text, field",
  [
    ("duration = 5\ncolour = 'red'\n", "colour"),
    ("duration = 5\n[initial]\npitch = 0.1\n", "pitch"),
    ("duration = 5\n[[reference]]\nsignal='phi'\nshape='step'\namplitude=1\nlength=2\n", "length"),
    ("duration = 5\n[[disturbance]]\nkind='push'\nforce=[1,0]\nwhen=1\n", "when"),
  ],
)
def test_unknown_field(tmp_path, text, field):
  with pytest.raises(ScenarioError) as e:
    scenarios.load(_write(tmp_path, text))
  assert "unknown field" in str(e.value) and repr(field) in str(e.value)


@pytest.mark.parametrize(
  "text, field",
  [
    ("duration = '5'\n", "duration"),
    ("duration = true\n", "duration"),
    ("duration = 5\n[initial]\npsi = 'x'\n", "initial.psi"),
    ("duration = 5\n[[reference]]\nsignal='phi'\nshape='step'\namplitude='big'\n", "amplitude"),
    ("duration = 5\n[[reference]]\nsignal='yaw'\nshape='step'\namplitude=1\n", "signal"),
    ("duration = 5\n[[reference]]\nsignal='phi'\nshape='ramp'\namplitude=1\n", "shape"),
    ("duration = 5\n[[disturbance]]\nkind='push'\nforce=[1, 'a']\n", "force[1]"),
    ("duration = 5\n[[disturbance]]\nkind='push'\nforce=1.0\nduration=1\n", "force"),
    ("duration = 5\ndescription = 3\n", "description"),
    ("name = 3\nduration = 5\n", "name"),
  ],
)
def test_wrong_type(tmp_path, text, field):
  with pytest.raises(ScenarioError) as e:
    scenarios.load(_write(tmp_path, text))
  assert field in str(e.value)


@pytest.mark.parametrize(
  "text, field",
  [
    ("duration = -1\n", "duration"),
    ("duration = 0\n", "duration"),
    ("duration = 5\n[[reference]]\nsignal='phi'\nshape='step'\namplitude=1\nstart=-1\n", "start"),
    ("duration = 5\n[[disturbance]]\nkind='push'\nforce=[1,0]\nduration=-0.1\n", "duration"),
    ("duration = 5\n[initial]\npsi = 2.0\n", "initial.psi"),
    ("duration = inf\n", "duration"),
  ],
)
def test_out_of_range(tmp_path, text, field):
  with pytest.raises(ScenarioError) as e:
    scenarios.load(_write(tmp_path, text))
  assert field in str(e.value)


def test_pulse_without_width(tmp_path):
  with pytest.raises(ScenarioError) as e:
    scenarios.load(
      _write(tmp_path, "duration = 5\n[[reference]]\nsignal='phi'\nshape='pulse'\namplitude=1\nstart=1\n")
    )
  assert "reference[0]" in str(e.value) and "width" in str(e.value)


@pytest.mark.parametrize("missing", ["signal", "shape", "amplitude"])
def test_reference_missing_field(tmp_path, missing):
  fields = {"signal": "signal='phi'", "shape": "shape='step'", "amplitude": "amplitude=1"}
  body = "\n".join(v for k, v in fields.items() if k != missing)
  with pytest.raises(ScenarioError) as e:
    scenarios.load(_write(tmp_path, f"duration = 5\n[[reference]]\n{body}\n"))
  assert "missing field" in str(e.value) and repr(missing) in str(e.value)


def test_missing_duration_and_disturbance_value(tmp_path):
  with pytest.raises(ScenarioError, match="'duration'"):
    scenarios.load(_write(tmp_path, "name = 'x'\n"))
  with pytest.raises(ScenarioError, match=r"disturbance\[0\]: missing field 'offset'"):
    scenarios.load(_write(tmp_path, "duration = 5\n[[disturbance]]\nkind='voltage'\nduration=1\n"))


def test_unknown_disturbance_kind_is_named(tmp_path):
  # the error is the kind, not a missing value field
  with pytest.raises(ScenarioError) as e:
    scenarios.load(_write(tmp_path, "duration = 5\n[[disturbance]]\nkind='wind'\nforce=[1,0]\nduration=1\n"))
  assert "kind" in str(e.value) and "'wind'" in str(e.value)


def test_bad_toml_missing_file_unknown_name(tmp_path):
  with pytest.raises(ScenarioError, match="not valid TOML"):
    scenarios.load(_write(tmp_path, "duration = = 5\n"))
  missing = tmp_path / "nope.toml"
  with pytest.raises(ScenarioError) as e:
    scenarios.load(missing)
  assert "does not exist" in str(e.value) and str(missing) in str(e.value)
  with pytest.raises(ScenarioError) as e:
    scenarios.load("no_such_scenario")
  assert "'no_such_scenario'" in str(e.value) and "tilt" in str(e.value)


def test_scenario_error_is_an_input_error():
  # the CLI maps InputError (a ValueError) to one line and exit code 2
  assert issubclass(ScenarioError, InputError) and issubclass(ScenarioError, ValueError)


def test_the_docs_table_lists_every_built_in_with_its_duration():
  """docs/scenarios.md's table of built-ins is the registry (it had lost two)."""
  import re
  from pathlib import Path

  text = (Path(__file__).resolve().parents[2] / "docs" / "scenarios.md").read_text()
  rows = re.findall(r"^\| (\w+) \| ([\d.]+) s \|", text, re.M)
  assert {name: float(d) for name, d in rows} == {s.name: s.duration for s in scenarios.BUILTIN.values()}
