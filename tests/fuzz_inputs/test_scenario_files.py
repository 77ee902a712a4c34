"""Scenario files: ``twsbr run --scenario FILE.toml`` (invariant: strategies.py)."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st
from strategies import (
  FLOAT_MAX,
  HUGE_INTS,
  NUMBERS,
  TEXT,
  Expect,
  _one_line_naming,
  _settings,
  _unknown_key,
  check,
  invoke,
  key,
  path_name,
  toml_doc,
)

STATE = ("theta", "psi", "dtheta", "dpsi", "phi", "dphi")
SIGNALS = ("theta", "position", "phi")
SHAPES = ("step", "pulse", "constant")


SCENARIO_KEYS = ("name", "description", "duration", "initial", "reference", "disturbance")
MODERATE = st.floats(-2.0, 2.0)
EXTREME = st.sampled_from([1e300, -1e300, 1e-300, FLOAT_MAX, 5e-324, 1e6])
BAD_NUMBER = st.one_of(
  st.sampled_from([math.nan, math.inf, -math.inf]),
  st.booleans(),
  TEXT,
  st.lists(st.integers(0, 2), max_size=2),
  st.dates(),
  st.just({"x": 1}),
  HUGE_INTS,
)


@st.composite
def durations(draw, expect: Expect, name: str = "duration"):
  """A duration and what it means: short and valid, tiny or huge (refused), or bad."""
  kind = draw(st.sampled_from(["ok"] * 6 + ["tiny", "huge", "nonpositive", "bad"]))
  if kind == "ok":
    expect.vary(key(name))
    return draw(st.one_of(st.floats(0.0005, 2.0), st.sampled_from([1, 2, 0.0005])))
  expect.bad(key(name))
  if kind == "tiny":  # below one physics step of the default 0.5 ms
    return draw(st.sampled_from([1e-300, 5e-324, 1e-9, 1e-4, 0.00049]))
  if kind == "huge":  # a record of more than 4 GiB: refused before any allocation
    expect.memory = True
    return draw(
      st.one_of(st.floats(7, 308).map(lambda e: 10.0**e), st.sampled_from([FLOAT_MAX, 10**20, 10**400, 1e9]))
    )
  if kind == "nonpositive":
    return draw(st.sampled_from([0, 0.0, -0.0, -1, -1e300, -5e-324]))
  return draw(BAD_NUMBER)


@st.composite
def initial_tables(draw, expect: Expect):
  kind = draw(st.sampled_from(["table"] * 5 + ["not_table"]))
  if kind == "not_table":
    expect.bad(key("initial"))
    return draw(st.one_of(NUMBERS, TEXT, st.lists(st.floats(-1, 1), max_size=3)))
  out = {}
  for name in draw(st.lists(st.sampled_from(STATE), unique=True, max_size=6)):
    variant = draw(st.sampled_from(["ok"] * 5 + ["extreme", "bad"]))
    if variant == "ok":
      out[name] = draw(st.floats(-0.9, 0.9) if name == "psi" else MODERATE)
      expect.vary(key(name))
    elif variant == "extreme" and name == "psi":  # beyond the fall limit: refused
      out[name] = draw(st.sampled_from([1.0, -1.0, 1.5, 1e300, -FLOAT_MAX]))
      expect.bad(key(name))
    elif variant == "extreme":  # finite, allowed: the run says what happens
      out[name] = draw(EXTREME)
      expect.vary(key(name))
    else:
      out[name] = draw(BAD_NUMBER)
      expect.bad(key(name))
  if draw(st.integers(0, 6)) == 0:
    k = draw(_unknown_key(set(STATE)))
    out[k] = 0.0
    expect.bad(key(k))
  return out


@st.composite
def references(draw, expect: Expect):
  r = {}
  signal_ = draw(st.sampled_from(SIGNALS))
  shape = draw(st.sampled_from(SHAPES))
  r["signal"], r["shape"] = signal_, shape
  r["amplitude"] = draw(st.one_of(MODERATE, MODERATE, MODERATE, EXTREME))
  if draw(st.booleans()):
    r["start"] = draw(st.floats(0, 3))
  if shape == "pulse" or draw(st.booleans()):
    r["width"] = draw(st.floats(0.01, 3))
  for k in r:
    expect.vary(key(k))
  fault = draw(
    st.sampled_from([None] * 4 + ["signal", "shape", "missing", "amplitude", "start", "width", "unknown"])
  )
  if fault in ("signal", "shape"):
    r[fault] = draw(
      st.one_of(TEXT, st.integers(0, 3), st.sampled_from(["Theta", "STEP", "pos"])).filter(
        lambda v: v not in SIGNALS + SHAPES
      )
    )
    expect.bad(key(fault))
  elif fault == "missing":
    gone = draw(st.sampled_from(["signal", "shape", "amplitude"]))
    del r[gone]
    expect.bad(key(gone))
  elif fault == "amplitude":
    r["amplitude"] = draw(BAD_NUMBER)
    expect.bad(key("amplitude"))
  elif fault == "start":
    r["start"] = draw(st.one_of(BAD_NUMBER, st.sampled_from([-1.0, -5e-324, -1e300])))
    expect.bad(key("start"))
  elif fault == "width":
    if shape == "pulse":
      r["width"] = draw(st.sampled_from([0, 0.0, -1.0, math.nan, "1"]))
    else:
      r["width"] = draw(st.sampled_from([-1.0, -5e-324, math.nan, "1", True]))
    expect.bad(key("width"))
  elif fault == "unknown":
    k = draw(_unknown_key(set(r) | {"signal", "shape", "amplitude", "start", "width"}))
    r[k] = 1
    expect.bad(key(k))
  return r


@st.composite
def disturbances(draw, expect: Expect):
  d = {}
  kind = draw(st.sampled_from(["push", "voltage", None]))
  if kind is not None:
    d["kind"] = kind
  vec = "offset" if kind == "voltage" else "force"
  d[vec] = draw(st.lists(st.one_of(MODERATE, MODERATE, MODERATE, EXTREME), min_size=2, max_size=2))
  if draw(st.booleans()):
    d["start"] = draw(st.floats(0, 3))
  d["duration"] = draw(st.one_of(st.floats(1e-6, 3), st.sampled_from([1e-12, 1e9, 5e-324])))
  for k in d:
    expect.vary(key(k))
  fault = draw(
    st.sampled_from(
      [None] * 4 + ["kind", "vector", "missing_vector", "start", "duration", "missing_duration", "unknown"]
    )
  )
  if fault == "kind":
    d["kind"] = draw(
      st.one_of(TEXT, st.integers(0, 2), st.just("Push")).filter(lambda v: v not in ("push", "voltage"))
    )
    expect.bad(key("kind"))
  elif fault == "vector":
    d[vec] = draw(
      st.one_of(
        st.lists(st.floats(-1, 1), max_size=4).filter(lambda v: len(v) != 2),
        st.tuples(BAD_NUMBER, st.floats(-1, 1)).map(list),
        NUMBERS,
        TEXT,
        st.just({"x": 1.0, "y": 0.0}),
      )
    )
    expect.bad(key(vec))
  elif fault == "missing_vector":
    del d[vec]
    expect.bad(key(vec))
  elif fault == "start":
    d["start"] = draw(st.one_of(BAD_NUMBER, st.sampled_from([-1.0, -1e300])))
    expect.bad(key("start"))
  elif fault == "duration":
    d["duration"] = draw(st.one_of(BAD_NUMBER, st.sampled_from([0, 0.0, -1.0, -5e-324])))
    expect.bad(key("duration"))
  elif fault == "missing_duration":
    del d["duration"]
    expect.bad(key("duration"))
  elif fault == "unknown":
    k = draw(_unknown_key(set(d) | {"kind", "force", "offset", "start", "duration"}))
    d[k] = 1.0
    expect.bad(key(k))
  return d


@st.composite
def array_of(draw, expect: Expect, name: str, item):
  kind = draw(st.sampled_from(["tables"] * 6 + ["not_array", "not_tables"]))
  if kind == "not_array":
    expect.bad(key(name))
    return draw(st.one_of(NUMBERS, TEXT, st.just({"signal": "theta"})))
  if kind == "not_tables":
    expect.bad(key(name))
    return draw(st.lists(st.one_of(st.integers(0, 3), TEXT), min_size=1, max_size=2))
  return [draw(item(expect)) for _ in range(draw(st.integers(0, 3)))]


@st.composite
def scenario_files(draw, tmp_path_factory):
  expect = Expect()
  doc = {}
  if draw(st.booleans()):
    name = draw(
      st.one_of(
        st.from_regex(r"[a-z][a-z0-9_ -]{0,10}", fullmatch=True), TEXT, st.sampled_from(["", 5, True, ["x"]])
      )
    )
    doc["name"] = name
    if not isinstance(name, str) or not name:
      expect.bad(key("name"))
  if draw(st.integers(0, 3)) == 0:
    desc = draw(st.one_of(TEXT, st.integers(0, 3), st.lists(TEXT, max_size=1)))
    doc["description"] = desc
    if not isinstance(desc, str):
      expect.bad(key("description"))
  if draw(st.integers(0, 12)) == 0:
    expect.bad(key("duration"))  # missing
  else:
    doc["duration"] = draw(durations(expect))
  if draw(st.booleans()):
    doc["initial"] = draw(initial_tables(expect))
  if draw(st.booleans()):
    doc["reference"] = draw(array_of(expect, "reference", references))
  if draw(st.booleans()):
    doc["disturbance"] = draw(array_of(expect, "disturbance", disturbances))
  if draw(st.integers(0, 8)) == 0:
    k = draw(_unknown_key(set(SCENARIO_KEYS)))
    doc[k] = draw(st.one_of(NUMBERS, st.just({"a": 1})))
    expect.bad(key(k))
  order = draw(st.permutations(list(doc)))
  doc = {k: doc[k] for k in order}
  data = toml_doc(doc, draw(st.booleans())).encode()
  folder = tmp_path_factory.mktemp("scenario")
  path = folder / draw(st.sampled_from(["s.toml", "my scenario.toml", "s.TOML.toml", "scen"]))
  if draw(st.integers(0, 15)) == 0:
    data += draw(st.sampled_from([b"\n[[[\n", b"\nname = 1\nname = 2\n", b"\n\xff\n"]))
    expect.bad(path_name(path))
  path.write_bytes(data)
  return path, expect


@_settings(60)
@given(st.data())
def test_scenario_files(capfd, workdir, tmp_path_factory, data):
  """``twsbr run --scenario FILE.toml``."""
  path, expect = data.draw(scenario_files(tmp_path_factory))
  res = invoke(capfd, workdir, ["run", "--scenario", str(path)], {path: path.read_bytes()})
  check(res, expect)


# --- regressions ----------------------------------------------------------------------


def test_regression_huge_toml_integer_duration(capfd, workdir, tmp_path):
  """``duration = 1000...0`` (401 digits) in a scenario file: OverflowError
  in validators.positive (math.isfinite of a huge int)."""
  path = tmp_path / "s.toml"
  path.write_text("duration = 1" + "0" * 400 + "\n")
  _one_line_naming(capfd, workdir, ["run", "--scenario", str(path)], {path: path.read_bytes()}, "duration")


def test_regression_duration_near_float_max(capfd, workdir, tmp_path):
  """``duration = 1e308``: duration / dt overflows to inf and
  record.physics_rows raises OverflowError: cannot convert float infinity to
  integer, instead of the memory refusal 1e300 gets."""
  path = tmp_path / "s.toml"
  path.write_text("duration = 1e308\n")
  res = invoke(capfd, workdir, ["run", "--scenario", str(path)], {path: path.read_bytes()})
  check(res, Expect(invalid=[key("duration")], memory=True))
