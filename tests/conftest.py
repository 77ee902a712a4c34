"""Fixtures shared by the test files.

* ``robot``: the default :class:`~twsbr_mj.robot.mjmodel.RobotModel`, compiled once
  per session (tests that need other parameters or physics build their own).
* ``cli_run``: ``cli_run(argv) -> (exit code, stdout, stderr)`` of
  ``twsbr_mj.cli.main(argv)`` in-process, argparse's SystemExit included.
* ``no_device_writes``: for a test that tries outputs on /dev/null, /dev/full
  and the like: creating, renaming or linking a file under /dev fails the test
  instead of touching the device, and both devices are checked after it.
"""

import os
import stat

import pytest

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
