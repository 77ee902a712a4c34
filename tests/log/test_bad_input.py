"""Damaged, foreign and still-written logs: each test names the defect it pins.
Damage is made by hand on real logs; what survives is
compared with the run itself."""

import os

import numpy as np
import pytest
from mcap.reader import make_reader

from twsbr_mj.cli import main
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.log import recover as recover_mod
from twsbr_mj.log.lifecycle import is_locked, part_path
from twsbr_mj.log.reader import read_log
from twsbr_mj.log.writer import McapLogger
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

TS = 0.1


@pytest.fixture(scope="module")
def log(robot, tmp_path_factory):
  """A complete 3 s log and the run that wrote it."""
  path = tmp_path_factory.mktemp("log") / "run.mcap"
  sc = scenarios.load("pulse").with_changes(duration=3.0)
  with McapLogger(path, robot=robot) as lg:
    rec = sim.run(robot, LQRController(robot.params, Ts=TS), sc, observers=[lg])
  return path, rec


def _one_line_error(capsys, command):
  err = capsys.readouterr().err.strip()
  assert err.startswith(f"twsbr {command}: error:") and "\n" not in err, err
  assert "Traceback" not in err
  return err


def _copy(src, dst):
  dst.write_bytes(src.read_bytes())
  return dst


def _summary(path):
  with open(path, "rb") as f:
    return make_reader(f).get_summary()


def test_recover_refuses_a_part_that_is_still_being_written(robot, tmp_path, capsys):
  """#1: recover on a running log's .part wrote a partial copy over the run's
  own output once the run finished first. The writer holds a lock; recover
  refuses a locked .part and names the writing process."""
  path = tmp_path / "run.mcap"
  sc = scenarios.load("tilt").with_changes(duration=2.0)
  seen = {}

  class TryRecover:
    def start(self, rec):
      pass

    def period(self, rec, period):
      if period.k == 15 and not seen:  # the first flush (1 s) is on disk by now
        seen["locked"] = is_locked(part_path(path))
        seen["code"] = main(["recover", str(part_path(path))])
        seen["err"] = capsys.readouterr().err

    def finish(self, rec):
      pass

  with McapLogger(path, robot=robot) as lg:
    rec = sim.run(robot, LQRController(robot.params, Ts=TS), sc, observers=[lg, TryRecover()])
  assert seen["locked"] and seen["code"] == 2
  assert f"still being written by process {os.getpid()}" in seen["err"]
  assert "\n" not in seen["err"].strip()
  # the run's own file is whole and nothing else was written
  assert read_log(path).record.n_phys == rec.n_phys
  assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]
  assert not is_locked(path)


def test_recover_never_replaces_an_output_that_appears_meanwhile(log, tmp_path, monkeypatch, capsys):
  """#1: the output is checked again when it is put in place (a link, not a
  rename): a file that appeared while recovering is kept; the message says
  where the input is, truthfully."""
  part = _copy(log[0], tmp_path / "r.mcap.part")
  out = tmp_path / "r.mcap"
  write = recover_mod.write_records

  def racing(dest, records):
    counts = write(dest, records)
    out.write_bytes(b"the finished run")  # the run finished first
    return counts

  monkeypatch.setattr(recover_mod, "write_records", racing)
  assert main(["recover", str(part)]) == 2
  assert "appeared while recovering" in _one_line_error(capsys, "recover")
  assert out.read_bytes() == b"the finished run"
  assert not (tmp_path / "r.mcap.recovering").exists()
  monkeypatch.setattr(recover_mod, "write_records", write)
  assert main(["recover", str(part), "-o", str(tmp_path / "x.mcap")]) == 0
  assert f"the input {part} is left in place" in capsys.readouterr().out


@pytest.mark.parametrize("command", ["report", "recover"])
def test_flipped_bytes_mid_file_give_no_traceback(log, tmp_path, capsys, command):
  """#6: 100 flipped bytes in the middle of a log: report raised
  'RuntimeError: LZ4F_decompress failed'. Wherever the bytes land, each
  command ends with a one-line error (exit 2) or a result that names the
  damage (exit 0/1), never a traceback."""
  src = log[0].read_bytes()
  for offset in range(len(src) // 8, len(src) * 7 // 8, len(src) // 9):
    bad = bytearray(src)
    bad[offset : offset + 100] = bytes(b ^ 0xFF for b in bad[offset : offset + 100])
    p = tmp_path / f"bad{offset}.mcap"
    p.write_bytes(bytes(bad))
    args = [command, str(p)] + (
      ["--no-plots"] if command == "report" else ["-o", str(tmp_path / f"out{offset}.mcap")]
    )
    code = main(args)
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    if code == 2:
      assert cap.err.strip().startswith(f"twsbr {command}: error:") and "\n" not in cap.err.strip()
      continue
    assert code in (0, 1)
    if command == "report":
      assert "equal the in-run metrics" in cap.out or "lost rows" in cap.err
      continue
    # what recover wrote is a valid log: every row it kept is the run's
    back = read_log(tmp_path / f"out{offset}.mcap")
    kept = ~np.isnan(back.record.x[:, 0])
    np.testing.assert_array_equal(back.record.x[kept], log[1].x[: back.record.n_phys][kept])
    assert (code == 1) == bool(back.gaps or "corrupt" in cap.out)


def _damage_chunk_at(path, t_s):
  """Flip bytes inside the compressed data of the chunk holding time t_s."""
  idx = next(
    c for c in _summary(path).chunk_indexes if c.message_start_time <= t_s * 1e9 <= c.message_end_time
  )
  data = bytearray(path.read_bytes())
  mid = idx.chunk_start_offset + idx.chunk_length // 2
  data[mid : mid + 64] = bytes(b ^ 0x5A for b in data[mid : mid + 64])
  path.write_bytes(bytes(data))
  return idx


def test_a_corrupt_viewer_chunk_is_reported_with_its_span(log, tmp_path, capsys):
  """#10: recover said 'the input was complete' over a corrupt middle chunk.
  Now it names the chunks it skipped and their time span; the run record (in
  its own blocks) is intact, so the recovered record equals the run."""
  path, rec = log
  p = _copy(path, tmp_path / "bad.mcap")
  idx = _damage_chunk_at(p, 1.5)
  assert main(["recover", str(p), "-o", str(tmp_path / "fixed.mcap")]) == 1
  out = capsys.readouterr().out
  assert "1 corrupt chunks skipped" in out
  assert f"{idx.message_start_time / 1e9:.3f}-{idx.message_end_time / 1e9:.3f} s" in out
  assert "the input was complete" not in out
  data = read_log(tmp_path / "fixed.mcap")
  np.testing.assert_array_equal(data.record.x, rec.x)
  assert data.record.status.value == "completed" and not data.gaps
  # report on the damaged file names the damage (exit 1) and still gives the run's metrics
  assert main(["report", str(p), "--no-plots"]) == 1
  out = capsys.readouterr().out
  assert "viewer messages are damaged" in out and "equal the in-run metrics" in out


def test_a_lost_record_block_is_a_gap_with_the_time_lost(log, tmp_path, capsys):
  """#10: rows the file lost are reported (recover: the gap and the time lost;
  the reader: NaN rows, `gaps`, the status message) instead of a silent
  'completed'."""
  path, rec = log
  s = round(1.0 / rec.dt)  # physics rows per second: the second block holds t = 1-2 s
  p = _copy(path, tmp_path / "bad.mcap")
  att = next(a for a in _summary(p).attachment_indexes if a.name == f"record/physics/{s:012d}")
  data = bytearray(p.read_bytes())
  mid = att.offset + att.length // 2
  data[mid : mid + 16] = bytes(b ^ 0x77 for b in data[mid : mid + 16])
  p.write_bytes(bytes(data))
  back = read_log(p)
  assert back.gaps == [(1.0, 2.0)] and not back.complete
  assert "log damaged: rows at t = 1.000-2.000 s lost (1.000 s" in back.record.message
  assert np.isnan(back.record.x[s : 2 * s]).all()
  np.testing.assert_array_equal(back.record.x[:s], rec.x[:s])
  np.testing.assert_array_equal(back.record.x[2 * s :], rec.x[2 * s :])
  assert main(["recover", str(p), "-o", str(tmp_path / "fixed.mcap")]) == 1
  out = capsys.readouterr().out
  assert "the run record lost rows at t = 1.000-2.000 s (1.000 s of the run)" in out
  assert main(["report", str(p), "--no-plots"]) == 1
  assert "the log lost rows" in capsys.readouterr().err


def _foreign(tmp_path):
  from mcap.writer import Writer

  p = tmp_path / "foreign.mcap"
  with open(p, "wb") as f:
    w = Writer(f)
    w.start(profile="ros2", library="someone else")
    sid = w.register_schema("std_msgs/String", "ros2msg", b"string data")
    cid = w.register_channel("/chatter", "cdr", sid)
    for i in range(10):
      w.add_message(cid, log_time=i, publish_time=i, data=b"\x00\x01\x00\x00hi")
    w.add_metadata("settings", {"x": "1"})  # a metadata record of that name, not ours
    w.finish()
  return p


def _empty(tmp_path):
  from mcap.writer import Writer

  p = tmp_path / "empty.mcap"
  with open(p, "wb") as f:
    w = Writer(f)
    w.start()
    w.finish()
  return p


@pytest.mark.parametrize("make", ["foreign", "empty", "head100"])
@pytest.mark.parametrize("command", ["recover", "report"])
def test_what_is_not_a_twsbr_log_is_refused(log, tmp_path, capsys, make, command):
  """#11: recover wrote a 0-message file (exit 0) from a foreign MCAP, an empty
  valid MCAP or the first 100 bytes of a log."""
  if make == "foreign":
    p = _foreign(tmp_path)
  elif make == "empty":
    p = _empty(tmp_path)
  else:
    p = tmp_path / "head.mcap.part"
    p.write_bytes(log[0].read_bytes()[:100])
  before = sorted(x.name for x in tmp_path.iterdir())
  assert main([command, str(p)] + (["--no-plots"] if command == "report" else [])) == 2
  err = _one_line_error(capsys, command)
  assert str(p.name) in err
  assert sorted(x.name for x in tmp_path.iterdir()) == before  # nothing written


@pytest.mark.parametrize(
  "record, key, value",
  [
    ("settings", "scenario", '"pulse"'),  # found by the fuzzer: a string, not a table
    ("settings", "dt", "-0.5"),
    ("settings", "nq", "2.5"),
    ("settings", "metrics", '{"lead": "x"}'),
    ("episode", "n_phys", "1e15"),  # must not allocate 1e15 rows
    ("episode", "status", '"exploded"'),
  ],
)
@pytest.mark.parametrize("command", ["report", "recover"])
def test_damaged_metadata_values_are_one_line_errors(log, tmp_path, capsys, record, key, value, command):
  """A metadata value of the wrong type or range (a flipped byte in JSON text,
  found by tests/fuzz/fuzz_log.py) is refused with one line naming it."""
  from mcap import records as R

  from twsbr_mj.log.scan import iter_records

  def edited():
    for rec in iter_records(log[0]):
      if isinstance(rec, R.Metadata) and rec.name == record:
        rec = R.Metadata(name=rec.name, metadata={**rec.metadata, key: value})
      yield rec

  p = tmp_path / "damaged.mcap"
  recover_mod.write_records(p, edited())
  assert (
    main([command, str(p)] + (["--no-plots"] if command == "report" else ["-o", str(tmp_path / "o.mcap")]))
    == 2
  )
  err = _one_line_error(capsys, command)
  assert f"'{record}' metadata is damaged" in err and key in err
