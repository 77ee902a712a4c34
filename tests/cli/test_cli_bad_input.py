"""The ``twsbr`` command line on bad input and at its edges: start-up imports,
--version, choices, ``params`` with overrides, what the CLI catches, closed
pipes and output folders checked before any work."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from twsbr_mj import cli
from twsbr_mj.cli import options as cli_args
from twsbr_mj.core.errors import InputError, UsageError
from twsbr_mj.core.outputs import output_dir
from twsbr_mj.robot.params import RobotParams

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "twsbr_mj"
HEAVY = ("numpy", "mujoco", "scipy", "control", "foxglove", "mcap", "matplotlib", "osqp")


def _script() -> Path:
  script = Path(sys.executable).with_name("twsbr")
  assert script.is_file(), f"console script not installed next to {sys.executable}"
  return script


def test_the_mpc_options_are_settings_fields():
  """Every --mpc option names a field of MPCSettings."""
  from twsbr_mj.controllers.mpc_settings import MPCSettings

  fields = {f.name for f in dataclasses.fields(MPCSettings)}
  assert set(cli_args.MPC_OPTIONS.values()) <= fields


# --- start-up: what the light commands import ------------------------------------

_PROBE = """
import os, sys
sys.stdout = open(os.devnull, "w")
from twsbr_mj import cli
try:
  code = cli.main({argv!r})
except SystemExit as e:
  code = e.code
print(json.dumps({{"code": code, "heavy": [m for m in {heavy!r} if m in sys.modules]}}),
      file=sys.__stdout__)
"""


def _probe(argv: list[str]) -> dict:
  """Run cli.main(argv) in a fresh interpreter: its exit code and the heavy
  packages loaded by then."""
  code = "import json\n" + _PROBE.format(argv=argv, heavy=HEAVY)
  r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
  assert r.returncode == 0, r.stderr
  return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
  "argv",
  [
    ["--help"],
    ["--version"],
    ["params"],
    ["params", "--set", "M=0.7", "--json"],
    ["run", "--help"],
    ["bench", "paper", "--help"],
    ["report", "--help"],
    ["recover", "--help"],
    ["scenarios"],
  ],
)
def test_light_commands_import_nothing_heavy(argv):
  r = _probe(argv)
  assert r["code"] == 0
  assert r["heavy"] == []


def test_building_every_light_parser_imports_nothing_heavy():
  """Every command's options, nested ones (bench paper, bench sweep) included."""
  code = (
    "import sys\nfrom twsbr_mj import cli\n"
    "p = cli.build_parser()\n"
    "sub = next(a for a in p._actions if a.dest == 'command')\n"
    "def walk(parser):\n"
    "  parser.format_help()\n"
    "  for a in parser._actions:\n"
    "    for child in (getattr(a, 'choices', None) or {}).values() if "
    "isinstance(a, type(sub)) else ():\n"
    "      walk(child)\n"
    "walk(p)\n"
    "print(sorted(sub.choices), file=sys.stderr)\n"
    f"print([m for m in {HEAVY!r} if m in sys.modules])\n"
  )
  r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
  assert r.returncode == 0, r.stderr
  assert r.stdout.strip() == "[]"
  assert r.stderr.strip() == str(sorted(cli.COMMANDS))


# --- --version, choices ----------------------------------------------------------------


def test_version(capsys, cli_run):
  code, out, err = cli_run(["--version"])
  assert code == 0, err
  assert out.strip() == f"twsbr {importlib.metadata.version('twsbr-mj')}"


def test_help_lists_the_choices(capsys, cli_run):
  code, out, _ = cli_run(["run", "--help"])
  assert code == 0
  for choices in (
    "{lqr,mpc,lqt,policy,tube,robust}",
    "{dlqr,continuous}",
    "{paper,bryson}",
    "{mujoco,analytic}",
    "{euler,implicitfast,implicit,rk4}",
    "{affine,callback,dcmotor}",
  ):
    assert choices in out
  code, out, _ = cli_run(["bench", "paper", "--help"])
  assert code == 0 and "{euler,implicitfast,implicit,rk4}" in out


def test_names_are_case_insensitive():
  args = cli.build_parser().parse_args(
    ["run", "--controller", "MPC", "--integrator", "RK4", "--plant", "Analytic", "--motor", "DCMotor"]
  )
  assert (args.controller, args.integrator, args.plant, args.motor) == ("mpc", "rk4", "analytic", "dcmotor")
  from twsbr_mj.controllers.mpc import MPCController

  assert isinstance(cli_args.make_controller("MPC", RobotParams(), Ts=0.1, u_limit=None), MPCController)


@pytest.mark.parametrize(
  "argv, expected",
  [
    (
      ["run", "--controller", "pid"],
      "twsbr run: error: --controller must be one of lqr, mpc, lqt, policy, tube, robust; got 'pid'",
    ),
    (["run", "--plant", "toy"], "twsbr run: error: --plant must be one of mujoco, analytic; got 'toy'"),
    (
      ["run", "--integrator", "leapfrog"],
      "twsbr run: error: --integrator must be one of euler, implicitfast, implicit, rk4; got 'leapfrog'",
    ),
    (
      ["run", "--motor", "steam"],
      "twsbr run: error: --motor must be one of affine, callback, dcmotor; got 'steam'",
    ),
    (
      ["bench", "paper", "--integrator", "x"],
      "twsbr bench paper: error: --integrator must be one of euler, implicitfast, implicit, rk4; got 'x'",
    ),
    (["run", "--Ts", "0"], "twsbr run: error: --Ts must be a positive number of seconds, got 0.0"),
    (["run", "--u-limit", "-1"], "twsbr run: error: --u-limit must be a positive number of volts, got -1.0"),
  ],
)
def test_a_bad_option_value_is_one_line_naming_the_option(capsys, argv, expected, cli_run):
  code, out, err = cli_run(argv)
  assert (code, out, err) == (2, "", expected + "\n")


# --- params with overrides -------------------------------------------------------------


def test_params_shows_set_and_file_overrides(capsys, tmp_path, cli_run):
  robot = tmp_path / "robot.toml"
  robot.write_text("[robot]\nR = 0.05\n")
  code, out, err = cli_run(["params", "--params", str(robot), "--set", "M=0.7", "--json"])
  assert code == 0, err
  assert json.loads(out) == RobotParams(R=0.05, M=0.7).as_dict()
  code, out, err = cli_run(["params", "--params", str(robot), "--set", "M=0.7"])
  assert code == 0, err
  *rows, footer = out.splitlines()
  assert footer == "* differs from the default (2 of 15)"
  table = {line[2:].split()[0]: line for line in rows}
  assert list(table) == list(RobotParams().as_dict())
  assert sorted(n for n, line in table.items() if line.startswith("* ")) == ["M", "R"]
  assert table["M"].split()[2] == "0.7" and table["M"].endswith("(default 0.6)")
  assert table["R"].split()[2] == "0.05" and table["R"].endswith("(default 0.04)")
  assert table["m"].split()[1] == "0.03" and "default" not in table["m"]


def test_params_without_options_marks_nothing(capsys, cli_run):
  code, out, _ = cli_run(["params"])
  lines = out.splitlines()
  assert code == 0 and len(lines) == len(RobotParams().as_dict())
  assert all(line.startswith("  ") and "(default" not in line for line in lines)


@pytest.mark.parametrize(
  "argv, needle",
  [
    (["params", "--set", "mass=1"], "--set: robot parameters: unknown field 'mass'"),
    (["params", "--set", "M=-1"], "--set: parameter 'M'"),
    (["params", "--params", "missing.toml"], "--params: parameter file 'missing.toml' does not exist"),
  ],
)
def test_params_bad_overrides_are_one_line(capsys, argv, needle, cli_run):
  code, out, err = cli_run(argv)
  assert code == 2 and out == ""
  assert err.startswith("twsbr params: error: ") and needle in err and err.count("\n") == 1


def test_params_file_that_is_a_folder_is_one_line(capsys, tmp_path, cli_run):
  code, out, err = cli_run(["params", "--params", str(tmp_path)])
  assert code == 2 and out == "" and err.count("\n") == 1
  assert err.startswith("twsbr params: error: --params: ") and str(tmp_path) in err


# --- what the CLI catches ----------------------------------------------------------------


def test_usage_error_is_an_input_error():
  assert issubclass(UsageError, InputError)


@pytest.mark.parametrize("exc", [ValueError("an internal bug"), OSError(5, "Input/output error")])
def test_an_internal_error_keeps_its_traceback(monkeypatch, exc):
  """Only InputError is bad input; a ValueError or OSError from the code is a bug."""

  def handler(args):
    raise exc

  monkeypatch.setitem(cli.COMMANDS, "params", (cli.COMMANDS["params"][0], handler, "x"))
  with pytest.raises(type(exc)):
    cli.main(["params"])


def test_an_input_error_is_one_line(monkeypatch, capsys):
  def handler(args):
    raise InputError("field 'x' must be positive,\ngot -1")

  monkeypatch.setitem(cli.COMMANDS, "params", (cli.COMMANDS["params"][0], handler, "x"))
  assert cli.main(["params"]) == 2
  assert capsys.readouterr().err == "twsbr params: error: field 'x' must be positive, got -1\n"


def test_a_missing_required_module_is_not_hidden(monkeypatch):
  """mpc and the MCAP writer are required: an ImportError is a broken install,
  not "not available in this build"."""
  monkeypatch.setitem(sys.modules, "twsbr_mj.controllers.mpc", None)
  with pytest.raises(ImportError):
    cli_args.make_controller("mpc", RobotParams(), Ts=0.1, u_limit=None)


def test_a_missing_log_writer_is_not_hidden(monkeypatch, tmp_path):
  monkeypatch.setitem(sys.modules, "twsbr_mj.log.writer", None)
  with pytest.raises(ImportError):
    cli.main(["run", "--log", str(tmp_path / "run.mcap")])
  assert not (tmp_path / "run.mcap").exists()


# --- closed pipe -------------------------------------------------------------------------


@pytest.mark.parametrize("argv", [["params"], ["--version"], ["run", "--json"]])
def test_a_closed_stdout_ends_quietly_with_141(argv):
  """``twsbr ... | head -c 20``: the reader is gone before the command writes
  (the pipe's read end is closed before the child starts). (``--help`` is
  argparse's, which ignores write errors and exits 0.)"""
  read_end, write_end = os.pipe()
  os.close(read_end)
  try:
    r = subprocess.run(
      [str(_script()), *argv], stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120
    )
  finally:
    os.close(write_end)
  assert (r.returncode, r.stderr) == (cli.EXIT_PIPE, "")


# --- output folders are checked before any work ----------------------------------------------


def _no_work(*args, **kwargs):
  raise AssertionError("the benchmark started although its output folder is unusable")


@pytest.mark.parametrize("option", ["--out", "--log-dir"])
def test_bench_paper_refuses_a_file_as_output_folder(monkeypatch, capsys, tmp_path, option, cli_run):
  from twsbr_mj.paper import study as bench

  monkeypatch.setattr(bench, "run_paper", _no_work)
  victim = tmp_path / "paper"
  victim.write_text("keep me\n")
  argv = ["bench", "paper", option, str(victim)]
  if option == "--log-dir":
    argv += ["--out", str(tmp_path / "out")]
  code, out, err = cli_run(argv)
  assert (code, out) == (2, "")
  assert err == f"twsbr bench paper: error: {option} {str(victim)!r} exists and is not a folder\n"
  assert victim.read_text() == "keep me\n"
  assert not (tmp_path / "out").exists()


def test_bench_paper_output_file_fails_before_the_heavy_imports(tmp_path):
  """The check runs while parsing: no NumPy or MuJoCo is imported (which alone takes seconds
  on a cold start)."""
  (tmp_path / "paper").write_text("")
  r = _probe(["bench", "paper", "--out", str(tmp_path / "paper")])
  assert r == {"code": 2, "heavy": []}


@pytest.mark.parametrize(
  "prog, argv",
  [("twsbr bench sweep", ["bench", "sweep", "--out"]), ("twsbr report", ["report", "x.mcap", "--out"])],
)
def test_an_output_folder_below_a_file_is_one_line(capsys, tmp_path, prog, argv, cli_run):
  (tmp_path / "file").write_text("")
  target = tmp_path / "file" / "sub"
  code, out, err = cli_run([*argv, str(target)])
  assert (code, out) == (2, "")
  assert err == (f"{prog}: error: --out {str(target)!r}: {str(tmp_path / 'file')!r} is not a folder\n")


def test_output_dir_names_the_option_when_it_cannot_create_the_folder(tmp_path):
  (tmp_path / "file").write_text("")
  with pytest.raises(UsageError, match=r"^--out '.*sub': cannot write there: "):
    output_dir("--out", tmp_path / "file" / "sub")
  assert output_dir("--out", tmp_path / "new" / "dir").is_dir()
