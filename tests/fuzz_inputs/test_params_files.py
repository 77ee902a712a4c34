"""``--params FILE.toml``: parameter files given to ``twsbr params`` and
``twsbr run`` (invariant: strategies.py)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from strategies import (
  FIELDS,
  NUMBERS,
  TEXT,
  Expect,
  _one_line_naming,
  _param_invalid,
  _settings,
  _unknown_key,
  check,
  field,
  invoke,
  path_name,
  toml_doc,
)

pytestmark = pytest.mark.slow  # make test-fast leaves it out

TOML_OTHER = st.one_of(
  st.booleans(),
  TEXT,
  st.dates(),
  st.lists(st.floats(-10, 10) | st.integers(-3, 3), max_size=3),
  st.dictionaries(st.sampled_from(["a", "M", "x"]), st.integers(0, 3), min_size=1, max_size=2),
)


@st.composite
def param_entries(draw, expect: Expect, *, allow_robot_key: bool):
  """Keys and values of the top level or of the [robot] table of a parameter file."""
  entries = {}
  known = set(FIELDS) | ({"robot"} if not allow_robot_key else set())
  for _ in range(draw(st.integers(0, 4))):
    if draw(st.integers(0, 5)) == 0:
      name = draw(_unknown_key(known | set(entries)))
    else:
      name = draw(st.sampled_from(FIELDS))
    if name in entries:
      continue
    value = draw(st.one_of(NUMBERS, NUMBERS, TOML_OTHER))
    entries[name] = value
    if isinstance(value, dict) or name not in FIELDS or _param_invalid(name, value):
      expect.bad(field(name))
    else:
      expect.vary(field(name))
  return entries


@st.composite
def param_files(draw, tmp_path_factory):
  expect = Expect()
  layout = draw(
    st.sampled_from(
      ["top", "top", "robot", "robot", "mixed", "robot_scalar", "empty", "garbage", "missing", "folder"]
    )
  )
  if layout == "top":
    doc = draw(param_entries(expect, allow_robot_key=False))
  elif layout == "robot":
    doc = {"robot": draw(param_entries(expect, allow_robot_key=True))}
  elif layout == "mixed":  # keys beside [robot]: refused, naming the key outside
    outside = Expect()
    doc = draw(param_entries(outside, allow_robot_key=False))
    if not doc:
      doc = {draw(st.sampled_from(FIELDS)): 1.0}
    inner = draw(param_entries(Expect(), allow_robot_key=True))
    doc["robot"] = inner
    for k in doc:
      if k != "robot":
        expect.bad(field(k))
  elif layout == "robot_scalar":
    doc = {"robot": draw(st.one_of(NUMBERS, st.booleans(), TEXT, st.lists(st.integers(0, 2), max_size=2)))}
    expect.bad(field("robot"))
  else:
    doc = {}
  sections = draw(st.booleans())
  text = toml_doc(doc, sections)
  if layout == "robot" and not doc["robot"]:
    text = "[robot]\n"  # an empty table, written as one
  data = text.encode()
  folder = tmp_path_factory.mktemp("params")
  path = folder / draw(st.sampled_from(["p.toml", "robot params.toml", "p"]))
  if layout == "garbage":
    data = draw(
      st.sampled_from(
        [
          b"M = \n",
          b"[robot\nM = 1\n",
          b"\xff\xfe\x00M",
          b"M = 1\nM = 2\n",
          b"= 1\n",
          b"M = 0.6 0.7\n",
          b"[robot]\nM = 1\n[robot]\n",
        ]
      )
    )
    expect.bad(path_name(path))
  if layout == "missing":
    expect.bad(path_name(path))
  elif layout == "folder":
    path.mkdir()
    expect.bad(path_name(path))
  else:
    path.write_bytes(data)
  return path, expect


@_settings(40)
@given(st.data())
def test_params_files(capfd, workdir, tmp_path_factory, data):
  """``twsbr params --params FILE`` and ``twsbr run --params FILE --scenario tilt``."""
  path, expect = data.draw(param_files(tmp_path_factory))
  files = {path: path.read_bytes()} if path.is_file() else {}
  light = invoke(capfd, workdir, ["params", "--params", str(path)], files)
  check(light, expect, command="params")
  res = invoke(capfd, workdir, ["run", "--params", str(path), "--scenario", "tilt"], files)
  check(res, expect)
  if light.code == 2:
    assert res.code == 2, f"params refused what run accepted\n{light.explain()}\n{res.explain()}"


# --- regressions ----------------------------------------------------------------------


def test_regression_huge_toml_integer_parameter(capfd, workdir, tmp_path):
  """``M = 1000...0`` (401 digits) in a parameter file: OverflowError: int too
  large to convert to float (validators.positive calls math.isfinite on it)."""
  path = tmp_path / "p.toml"
  path.write_text("M = 1" + "0" * 400 + "\n")
  _one_line_naming(capfd, workdir, ["params", "--params", str(path)], {path: path.read_bytes()}, "'M'")
