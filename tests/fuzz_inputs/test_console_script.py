"""Bad input through the installed ``twsbr`` console script, in a subprocess:
exit 2 and one line on stderr, no traceback, no MUJOCO_LOG.TXT."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # make test-fast leaves it out

SCRIPT = Path(sys.executable).with_name("twsbr")


def _subprocess_cases(folder: Path) -> dict[str, tuple[list[str], list[str]]]:
  """name -> (argv, needles the one line must contain)."""
  (folder / "huge_int.toml").write_text("M = 1" + "0" * 400 + "\n")
  (folder / "huge_duration.toml").write_text("duration = 1e308\n")
  (folder / "nan.toml").write_text("[robot]\nM = nan\n")
  (folder / "bad.toml").write_text("duration = \n")
  (folder / "random.mcap").write_bytes(bytes(range(256)) * 3)
  return {
    "set_not_a_number": (["params", "--set", "M=abc"], ["--set M"]),
    "set_nan_run": (["run", "--scenario", "tilt", "--set", "R=nan"], ["'R'"]),
    "params_nan": (["params", "--params", str(folder / "nan.toml")], ["'M'"]),
    "params_huge_int": (["params", "--params", str(folder / "huge_int.toml")], ["'M'"]),
    "scenario_bad_toml": (["run", "--scenario", str(folder / "bad.toml")], ["bad.toml"]),
    "scenario_huge_duration": (["run", "--scenario", str(folder / "huge_duration.toml")], ["duration"]),
    "timestep_denormal": (["run", "--timestep", "5e-324"], ["timestep"]),
    "report_random": (["report", str(folder / "random.mcap")], ["random.mcap"]),
    "mpc_long_period": (["run", "--scenario", "tilt", "--controller", "mpc", "--Ts", "5"], ["Ts"]),
  }


SUBPROCESS_CASES = (
  "set_not_a_number",
  "set_nan_run",
  "params_nan",
  "params_huge_int",
  "scenario_bad_toml",
  "scenario_huge_duration",
  "timestep_denormal",
  "report_random",
  "mpc_long_period",
)


@pytest.fixture(scope="module")
def subprocess_results(tmp_path_factory):
  """Every case of :func:`_subprocess_cases` run at once through the console script."""
  assert SCRIPT.is_file(), f"console script not installed next to {sys.executable}"
  folder = tmp_path_factory.mktemp("script")
  cases = _subprocess_cases(folder)
  procs = {
    name: subprocess.Popen(
      [str(SCRIPT), *argv],
      cwd=folder,
      stdout=subprocess.PIPE,
      stderr=subprocess.PIPE,
      text=True,
      errors="backslashreplace",
    )
    for name, (argv, _) in cases.items()
  }
  results = {}
  for name, p in procs.items():
    try:
      out, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
      p.kill()
      out, err = p.communicate()
    results[name] = (cases[name], p.returncode, out, err)
  results["__folder__"] = folder
  return results


@pytest.mark.parametrize("name", SUBPROCESS_CASES)
def test_console_script_bad_input_is_one_line(subprocess_results, name):
  (argv, needles), code, out, err = subprocess_results[name]
  why = f"$ twsbr {shlex.join(argv)}\nexit {code}\nstdout: {out!r}\nstderr: {err!r}"
  assert "Traceback" not in err, why
  assert code == 2, why
  lines = err.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith("twsbr"), why
  for n in needles:
    assert n in lines[0], why
  assert not (subprocess_results["__folder__"] / "MUJOCO_LOG.TXT").exists(), why
