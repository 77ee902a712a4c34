"""Fixtures shared by the test files.

* ``robot``: the default :class:`~twsbr_mj.robot.mjmodel.RobotModel`, compiled once
  per session (tests that need other parameters or physics build their own).
* ``cli_run``: ``cli_run(argv) -> (exit code, stdout, stderr)`` of
  ``twsbr_mj.cli.main(argv)`` in-process, argparse's SystemExit included.
* ``libfuzzer``: an atheris target of tests/fuzz/ under libFuzzer with the
  project's limits: ``.seeds(target, folder)`` writes its corpus,
  ``.run(target, corpus, seconds, env=None)`` gives (exit code, output, inputs
  tried), ``.report(name, runs, seconds)`` records the count in
  ``$TWSBR_FUZZ_REPORT`` (one entry per target).
* ``no_device_writes``: for a test that tries outputs on /dev/null, /dev/full
  and the like: creating, renaming or linking a file under /dev fails the test
  instead of touching the device, and both devices are checked after it.

A suite started with SIGINT ignored (``nohup make test &`` from a shell
without job control) gets Python's own Ctrl-C handler back first: the tests
of what Ctrl-C does, in this process and in the commands they start (which
would inherit the ignored signal), test the package, not how it was launched.
"""

import json
import os
import re
import signal
import stat
import subprocess
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
  signal.signal(signal.SIGINT, signal.default_int_handler)


def _fuzz_env(extra=None) -> dict:
  path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
  return {**os.environ, "PYTHONPATH": path, **(extra or {})}


def _fuzz_seeds(target: Path, folder: Path) -> None:
  """The target writes its seed corpus (real files made by the package) into ``folder``."""
  subprocess.run(
    [sys.executable, str(target), "--seeds", str(folder)], check=True, timeout=120, env=_fuzz_env()
  )


def _fuzz_run(target: Path, corpus: Path, seconds: int, env=None) -> tuple[int, str, int | None]:
  # crash and timeout inputs go beside the corpus, not into the working directory
  artifacts = f"{corpus.parent / 'artifacts'}{os.sep}"
  os.makedirs(artifacts, exist_ok=True)
  res = subprocess.run(
    [
      sys.executable,
      str(target),
      str(corpus),
      f"-max_total_time={seconds}",
      "-timeout=10",
      "-rss_limit_mb=4096",
      "-print_final_stats=1",
      f"-artifact_prefix={artifacts}",
    ],
    capture_output=True,
    text=True,
    timeout=seconds + 120,
    env=_fuzz_env(env),
  )
  log = res.stdout + res.stderr
  done = re.search(r"Done (\d+) runs in (\d+) second", log)
  return res.returncode, log, int(done.group(1)) if done else None


def _fuzz_report(name: str, runs: int, seconds: int) -> None:
  where = os.environ.get("TWSBR_FUZZ_REPORT")
  if where:
    path = Path(where)
    report = json.loads(path.read_text()) if path.exists() else {}
    report[name] = {"inputs": runs, "seconds": seconds}
    path.write_text(json.dumps(report))


@pytest.fixture(scope="session")
def libfuzzer():
  return types.SimpleNamespace(seeds=_fuzz_seeds, run=_fuzz_run, report=_fuzz_report)


DEVICES = ("/dev/null", "/dev/full")


def _under_dev(path) -> bool:
  try:
    return os.path.abspath(os.fsdecode(path)).startswith("/dev/")
  except (TypeError, ValueError):
    return False


@pytest.fixture
def no_device_writes(monkeypatch):
  """A write that would create, replace or link a file under /dev fails the
  test (raises AssertionError) instead of touching the machine's devices."""
  real_open, real_replace, real_rename, real_link = os.open, os.replace, os.rename, os.link

  def guarded_open(path, flags, *args, **kwargs):
    if flags & os.O_CREAT and _under_dev(path):
      raise AssertionError(f"would create {path!r}")
    return real_open(path, flags, *args, **kwargs)

  def guarded(real):
    def move(src, dst, *args, **kwargs):
      if _under_dev(dst) or _under_dev(src):
        raise AssertionError(f"would replace {dst!r}")
      return real(src, dst, *args, **kwargs)

    return move

  monkeypatch.setattr(os, "open", guarded_open)
  monkeypatch.setattr(os, "replace", guarded(real_replace))
  monkeypatch.setattr(os, "rename", guarded(real_rename))
  monkeypatch.setattr(os, "link", guarded(real_link))
  yield
  for dev in DEVICES:
    assert stat.S_ISCHR(os.stat(dev).st_mode), f"{dev} is no longer a character device"
    assert not os.path.exists(dev + ".part")


@pytest.fixture(scope="session")
def robot():
  from twsbr_mj.robot.mjmodel import RobotModel

  return RobotModel()


@pytest.fixture
def cli_run(capsys):
  from twsbr_mj import cli

  def run(argv):
    try:
      code = cli.main(argv)
    except SystemExit as e:
      code = e.code
    out, err = capsys.readouterr()
    return code, out, err

  return run
