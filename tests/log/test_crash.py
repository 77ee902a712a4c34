"""Crash safety of the log: a `twsbr run --log` process killed mid-run.

The child process is the real CLI (``twsbr_mj.cli.main(["run", ...])``) with
one extra observer that, once the run reaches T_BLOCK simulated seconds,
prints a line and blocks; the test then sends SIGKILL or SIGTERM. The runs
are deterministic, so the parent compares what survived with the same run
simulated here without logging.
"""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

T_BLOCK = 3.55  # s of simulated time at which the child blocks
SCENARIO = "tilt"  # 5 s
TS = 0.1


def _child(path: str, mode: str, log: str) -> int:
  from twsbr_mj import cli
  from twsbr_mj.sim import runner as sim

  class Gate:
    def __init__(self, stop):
      self.stop, self.done = stop, False

    def start(self, rec):
      pass

    def period(self, rec, period):
      if not self.done and rec.tc[period.k] + TS >= T_BLOCK - 1e-9:
        self.done = True
        print("BLOCKED", flush=True)
        if mode == "kill":
          time.sleep(120)
        else:  # wait for the signal; the runner then polls its stop flag itself
          deadline = time.monotonic() + 120
          while not self.stop() and time.monotonic() < deadline:
            time.sleep(0.01)

    def finish(self, rec):
      pass

  execute = sim.execute  # what `twsbr run` calls with its checked plan (sim.run calls it too)

  def gated_execute(plan, *, observers=(), stop=None):
    return execute(plan, observers=[*observers, Gate(stop)], stop=stop)

  sim.execute = gated_execute
  argv = ["run", "--scenario", SCENARIO, "--Ts", str(TS)]
  return cli.main(argv + (["--log", path] if log == "log" else []))


def _start(tmp_path, mode, log="log"):
  path = tmp_path / "run.mcap"
  proc = subprocess.Popen(
    [sys.executable, __file__, "child", str(path), mode, log],
    stdout=subprocess.PIPE,
    stderr=subprocess.PIPE,
    text=True,
  )
  line = proc.stdout.readline()
  if line.strip() != "BLOCKED":
    proc.kill()
    out, err = proc.communicate(timeout=30)
    pytest.fail(f"child did not reach the block: {line!r} {out!r} {err!r}")
  return path, proc


@pytest.fixture(scope="module")
def reference():
  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.robot.mjmodel import RobotModel
  from twsbr_mj.sim import runner as sim
  from twsbr_mj.sim import scenarios

  robot = RobotModel()
  return sim.run(robot, LQRController(robot.params, Ts=TS), scenarios.load(SCENARIO))


def _complete_chunk_messages(part) -> int:
  """Messages in the chunks mcap's StreamReader reads before the truncation."""
  from mcap.records import Message
  from mcap.stream_reader import StreamReader

  n = 0
  with open(part, "rb") as f:
    try:
      for rec in StreamReader(f, validate_crcs=True).records:
        n += isinstance(rec, Message)
    except Exception:  # the cut-off record at the end
      pass
  return n


def test_sigkill_leaves_a_part_that_recover_turns_into_a_valid_log(tmp_path, reference, capsys):
  from mcap.reader import make_reader

  from twsbr_mj.cli import main
  from twsbr_mj.log.reader import read_log

  path, proc = _start(tmp_path, "kill")
  proc.send_signal(signal.SIGKILL)
  proc.communicate(timeout=30)
  assert proc.returncode == -signal.SIGKILL
  part = path.with_name(path.name + ".part")
  assert part.exists() and not path.exists()
  with open(part, "rb") as f, pytest.raises(Exception):
    make_reader(f).get_summary()  # no footer: an ordinary reader cannot open it

  assert main(["recover", str(part)]) == 0
  assert "recovered" in capsys.readouterr().out
  assert path.exists() and part.exists()
  with open(path, "rb") as f:
    r = make_reader(f)
    summary = r.get_summary()
    assert summary is not None and summary.statistics.message_count == _complete_chunk_messages(part)
    assert {c.topic for c in summary.channels.values()} >= {"/tf", "/scene", "/state", "/control"}
    names = {a.name for a in r.iter_attachments()}
    assert {"robot.xml", "config.json", "foxglove_layout.json"} <= names
    assert "record/physics/000000000000" in names

  data = read_log(path)
  ep = data.record
  assert ep.status.value == "interrupted" and data.stored_metrics is None
  n = ep.t.size
  # every row up to the last flush, none missing, equal to the run; at most 1 s lost
  np.testing.assert_array_equal(ep.t, reference.t[:n])
  np.testing.assert_array_equal(ep.x, reference.x[:n])
  np.testing.assert_array_equal(ep.qpos, reference.qpos[:n])
  np.testing.assert_array_equal(ep.u[:-1], reference.u[: n - 1])
  assert T_BLOCK - ep.t[-1] <= 1.0 + 1e-9
  np.testing.assert_array_equal(ep.u_cmd, reference.u_cmd[: ep.tc.size])

  # the .part itself reads too (up to its last complete chunk)
  np.testing.assert_array_equal(read_log(part).record.x, ep.x)
  # recovering again does not overwrite without --force
  assert main(["recover", str(part)]) == 2
  assert main(["recover", str(part), "--force"]) == 0


@pytest.mark.parametrize("log", ["log", "nolog"])
def test_sigterm_ends_the_run_with_its_table_and_exit_143(tmp_path, reference, log):
  """One behaviour with or without --log: the run stops at the end of the
  period the signal came in, prints its partial table and exits 128 + SIGTERM;
  with --log the file is complete (renamed, with metrics)."""
  from twsbr_mj.log.reader import read_log

  path, proc = _start(tmp_path, "term", log)
  proc.send_signal(signal.SIGTERM)
  out, err = proc.communicate(timeout=60)
  assert proc.returncode == 128 + signal.SIGTERM, err
  assert "interrupted" in out and "t_end[s]" in out  # the partial table
  assert "interrupted by SIGTERM" in err and "Traceback" not in err
  if log == "nolog":
    assert not path.exists()
    return
  assert path.exists() and not path.with_name(path.name + ".part").exists()
  data = read_log(path)
  ep = data.record
  assert data.complete and ep.status.value == "interrupted"
  # the run stopped at the end of the period during which the signal came
  assert ep.end_time == pytest.approx(np.ceil(T_BLOCK / TS) * TS)
  n = ep.t.size
  np.testing.assert_array_equal(ep.x, reference.x[:n])
  m = ep.metrics()
  assert m["end_time"] == data.stored_metrics["end_time"]
  assert m["max_abs_psi"] == data.stored_metrics["max_abs_psi"]


def test_ctrl_c_while_the_log_closes_lets_it_complete_then_exits_130(tmp_path, monkeypatch, capsys):
  """A Ctrl-C that comes as the run ends (here: as the logger starts closing)
  does not cut the close short: the log is complete and renamed, the run's
  own status kept; the CLI then exits 130 and says so."""
  import os

  from twsbr_mj import cli
  from twsbr_mj.log.reader import read_log
  from twsbr_mj.log.writer import McapLogger

  close = McapLogger.close

  def close_after_ctrl_c(self):
    os.kill(os.getpid(), signal.SIGINT)  # handled in this thread before the next line
    return close(self)

  monkeypatch.setattr(McapLogger, "close", close_after_ctrl_c)
  path = tmp_path / "late.mcap"
  code = cli.main(["run", "--scenario", SCENARIO, "--log", str(path)])
  err = capsys.readouterr().err
  assert code == 130 and "interrupted by SIGINT" in err, err
  assert path.exists() and not path.with_name(path.name + ".part").exists()
  data = read_log(path)
  assert data.complete and data.record.status.value == "completed"
  assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


if __name__ == "__main__" and len(sys.argv) == 5 and sys.argv[1] == "child":
  sys.exit(_child(sys.argv[2], sys.argv[3], sys.argv[4]))
