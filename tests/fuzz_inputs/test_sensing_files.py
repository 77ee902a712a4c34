"""Sensing profile files: ``twsbr run --sensing FILE.toml --scenario tilt``
(invariant: strategies.py)."""

from __future__ import annotations

import math

import pytest
from hypothesis import event, given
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
  option,
  path_name,
  toml_doc,
)

pytestmark = pytest.mark.slow  # make test-fast leaves it out

TOP = ("name", "description", "rate", "encoder", "gyro", "accelerometer")
CHANNEL = ("resolution", "noise", "bias", "bias_std", "bias_walk", "range")
# docs/sensing.md: every channel value at most 1e3 (its unit), a rate at most 1e6 Hz
CHANNEL_MAX, RATE_MAX = 1e3, 1e6
TS = 0.1  # twsbr run's default control period
# rates whose sample period is a whole number of 0.5 ms steps and whole in Ts
GOOD_RATES = (10.0, 20, 40.0, 50.0, 100.0, 200, 250.0, 500.0, 1000.0, 2000.0)
BAD_TYPE = st.one_of(
  st.booleans(),
  TEXT,
  st.lists(st.integers(0, 2), max_size=2),
  st.dates(),
  st.just({"x": 1}),
)
EXTREME = st.sampled_from([1e300, -1e300, 1e-300, FLOAT_MAX, 5e-324, 1e3, -1e3, 1e4, 1e308])


def _real(v) -> bool:
  return isinstance(v, (int, float)) and not isinstance(v, bool)


def _channel_invalid(name: str, v) -> bool:
  """Known to be refused as a channel field (else it may pass)."""
  if not _real(v) or (isinstance(v, int) and abs(v) > FLOAT_MAX):
    return True
  if name == "range":
    return math.isnan(v) or v <= 0
  if not math.isfinite(v) or abs(v) > CHANNEL_MAX:
    return True
  return name != "bias" and v < 0


def _rate_invalid(v, sensed: bool) -> bool:
  if not _real(v) or (isinstance(v, int) and abs(v) > FLOAT_MAX):
    return True
  if not math.isfinite(v) or v <= 0 or v > RATE_MAX:
    return True
  # with sensors: a whole number of samples per control period, at least one
  return sensed and (v * TS < 0.5 or abs(v * TS - round(v * TS)) > 1e-6)


@st.composite
def channels(draw, expect: Expect, sensor: str, wild: bool):
  if wild and draw(st.integers(0, 12)) == 0:  # not a table
    expect.bad(key(sensor))
    return draw(st.one_of(NUMBERS, TEXT, st.lists(st.floats(0, 1), max_size=2)))
  table = {}
  for name in draw(st.lists(st.sampled_from(CHANNEL), unique=True, max_size=6)):
    variant = draw(
      st.sampled_from(["ok"] * 5 + ["extreme", "number", "bad"] if wild else ["ok", "ok", "extreme"])
    )
    if variant == "ok":
      v = draw(
        st.floats(0.001, 10.0)
        if name == "range"
        else st.floats(-0.05, 0.05)
        if name == "bias"
        else st.floats(0, 0.05)
      )
      if name == "range" and draw(st.integers(0, 3)) == 0:
        v = math.inf
    elif variant == "extreme":
      v = draw(EXTREME)
    elif variant == "number":
      v = draw(st.one_of(NUMBERS, HUGE_INTS))
    else:
      v = draw(BAD_TYPE)
    table[name] = v
    (expect.bad if _channel_invalid(name, v) else expect.vary)(key(name) + key(sensor))
  if wild and draw(st.integers(0, 8)) == 0:
    k = draw(_unknown_key(set(CHANNEL)))
    table[k] = 0.0
    expect.bad(key(k))
  return table


@st.composite
def profile_files(draw, tmp_path_factory):
  expect = Expect()
  doc: dict = {}
  # tame files (about half) draw valid or extreme values only, so that runs
  # happen; wild ones any value, of any type, and broken layouts
  wild = draw(st.booleans())
  if draw(st.booleans()):
    good_name = st.from_regex(r"[a-z][a-z0-9_ -]{0,10}", fullmatch=True)
    name = draw(st.one_of(good_name, TEXT, st.sampled_from(["", 5])) if wild else good_name)
    doc["name"] = name
    if not isinstance(name, str) or not name:
      expect.bad(key("name"))
  if draw(st.integers(0, 3)) == 0:
    desc = draw(st.one_of(TEXT, st.integers(0, 3)) if wild else TEXT)
    doc["description"] = desc
    if not isinstance(desc, str):
      expect.bad(key("description"))
  layout = draw(
    st.sampled_from(
      ["sensed"] * 6 + ["accel", "ideal", "encoder_only", "gyro_only"] if wild else ["sensed"] * 4 + ["accel"]
    )
  )
  sensors = {
    "sensed": ("encoder", "gyro"),
    "accel": ("encoder", "gyro", "accelerometer"),
    "ideal": (),
    "encoder_only": ("encoder",),
    "gyro_only": ("gyro",),
  }[layout]
  if layout in ("encoder_only", "gyro_only"):
    expect.bad(key("gyro" if layout == "encoder_only" else "encoder"))  # the table missing
  sensed = bool(sensors)
  kind = draw(st.sampled_from(["good"] * 5 + ["missing", "number", "extreme", "bad"] if wild else ["good"]))
  if kind == "missing":
    if sensed:
      expect.bad(key("rate"))
  else:
    rate = draw(
      st.sampled_from(GOOD_RATES)
      if kind == "good"
      else st.one_of(NUMBERS, HUGE_INTS, st.sampled_from([3, 4, 5.0, 15.0, 0.5, 125.0, 300.0, 1e308]))
      if kind in ("number", "extreme")
      else BAD_TYPE
    )
    doc["rate"] = rate
    (expect.bad if _rate_invalid(rate, sensed) else expect.vary)(key("rate"))
  for s in sensors:
    doc[s] = draw(channels(expect, s, wild))
  if wild and draw(st.integers(0, 8)) == 0:
    k = draw(_unknown_key(set(TOP)))
    doc[k] = draw(st.one_of(NUMBERS, st.just({"a": 1})))
    expect.bad(key(k))
  order = draw(st.permutations(list(doc)))
  doc = {k: doc[k] for k in order}
  data = toml_doc(doc, draw(st.booleans())).encode()
  folder = tmp_path_factory.mktemp("sensing")
  path = folder / draw(st.sampled_from(["p.toml", "my sensors.toml", "p.TOML.toml"]))
  if wild and draw(st.integers(0, 15)) == 0:
    data += draw(st.sampled_from([b"\n[[[\n", b"\nrate = 1\nrate = 2\n", b"\n\xff\n"]))
    expect.bad(path_name(path))
  path.write_bytes(data)
  return path, expect


@_settings(40)
@given(st.data())
def test_sensing_files(capfd, workdir, tmp_path_factory, data):
  """``twsbr run --sensing FILE.toml --scenario tilt`` (kf, sometimes complementary)."""
  path, expect = data.draw(profile_files(tmp_path_factory))
  argv = ["run", "--sensing", str(path), "--scenario", "tilt"]
  if data.draw(st.integers(0, 3)) == 0:
    argv += ["--estimator", "complementary"]
    expect.vary(option("--estimator"))  # refused, naming itself, with a profile that has no sensors
  res = invoke(capfd, workdir, argv, {path: path.read_bytes()})
  event(f"exit {res.code}")  # --hypothesis-show-statistics: how many ran, how many were refused
  check(res, expect)


# --- regressions ----------------------------------------------------------------------


def test_regression_slow_rate(capfd, workdir, tmp_path):
  """``rate = 3`` (Ts = 0.1 s): a LinAlgError traceback from the Kalman filter's DARE."""
  path = tmp_path / "p.toml"
  path.write_text("rate = 3\n[encoder]\n[gyro]\nnoise = 0.01\n")
  _one_line_naming(
    capfd, workdir, ["run", "--sensing", str(path)], {path: path.read_bytes()}, "rate", "10 Hz"
  )
