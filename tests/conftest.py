"""Fixtures shared by the test files.

* ``robot``: the default :class:`~twsbr_mj.robot.mjmodel.RobotModel`, compiled once
  per session (tests that need other parameters or physics build their own).
* ``cli_run``: ``cli_run(argv) -> (exit code, stdout, stderr)`` of
  ``twsbr_mj.cli.main(argv)`` in-process, argparse's SystemExit included.
"""

import pytest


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
