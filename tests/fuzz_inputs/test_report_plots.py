"""``twsbr report`` with its plots of real runs (standing still, tilted,
falling), logged under the file names a shell may give (invariant:
strategies.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from strategies import Expect, _settings, check, invoke, toml_doc

pytestmark = pytest.mark.slow  # make test-fast leaves it out

# file names as a shell may hand them over: a byte that is no UTF-8 arrives as
# a lone surrogate (os.fsdecode), and Path writes it back as that byte
NAMES = st.sampled_from(["run", "my run", "caf\u00e9", "\udcffrun", "r\udce9sum\u00e9"])


@st.composite
def logged_runs(draw, tmp_path_factory):
  folder = tmp_path_factory.mktemp("plots")
  doc = {"duration": draw(st.sampled_from([0.1, 0.3, 0.5]))}
  initial = draw(st.sampled_from(["still", "tilt", "fall"]))
  if initial == "tilt":
    doc["initial"] = {"psi": draw(st.floats(-0.3, 0.3))}
  elif initial == "fall":
    doc["initial"] = {"psi": 0.95, "dpsi": 10.0}
  if draw(st.booleans()):
    doc["disturbance"] = [
      {"kind": "push", "force": [draw(st.floats(-3, 3)), 0.0], "start": 0.05, "duration": 0.05}
    ]
  scenario = folder / f"{draw(NAMES)}.toml"
  scenario.write_text(toml_doc(doc, True))
  log = folder / f"{draw(NAMES)}.mcap"
  return scenario, log


@_settings(6, shrink=False)  # ~2 s an example; the draws are small already
@given(st.data())
def test_report_plots_of_real_runs(capfd, workdir, tmp_path_factory, data):
  """``twsbr run --log`` then ``twsbr report LOG`` with its plots, for a few
  short runs (standing still, tilted, falling) with file names a shell may
  give (spaces, accents, a byte that is no UTF-8): exit 0, no warning."""
  scenario, log = data.draw(logged_runs(tmp_path_factory))
  files = {scenario: scenario.read_bytes()}
  res = invoke(capfd, workdir, ["run", "--scenario", str(scenario), "--log", str(log)], files)
  check(res, Expect(codes=(0,)))
  res = invoke(capfd, workdir, ["report", str(log)], files)
  check(res, Expect(codes=(0,)), command="report")


# --- regressions ----------------------------------------------------------------------


def _logged(capfd, workdir, folder: Path, scenario_name: str, text: str, log_name: str) -> Path:
  scenario = folder / scenario_name
  scenario.write_text(text)
  log = folder / log_name
  res = invoke(capfd, workdir, ["run", "--scenario", str(scenario), "--log", str(log)])
  check(res, Expect(codes=(0,)))
  return log


def test_regression_report_of_a_run_standing_still_warns(capfd, workdir, tmp_path):
  """``twsbr report`` of a run whose pitch stays 0 (``duration = 0.2``, no
  initial state): matplotlib's "UserWarning: Attempting to set identical low
  and high ylims" twice on stderr (plots.py, set_ylim(-lim, lim) with lim = 0)."""
  log = _logged(capfd, workdir, tmp_path, "still.toml", "duration = 0.2\n", "still.mcap")
  res = invoke(capfd, workdir, ["report", str(log)])
  check(res, Expect(codes=(0,)), command="report")


@pytest.mark.parametrize(
  "scenario_name, log_name", [("\udcffx.toml", "run.mcap"), ("x.toml", "\udcffrun.mcap")]
)
def test_regression_report_with_a_non_utf8_name(capfd, workdir, tmp_path, scenario_name, log_name):
  """``twsbr run --scenario $'\\xffx.toml' --log run.mcap && twsbr report run.mcap``
  (or a log named $'\\xffrun.mcap'): TypeError traceback from matplotlib's
  set_text, the plot title holds the lone surrogate of the file name."""
  log = _logged(capfd, workdir, tmp_path, scenario_name, "duration = 0.2\n[initial]\npsi = 0.1\n", log_name)
  res = invoke(capfd, workdir, ["report", str(log)])
  check(res, Expect(codes=(0,)), command="report")
