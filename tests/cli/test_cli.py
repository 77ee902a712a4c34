"""The ``twsbr`` command line: in-process through cli.main, plus one real console-script run."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from twsbr_mj import cli
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim.scenarios import BUILTIN


def test_run_prints_the_table(capsys, cli_run):
  code, out, err = cli_run(["run", "--controller", "lqr", "--scenario", "tilt"])
  assert code == 0, err
  lines = out.strip().splitlines()
  assert "tilt" in lines[0] and "completed" in lines[0]
  header = lines[1].split()
  for column in ("status", "max|psi|[rad]", "max|u|[V]", "rms", "e_theta[rad]", "e_phi[rad]", "median[us]"):
    assert column in header
  row = lines[3].split()
  assert row[0] == "completed" and float(row[1]) == 5.0
  assert float(row[2]) == pytest.approx(0.1, abs=1e-4)  # max |psi| is the initial tilt


def test_run_json(capsys, cli_run):
  code, out, err = cli_run(["run", "--controller", "lqr", "--scenario", "tilt", "--json"])
  assert code == 0, err
  m = json.loads(out)  # exactly one JSON object
  assert isinstance(m, dict)
  assert m["status"] == "completed" and m["scenario"] == "tilt" and m["plant"] == "mujoco"
  assert m["end_time"] == 5.0
  assert m["max_abs_psi"] == pytest.approx(0.1, abs=1e-4)
  for key in ("max_abs_u", "rms_theta", "rms_phi", "compute_median_us"):
    assert isinstance(m[key], float) and m[key] >= 0, key


def test_run_options(capsys, tmp_path, cli_run):
  params = tmp_path / "robot.toml"
  params.write_text("[robot]\nM = 0.7\n")
  scenario = tmp_path / "short.toml"
  scenario.write_text("duration = 1.0\n[initial]\npsi = 0.05\n")
  code, out, err = cli_run(
    [
      "run",
      "--scenario",
      str(scenario),
      "--params",
      str(params),
      "--set",
      "m=0.035",
      "--Ts",
      "0.05",
      "--integrator",
      "rk4",
      "--motor",
      "dcmotor",
      "--json",
    ]
  )
  assert code == 0, err
  m = json.loads(out)
  assert m["status"] == "completed" and m["scenario"] == "short" and m["end_time"] == 1.0
  code, out, err = cli_run(["run", "--scenario", str(scenario), "--plant", "analytic", "--json"])
  assert code == 0, err
  assert json.loads(out)["plant"] == "analytic"


def test_a_fall_is_a_result_not_an_error(capsys, tmp_path, cli_run):
  # a weak controller (|u| <= 0.05 V) cannot hold a 0.3 rad tilt
  scenario = tmp_path / "fall.toml"
  scenario.write_text("duration = 3.0\n[initial]\npsi = 0.3\n")
  code, out, err = cli_run(["run", "--scenario", str(scenario), "--u-limit", "0.05", "--json"])
  assert code == 0, err
  m = json.loads(out)
  assert m["status"] == "fell" and m["end_time"] < 3.0 and "fell at" in m["message"]


@pytest.mark.parametrize(
  "argv, needle",
  [
    (["run", "--scenario", "nope"], "unknown scenario 'nope'"),
    (["run", "--set", "M=abc"], "--set M"),
    (["run", "--set", "M"], "NAME=VALUE"),
    (["run", "--set", "mass=1"], "unknown field 'mass'"),
    (["run", "--set", "M=-1"], "'M'"),
    (["run", "--Ts", "0.1003"], "not an integer multiple"),
    (["run", "--Ts", "0"], "Ts"),
    (["run", "--controller", "pid"], "--controller"),
    (["run", "--integrator", "leapfrog"], "integrator"),
    (["run", "--motor", "steam"], "--motor must be one of affine, callback, dcmotor"),
    (["run", "--plant", "toy"], "plant"),
    (["run", "--timestep", "-0.001"], "timestep"),
    (["run", "--scenario", "missing.toml"], "does not exist"),
    (["run", "--params", "missing.toml"], "does not exist"),
    (["run", "--set", "f_w=0.1"], "'f_w'"),
  ],
)
def test_bad_arguments_exit_2_with_one_line(capsys, argv, needle, cli_run):
  code, out, err = cli_run(argv)
  assert code == 2
  assert "Traceback" not in err and out == ""
  lines = err.strip().splitlines()
  assert len(lines) == 1, err
  assert lines[0].startswith("twsbr run: error:") and needle in lines[0]


@pytest.mark.parametrize("argv", [["run", "--Ts", "abc"], ["run", "--bogus"], ["fly"], []])
def test_argparse_errors_exit_2(capsys, argv, cli_run):
  code, out, err = cli_run(argv)
  assert code == 2
  assert "Traceback" not in err
  assert err.strip().splitlines()[-1].startswith("twsbr: error:")


def test_params_and_scenarios_commands(capsys, cli_run):
  code, out, _ = cli_run(["params", "--json"])
  assert code == 0 and json.loads(out) == RobotParams().as_dict()
  code, out, _ = cli_run(["scenarios"])
  assert code == 0
  assert [line.split()[0] for line in out.strip().splitlines()] == list(BUILTIN)


def test_console_script():
  script = Path(sys.executable).with_name("twsbr")
  assert script.is_file(), f"console script not installed next to {sys.executable}"
  out = subprocess.run(
    [str(script), "run", "--controller", "lqr", "--scenario", "tilt", "--json"],
    capture_output=True,
    text=True,
    timeout=120,
  )
  assert out.returncode == 0, out.stderr
  assert json.loads(out.stdout)["status"] == "completed"


def test_log_refuses_to_replace_an_existing_file_without_force(tmp_path, capsys):
  """A typo such as --log README.md must not destroy the file."""
  victim = tmp_path / "notes.md"
  victim.write_text("keep me\n")
  rc = cli.main(["run", "--scenario", "tilt", "--log", str(victim)])
  err = capsys.readouterr().err
  assert rc == 2 and "--force" in err and len(err.strip().splitlines()) == 1
  assert victim.read_text() == "keep me\n"
  rc = cli.main(["run", "--scenario", "tilt", "--log", str(victim), "--force"])
  assert rc == 0 and victim.read_bytes()[:8] == b"\x89MCAP0\r\n"
