"""twsbr_mj.core.toml: reading a file, unknown keys, a built-in name or a path.

The expected messages are written out here (not built from the module's own
strings), and the loaders of every room are checked to use them: the same
mistake gives the same line wherever it is made.
"""

from pathlib import Path

import pytest

from twsbr_mj.campaign import spec as campaigns
from twsbr_mj.campaign.factors import CampaignError
from twsbr_mj.core.errors import InputError
from twsbr_mj.core.toml import check_keys, read_toml, resolve
from twsbr_mj.robot.params import ParameterError, RobotParams
from twsbr_mj.sensing import profile as profiles
from twsbr_mj.sensing.profile import SensingError
from twsbr_mj.sim import scenarios
from twsbr_mj.sim.scenarios import ScenarioError

BUILTINS = ("tilt", "push", "paper_case1")


def _one_line(e) -> str:
  msg = str(e.value)
  assert "\n" not in msg, msg
  return msg


# --- check_keys ------------------------------------------------------------------------


def test_a_file_with_an_unknown_key_names_it_where_it_is_and_the_allowed_keys(tmp_path):
  path = tmp_path / "s.toml"
  path.write_text('name = "x"\ndurration = 3.0\n')
  data = read_toml(path, "scenario file 's.toml'", ScenarioError)
  assert data == {"name": "x", "durration": 3.0}
  with pytest.raises(ScenarioError) as e:
    check_keys("scenario", data, ("name", "duration"), ScenarioError)
  assert _one_line(e) == "scenario: unknown field 'durration'; allowed: name, duration"


def test_known_keys_pass_and_the_table_comes_back():
  table = {"duration": 1.0}
  assert check_keys("scenario", table, ("name", "duration"), ScenarioError) is table
  assert check_keys("scenario", {}, (), ScenarioError) == {}
  # a generator of allowed keys is read once, whole
  assert check_keys("t", {"b": 1}, (k for k in "abc"), InputError) == {"b": 1}


def test_keys_are_case_sensitive_and_a_non_table_is_refused():
  with pytest.raises(SensingError) as e:
    check_keys("gyro", {"Noise": 0.1}, ("noise", "bias"), SensingError)
  assert _one_line(e) == "gyro: unknown field 'Noise'; allowed: noise, bias"
  with pytest.raises(CampaignError) as e:
    check_keys("smoke", [1, 2], ("samples",), CampaignError)
  assert _one_line(e) == "smoke must be a table, got [1, 2]"


@pytest.mark.parametrize(
  "load, error, text, needles",
  [
    (
      scenarios.load,
      ScenarioError,
      "duration = 1.0\n[[reference]]\nsignal = 'theta'\nshape = 'step'\namplitdue = 0.1\n",
      ["reference[0]: unknown field 'amplitdue'; allowed: signal, shape, amplitude, start, width"],
    ),
    (
      profiles.load,
      SensingError,
      "rate = 250\n[encoder]\n[gyro]\nnosie = 0.1\n",
      ["gyro: unknown field 'nosie'; allowed: resolution, noise, bias, bias_std, bias_walk, range"],
    ),
    (
      RobotParams.from_toml,
      ParameterError,
      "[robot]\nmass = 1.0\n",
      ["robot parameters: unknown field 'mass'; allowed: g, m, R, "],
    ),
    (
      campaigns.load,
      CampaignError,
      'sampels = 3\n[[controller]]\nkind = "lqr"\n',
      ["campaign: unknown field 'sampels'; allowed: name, description, samples, "],
    ),
    (
      campaigns.load,
      CampaignError,
      '[[controller]]\nkind = "lqr"\npsi_limit = 0.01\n',
      ["controller[0] (lqr): lqr controller: unknown field 'psi_limit'; allowed: "],
    ),
    (
      campaigns.load,
      CampaignError,
      '[[controller]]\nkind = "lqr"\n[factors]\n"robot.M" = {dist = "relative", low = 0.1}\n',
      ["factors.'robot.M' (a relative distribution): unknown field 'low'; allowed: dist, spread"],
    ),
  ],
)
def test_every_room_words_an_unknown_key_the_same(tmp_path, load, error, text, needles):
  path = tmp_path / "f.toml"
  path.write_text(text)
  with pytest.raises(error) as e:
    load(path)
  msg = _one_line(e)
  if load in (RobotParams.from_toml, campaigns.load):  # these two also name the file
    assert str(path) in msg, msg
  for n in needles:
    assert n in msg, msg


# --- resolve ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["tilt", "TILT", "Tilt", "tIlT", " tilt ", "tilt\n"])
def test_a_builtin_name_resolves_in_any_case(name):
  assert resolve(name, BUILTINS, "scenario", ScenarioError) == "tilt"


def test_the_builtin_key_comes_back_spelled_as_declared():
  assert resolve("paper_case1", BUILTINS, "scenario", ScenarioError) == "paper_case1"
  assert resolve("PAPER_CASE1", BUILTINS, "scenario", ScenarioError) == "paper_case1"
  assert resolve("ideal", {"Ideal": 1, "nxt": 2}, "sensing profile", SensingError) == "Ideal"


def test_a_builtin_name_wins_over_a_file_of_that_name(tmp_path, monkeypatch):
  monkeypatch.chdir(tmp_path)
  (tmp_path / "tilt").write_text("duration = 1.0\n")
  assert resolve("tilt", BUILTINS, "scenario", ScenarioError) == "tilt"


def test_a_toml_path_resolves_to_a_path_existing_or_not(tmp_path):
  missing = tmp_path / "nowhere" / "my_case.toml"
  assert resolve(str(missing), BUILTINS, "scenario", ScenarioError) == missing
  assert resolve(missing, BUILTINS, "scenario", ScenarioError) == missing
  # a .toml name is a path, even one that spells a built-in
  assert resolve("tilt.toml", BUILTINS, "scenario", ScenarioError) == Path("tilt.toml")
  upper = tmp_path / "CASE.TOML"
  assert resolve(str(upper), BUILTINS, "scenario", ScenarioError) == upper


def test_an_existing_file_without_the_suffix_is_a_path(tmp_path):
  f = tmp_path / "my_case"
  f.write_text("duration = 1.0\n")
  assert resolve(str(f), BUILTINS, "scenario", ScenarioError) == f


def test_a_relative_path_is_taken_from_base(tmp_path):
  assert resolve("sub/x.toml", BUILTINS, "scenario", ScenarioError, base=tmp_path) == tmp_path / "sub/x.toml"
  absolute = tmp_path / "elsewhere" / "x.toml"
  assert resolve(str(absolute), BUILTINS, "scenario", ScenarioError, base="/nope") == absolute
  assert resolve("TILT", BUILTINS, "scenario", ScenarioError, base=tmp_path) == "tilt"


@pytest.mark.parametrize("name", ["nope", "tilt.json", "tilts", "", "   ", "x" * 5000, "a\0b"])
def test_a_name_that_is_neither_lists_the_builtins(tmp_path, monkeypatch, name):
  monkeypatch.chdir(tmp_path)
  with pytest.raises(ScenarioError) as e:
    resolve(name, BUILTINS, "scenario", ScenarioError)
  msg = _one_line(e)
  assert msg.startswith("unknown scenario '"), msg
  assert msg.endswith("; built-in: tilt, push, paper_case1; or give a path to a .toml file"), msg
  if name == "nope":
    assert msg == "unknown scenario 'nope'; built-in: tilt, push, paper_case1; or give a path to a .toml file"


def test_the_error_is_the_class_given():
  with pytest.raises(CampaignError) as e:
    resolve("nope", ("push",), "campaign", CampaignError)
  assert type(e.value) is CampaignError
  assert _one_line(e) == "unknown campaign 'nope'; built-in: push; or give a path to a .toml file"


# --- read_toml -------------------------------------------------------------------------


def test_a_bad_toml_file_names_the_file_and_the_line(tmp_path):
  path = tmp_path / "bad.toml"
  path.write_text('name = "x"\nduration = 3.0\nrate = = 4\n')
  with pytest.raises(SensingError) as e:
    read_toml(path, f"sensing file {str(path)!r}", SensingError)
  msg = _one_line(e)
  assert msg.startswith(f"sensing file {str(path)!r} is not valid TOML: "), msg
  assert "line 3" in msg, msg


def test_a_missing_file_a_folder_and_bytes_that_are_no_text(tmp_path):
  with pytest.raises(ParameterError) as e:
    read_toml(tmp_path / "missing.toml", "parameter file 'missing.toml'", ParameterError)
  assert _one_line(e) == "parameter file 'missing.toml' does not exist"
  with pytest.raises(ParameterError) as e:
    read_toml(tmp_path, "parameter file 'dir'", ParameterError)
  assert _one_line(e).startswith("parameter file 'dir' cannot be read: ")
  binary = tmp_path / "b.toml"
  binary.write_bytes(b"\xff\xfe\x00x = 1\n")
  with pytest.raises(ParameterError) as e:
    read_toml(binary, "parameter file 'b.toml'", ParameterError)
  assert _one_line(e).startswith("parameter file 'b.toml' is not valid TOML: ")


# --- the loaders: one case rule --------------------------------------------------------


@pytest.mark.parametrize("name", ["TILT", "Tilt", "tilt"])
def test_scenarios_load_any_case(name):
  assert scenarios.load(name) is scenarios.BUILTIN["tilt"]


def test_sensing_profiles_load_any_case():
  assert profiles.load("NXT") == profiles.load("nxt")
  assert profiles.load("Ideal").name == "ideal"


def test_campaigns_load_any_case():
  upper = campaigns.load("PUSH", smoke=True)
  assert upper.name == "push"
  assert upper.identity() == campaigns.load("push", smoke=True).identity()


def test_a_campaign_resolves_its_scenarios_and_profiles_in_any_case_and_from_its_folder(tmp_path):
  (tmp_path / "mine.toml").write_text('name = "mine"\nduration = 1.0\n')
  spec = tmp_path / "c.toml"
  spec.write_text('scenarios = ["TILT", "mine.toml"]\nsensing = ["IDEAL"]\n[[controller]]\nkind = "lqr"\n')
  loaded = campaigns.load(spec)
  assert [s.name for s in loaded.scenarios] == ["tilt", "mine"]
  assert [s.profile.name for s in loaded.sensing] == ["ideal"]


def test_an_unknown_name_in_each_loader_lists_its_builtins():
  cases = [
    (scenarios.load, ScenarioError, "unknown scenario 'nope'; built-in: tilt, balance, "),
    (profiles.load, SensingError, "unknown sensing profile 'nope'; built-in: ideal, nxt; or give a path"),
    (
      campaigns.load,
      CampaignError,
      "unknown campaign 'nope'; built-in: robustness, push, pulse, delay; or give",
    ),
  ]
  for load, error, start in cases:
    with pytest.raises(error) as e:
      load("nope")
    assert _one_line(e).startswith(start), str(e.value)
