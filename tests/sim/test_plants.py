"""MuJoCo's warnings go into the plant's block error and the episode's status
message: nothing raw on stdout/stderr, no MUJOCO_LOG.TXT in the working
directory (regressions)."""

import os
import subprocess
import sys
import textwrap

import mujoco
import numpy as np
import pytest

from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.robot import mjmodel
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios
from twsbr_mj.sim.plants import AnalyticPlant, MuJoCoPlant

SPIN = textwrap.dedent("""\
    name = "spin"
    duration = 1.0
    [initial]
    dpsi = 1e300
    """)


def test_diverging_cli_run_reports_mujocos_words_and_leaves_no_log(tmp_path):
  (tmp_path / "spin.toml").write_text(SPIN)
  # a subprocess: what MuJoCo's C code prints reaches the real file descriptors
  proc = subprocess.run(
    [sys.executable, "-m", "twsbr_mj.cli", "run", "--scenario", "spin.toml", "--json"],
    cwd=tmp_path,
    capture_output=True,
    text=True,
    timeout=300,
  )
  assert proc.returncode == 0, proc.stderr
  assert proc.stderr == ""
  assert "WARNING" not in proc.stdout
  assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
  assert '"status": "diverged"' in proc.stdout
  assert "Nan, Inf or huge value in QVEL" in proc.stdout  # MuJoCo's own words, in "message"


def test_block_error_quotes_the_warning_and_the_plant_recovers(tmp_path, monkeypatch, capfd):
  monkeypatch.chdir(tmp_path)
  plant = MuJoCoPlant(RobotModel())
  plant.reset(np.array([0, 0.05, 0, 0, 0, 0.0]))
  block = plant.advance(np.full((200, 2), np.nan), None)
  assert block.error.startswith("MuJoCo instability warning: Nan, Inf or huge value in CTRL")
  assert "\n" not in block.error
  # after a reset the same plant runs clean again
  plant.reset(np.array([0, 0.05, 0, 0, 0, 0.0]))
  assert plant.advance(np.zeros((200, 2)), None).error is None
  assert capfd.readouterr() == ("", "")
  assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_capture_restores_the_previous_handler_and_nests():
  seen = []
  previous = mujoco.get_mju_user_warning()
  mujoco.set_mju_user_warning(seen.append)
  try:
    m = RobotModel().model
    d = mujoco.MjData(m)
    with mjmodel.MujocoWarnings() as outer:
      with mjmodel.MujocoWarnings() as inner:
        d.qpos[0] = np.nan
        mujoco.mj_checkPos(m, d)
      assert inner.messages and outer.messages == inner.messages
    assert seen == []  # captured, not passed on
    assert mujoco.get_mju_user_warning() == seen.append
    mujoco.mj_resetData(m, d)
    d.qpos[0] = np.nan
    mujoco.mj_checkPos(m, d)  # outside any block: the user's handler again
    assert seen and "QPOS" in seen[0]
  finally:
    mujoco.set_mju_user_warning(previous)


@pytest.mark.filterwarnings("error")
def test_analytic_plant_overflow_is_an_error_not_a_warning():
  p = RobotParams()
  plant = AnalyticPlant(p, 0.0005)
  plant.reset(np.array([0.0, 0.1, 0.0, 1e200, 0.0, 1e200]))
  block = plant.advance(np.zeros((200, 2)), None)
  assert block.error is not None


def test_lqr_run_unchanged_by_the_capture():
  robot = RobotModel()
  ep = sim.run(robot, LQRController(robot.params), scenarios.BUILTIN["tilt"])
  assert ep.status is sim.EpisodeStatus.COMPLETED and ep.message == ""
  assert os.path.basename(os.getcwd())  # nothing else to say: it ran


def test_analytic_plant_gives_up_on_a_diverging_state_instead_of_hanging(tmp_path):
  # DOP853 shrank its step without end from a pitch rate of 1e9 rad/s: the
  # run hung; now the block's error ends it (diverged) within seconds
  (tmp_path / "fast.toml").write_text("duration = 1.0\n[initial]\ndpsi = 1e9\n")
  proc = subprocess.run(
    [sys.executable, "-m", "twsbr_mj.cli", "run", "--scenario", "fast.toml", "--plant", "analytic", "--json"],
    cwd=tmp_path,
    capture_output=True,
    text=True,
    timeout=120,
  )
  assert proc.returncode == 0 and proc.stderr == "", proc.stderr
  assert '"status": "diverged"' in proc.stdout and "evaluations of the dynamics" in proc.stdout
