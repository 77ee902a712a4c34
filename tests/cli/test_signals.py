"""Ctrl-C at any moment of `twsbr run`, and the usage a misspelt option gets."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# a run that outlasts every delay below: 300 s of standing (the 20 s `balance`
# scenario ended within 1 s of the start once the start-up had no python-control)
LONG = 'name = "long"\nduration = 300.0\ndescription = "stand still for 300 s"\n'
ARGV = ["run", "--scenario", "long.toml"]
# the child imports the package (twsbr_mj/__init__.py, twsbr_mj/cli), says so
# on stdout, then does what `python -m twsbr_mj.cli run --scenario balance`
# does: sys.exit(main())
READY_THEN_MAIN = (
  "import os, sys; from twsbr_mj.cli import main; os.write(1, b'ready\\n'); sys.exit(main(sys.argv[1:]))"
)


def _env():
  env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
  env.pop("PYTHONWARNINGS", None)
  return env


def _check(delay, proc, out, err, failures):
  text = err.decode(errors="replace")
  if proc.returncode != 130 or "Traceback" in text or "Error" in text:
    failures.append((delay, proc.returncode, text[-600:]))
  elif "status" not in out.decode():  # not the run's own table: the one line
    if not text.strip().splitlines()[-1].endswith("interrupted"):
      failures.append((delay, proc.returncode, text[-600:]))


@pytest.mark.slow
def test_sigint_while_run_starts_exits_130_without_a_traceback(tmp_path):
  """#13: SIGINT ~0.2 s after `twsbr run` started gave 'ImportError:
  initialization failed' and a traceback, exit 1, in 2 of 12 tries (the
  Ctrl-C landed in a C extension's module init while NumPy/MuJoCo/SciPy
  imported: pybind11 turns the KeyboardInterrupt into that ImportError), a
  KeyboardInterrupt traceback while the command's options were built, or
  death by SIGINT (-2) after 'interrupted' (a KeyboardInterrupt through
  SciPy's exec() leaves CPython's flag for it set). Wherever it lands from
  main() on (parsing, the handler's imports, the robot's build, the run):
  exit 130, no traceback, one line unless the run's own handler printed its
  table. 13 delays after the package imported, 0.02 to 1 s."""
  (tmp_path / "long.toml").write_text(LONG)
  failures: list = []
  for delay in [0.02, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6, 0.8, 1.0]:
    proc = subprocess.Popen(
      [sys.executable, "-c", READY_THEN_MAIN, *ARGV],
      stdout=subprocess.PIPE,
      stderr=subprocess.PIPE,
      cwd=tmp_path,
      env=_env(),
    )
    assert proc.stdout is not None
    assert proc.stdout.readline() == b"ready\n"
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    _check(delay, proc, out, err, failures)
  assert not failures, failures


def _before_any_line_of_ours(proc, err: bytes) -> bool:
  """The SIGINT landed before main() ran: killed before CPython's handler
  existed, or CPython's own KeyboardInterrupt traceback whose frames are the
  interpreter's and the standard library's (``<frozen runpy>``,
  ``collections/__init__.py``) and, of the package, only module-level lines
  that runpy's import runs before it calls main() (twsbr_mj/__init__.py and
  twsbr_mj/cli/__init__.py import nothing of the package at module level,
  so that window is their few definitions)."""
  text = err.decode(errors="replace")
  if proc.returncode == -signal.SIGINT and not text.strip():
    return True  # before CPython installed its handler: the default action, no output
  frames = [line for line in text.splitlines() if line.lstrip().startswith("File ")]
  ours = [f for f in frames if str(ROOT / "twsbr_mj") in f]
  if (
    text.lstrip().startswith("Exception ignored in: <function _get_module_lock")
    and frames
    and all("<frozen importlib._bootstrap>" in f for f in frames)
  ):
    # CPython's default handler raised the KeyboardInterrupt inside importlib's
    # module-lock weakref callback, and CPython ignores an exception there (CI:
    # 30 ms after the start): our handler (main() installs it after three small
    # imports) was not there yet, and no code of ours could see the signal
    return True
  return (
    proc.returncode in (1, -signal.SIGINT)
    and text.rstrip().endswith("KeyboardInterrupt")
    and bool(frames)
    # the package's own lines only at module level, while runpy imports it: no
    # function of ours (main()) had started
    and all(f.rstrip().endswith("in <module>") for f in ours)
  )


@pytest.mark.slow
def test_sigint_right_after_python_m_twsbr_mj_cli_starts(tmp_path):
  """As reported: `python -m twsbr_mj.cli run --scenario balance`, SIGINT
  0.05-0.3 s after the start (twsbr_mj/__init__.py looks its version up lazily,
  so the signal lands in main(), not in an import before it)."""
  # A SIGINT while the interpreter itself starts (site, encodings, runpy) is
  # CPython's own traceback, before any line of the package runs: the delays
  # start after that start-up, measured here. On a loaded machine the child
  # can still be that early (CI: 26 ms, a traceback of <frozen runpy> frames
  # only): such a try is told apart by its traceback and made again 20 ms
  # later; one with a frame of ours, or any other failure, fails the test
  (tmp_path / "noop.py").write_text("")
  (tmp_path / "long.toml").write_text(LONG)
  starts = []
  for _ in range(3):  # `python -m` of an empty module: the interpreter's and runpy's part
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "noop"], check=True, env=_env(), cwd=tmp_path)
    starts.append(time.perf_counter() - t0)
  start = max(starts)
  failures: list = []
  early = 0
  for delay in [start + d for d in (0.0, 0.05, 0.1, 0.15, 0.2, 0.25)]:
    for retry in range(6):
      proc = subprocess.Popen(
        [sys.executable, "-m", "twsbr_mj.cli", *ARGV],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=tmp_path,
        env=_env(),
      )
      time.sleep(delay + 0.02 * retry)
      proc.send_signal(signal.SIGINT)
      out, err = proc.communicate(timeout=30)
      if not _before_any_line_of_ours(proc, err):
        break
      early += 1
    _check(delay, proc, out, err, failures)
  assert not failures, failures
  assert early <= 6, f"{early} tries landed before the package's first line"


@pytest.mark.parametrize(
  "argv, command, named",
  [
    (["run", "--controler", "lqr"], "run", "--controler"),
    (["run", "--controler=lqr"], "run", "--controler=lqr"),
    (["report", "x.mcap", "--no-plts"], "report", "--no-plts"),
  ],
)
def test_a_misspelt_option_gets_its_commands_usage(cli_run, argv, command, named):
  """#15: `twsbr run --controler lqr` printed the top-level usage ('usage:
  twsbr [-h] [--version] COMMAND ...'): argparse reports unrecognized
  arguments from the top parser. Now the command's usage, and the option
  named (with the likely one)."""
  code, out, err = cli_run(argv)
  assert code == 2 and out == ""
  lines = err.strip().splitlines()
  assert lines[0].startswith(f"usage: twsbr {command} ")
  assert lines[-1].startswith("twsbr: error: unrecognized arguments:") and named in lines[-1]
  assert "Traceback" not in err
  if command == "run":
    assert "did you mean --controller?" in lines[-1]
