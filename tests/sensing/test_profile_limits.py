"""Sensing profiles at their limits (regressions): a rate that gives no whole
number of samples per control period, and values near the float maximum, are
refused with one line naming the field, the value and the allowed range."""

import math
import re
import warnings
from pathlib import Path

import pytest

from twsbr_mj import cli, estimators
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sensing import Channel, SensingError, SensingProfile, load

NXT = Path(__file__).resolve().parents[2] / "twsbr_mj" / "sensing" / "nxt.toml"


def _nxt_with(tmp_path, section: str | None, field: str, value: str) -> Path:
  """A copy of nxt.toml with ``field`` of ``section`` (None: the top level) set to ``value``."""
  out, current, done = [], None, False
  for line in NXT.read_text().splitlines():
    head = line.split("#")[0].strip()
    if head.startswith("["):
      current = head.strip("[]")
    elif current == section and not done and head.split("=")[0].strip() == field:
      line, done = f"{field} = {value}", True
    out.append(line)
  assert done, (section, field)
  path = tmp_path / "profile.toml"
  path.write_text("\n".join(out) + "\n")
  return path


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


def _refused(capsys, argv, *needles):
  code, out, err, caught = _run(capsys, argv)
  assert not caught, caught
  assert code == 2, (code, out, err)
  lines = err.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith("twsbr run"), err
  for n in needles:
    assert re.search(n, lines[0]), (n, lines[0])
  return lines[0]


# --- the rate against the control period (Ts = 0.1 s) --------------------------


@pytest.mark.parametrize("rate", ["3", "4", "5", "15.0", "0.5"])
def test_rate_slower_or_no_whole_count_per_period_is_refused(capsys, tmp_path, rate):
  """rate 3 and 4 Hz gave a LinAlgError (the Kalman filter's DARE at h = 1/3 s),
  5 Hz a line without the allowed values."""
  path = _nxt_with(tmp_path, None, "rate", rate)
  line = _refused(capsys, ["run", "--sensing", str(path), "--Ts", "0.1"], r"\brate\b", re.escape(rate))
  assert "samples per control period" in line and "10 Hz" in line


def test_rate_that_fits_runs(capsys, tmp_path):
  path = _nxt_with(tmp_path, None, "rate", "20.0")
  code, out, err, caught = _run(capsys, ["run", "--sensing", str(path), "--Ts", "0.1"])
  assert (code, err, caught) == (0, "", []), (code, err, caught)


def test_kalman_filter_without_a_steady_state_gain_is_an_input_error():
  """The library path: a slow rate builds no Kalman filter (a LinAlgError before)."""
  slow = SensingProfile(name="slow", rate=3.0, encoder=Channel(), gyro=Channel(noise=0.01))
  with pytest.raises(SensingError, match=r"rate = 3\.0 Hz"):
    estimators.make("kf", RobotParams(), slow)


# --- values near the float maximum ------------------------------------------------


@pytest.mark.parametrize(
  "section, field",
  [(None, "rate"), ("gyro", "noise"), ("gyro", "bias_walk"), ("encoder", "noise"), ("gyro", "bias_std")]
  + [("gyro", "resolution"), ("gyro", "bias"), ("encoder", "bias_walk")],
)
def test_huge_values_are_refused_with_their_range(capsys, tmp_path, section, field):
  """rate, noise, bias_walk = 1e308: a RuntimeWarning (invalid cast), an
  OverflowError (noise**2) or a RuntimeWarning (overflow in the quantiser)."""
  path = _nxt_with(tmp_path, section, field, "1e308")
  where = field if section is None else f"{section}.{field}"
  line = _refused(capsys, ["run", "--sensing", str(path)], re.escape(where), r"1e\+308", r"in [\[(]")
  assert line.count(where) == 1, line  # no doubled prefix


def test_limits_hold_in_the_library():
  with pytest.raises(SensingError, match="rate"):
    SensingProfile(name="x", rate=1e308, encoder=Channel(), gyro=Channel())
  for name in ("noise", "bias_walk", "bias_std", "resolution", "bias"):
    with pytest.raises(SensingError, match=name):
      Channel(**{name: 1e308})
  Channel(noise=1e3, bias_walk=1e3, bias_std=1e3, resolution=1e3, bias=-1e3, range=1e308)  # the bounds pass


def test_tiny_resolution_quantises_without_warnings():
  """resolution = 5e-324: 1/resolution overflows (a RuntimeWarning in the quantiser before)."""
  import numpy as np

  from twsbr_mj.sensing.models import SensorSuite

  p = SensingProfile(
    name="t", rate=250.0, encoder=Channel(resolution=5e-324), gyro=Channel(resolution=1e-300)
  )
  with warnings.catch_warnings():
    warnings.simplefilter("error")
    y = SensorSuite(p).read(np.array([[0.25, -3.0, 2.0], [0.0, 1e-320, 1e9]]))
  assert np.array_equal(y[:, :2], [[0.25, -3.0], [0.0, 1e-320]]) and math.isclose(y[1, 2], 1e9, rel_tol=1e-15)


def test_builtin_profiles_still_load():
  assert load("nxt").rate == 250.0 and load("ideal").ideal
