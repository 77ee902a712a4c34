"""`twsbr report` and `twsbr recover` on damaged, cut and still-written logs
(issue items 7, 8 and 15): a damaged log is named as such, with what is
missing or corrupt, and exit 1 (the metrics that could be recomputed are still
printed); a `.part` still being written is refused with one line, exit 2.
Damage is made by hand on a real short run."""

import json
import os

import pytest
from mcap.reader import make_reader

from twsbr_mj.cli import main
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.log.lifecycle import is_locked, part_path
from twsbr_mj.log.reader import read_log
from twsbr_mj.log.writer import McapLogger
from twsbr_mj.robot.mjmodel import SimOptions
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

TS = 0.1


@pytest.fixture(scope="module")
def log(robot, tmp_path_factory):
  """A complete 3 s log."""
  path = tmp_path_factory.mktemp("log") / "run.mcap"
  sc = scenarios.load("pulse").with_changes(duration=3.0)
  with McapLogger(path, robot=robot) as lg:
    sim.run(robot, LQRController(robot.params, Ts=TS), sc, observers=[lg])
  return path


def _summary(path):
  with open(path, "rb") as f:
    return make_reader(f).get_summary()


def _write(tmp_path, name, data):
  p = tmp_path / name
  p.write_bytes(bytes(data))
  return p


def _report(capsys, path, *extra):
  code = main(["report", str(path), "--no-plots", "--out", str(path.parent / "rep"), *extra])
  cap = capsys.readouterr()
  assert "Traceback" not in cap.err
  return code, cap.out, cap.err


def test_report_names_a_zeroed_chunk_and_exits_1(log, tmp_path, capsys):
  """#7: 4 KiB zeroed inside a chunk of viewer messages (the mcap reader:
  'LZ4F_decompress failed'; recover: a corrupt chunk) gave exit 0 and 'equal
  the in-run metrics'. Now: '1 corrupt chunk' with its span, exit 1, and the
  metrics (the run record is intact) still printed."""
  idx = next(c for c in _summary(log).chunk_indexes if c.message_start_time <= 1.5e9 <= c.message_end_time)
  data = bytearray(log.read_bytes())
  mid = idx.chunk_start_offset + idx.chunk_length // 2
  data[mid : mid + 4096] = bytes(4096)
  p = _write(tmp_path, "zeroed.mcap", data)
  code, out, err = _report(capsys, p)
  assert code == 1
  line = err.strip()
  assert "\n" not in line and line.startswith("twsbr report: the log is damaged:")
  assert "1 corrupt chunk" in line
  assert f"{idx.message_start_time / 1e9:.3f}-{idx.message_end_time / 1e9:.3f} s" in line
  assert "completed" in out and "max|psi|" in out  # what could be recomputed
  code, out, err = _report(capsys, p, "--json")
  assert code == 1
  doc = json.loads(out)
  assert doc["damaged"] and any("1 corrupt chunk" in d for d in doc["damage"])
  assert doc["matches_run"] and "max_abs_psi" in doc


def test_report_names_a_log_cut_to_half(log, tmp_path, capsys):
  """#7: a completed log cut to half gave exit 0 ('interrupted', no word of
  the missing bytes). Now 'cut short' with the bytes known to be missing."""
  src = log.read_bytes()
  p = _write(tmp_path, "half.mcap", src[: len(src) // 2])
  code, out, err = _report(capsys, p)
  assert code == 1
  line = err.strip()
  assert "\n" not in line and line.startswith("twsbr report: the log is damaged:")
  assert "cut short: at least" in line and "bytes missing" in line
  missing = int(line.split("cut short: at least ")[1].split()[0])
  assert 0 < missing <= len(src) - len(src) // 2
  assert "interrupted" in out and "max|psi|" in out


@pytest.mark.parametrize("cut, count", [(5, "5"), (10, "10"), (37, "at least 37")])
def test_report_names_the_missing_last_bytes(log, tmp_path, capsys, cut, count):
  """#7: a completed log missing its last bytes (the closing magic, part of
  the footer, the whole footer) gave exit 0, 'equal the in-run metrics'. The
  footer and the magic have fixed sizes, so a cut inside them is counted
  exactly; without any footer, what the summary lost is not known: 'at least'."""
  src = log.read_bytes()
  p = _write(tmp_path, "tail.mcap", src[:-cut])
  code, out, err = _report(capsys, p)
  assert code == 1
  assert f"cut short: {count} bytes missing" in err and "\n" not in err.strip()
  assert "completed" in out
  assert not read_log(p).complete


def test_report_names_missing_summary_bytes(log, tmp_path, capsys):
  """#7: cut inside the summary (100 bytes short): at least the rest of that
  record and the footer are missing."""
  src = log.read_bytes()
  p = _write(tmp_path, "tail100.mcap", src[:-100])
  code, _, err = _report(capsys, p)
  assert code == 1
  missing = int(err.split("cut short: at least ")[1].split()[0])
  assert 37 < missing <= 100


def test_report_of_a_whole_log_is_not_damaged(log, tmp_path, capsys):
  code, out, err = _report(capsys, log)
  assert code == 0 and err == ""
  assert "equal the in-run metrics" in out and "damaged" not in out


def test_report_refuses_a_part_that_is_still_being_written(robot, tmp_path, capsys):
  """#8: report on the .part of a running log said 'interrupted' (exit 0);
  the docs say it is refused: one line naming the writer, exit 2."""
  path = tmp_path / "run.mcap"
  sc = scenarios.load("tilt").with_changes(duration=2.0)
  seen = {}

  class TryReport:
    def start(self, rec):
      pass

    def period(self, rec, period):
      if period.k == 15 and not seen:  # the first flush (1 s) is on disk by now
        seen["locked"] = is_locked(part_path(path))
        seen["code"] = main(["report", str(part_path(path)), "--no-plots"])
        seen["cap"] = capsys.readouterr()

    def finish(self, rec):
      pass

  with McapLogger(path, robot=robot) as lg:
    sim.run(robot, LQRController(robot.params, Ts=TS), sc, observers=[lg, TryReport()])
  assert seen["locked"] and seen["code"] == 2
  err = seen["cap"].err.strip()
  assert err.startswith("twsbr report: error:") and "\n" not in err
  assert f"still being written by process {os.getpid()}" in err and "wait" in err
  assert "delete" not in err
  assert seen["cap"].out == ""
  assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]  # no report folder


def _record_end(path, name):
  att = next(a for a in _summary(path).attachment_indexes if a.name == name)
  return att.offset + att.length


def test_recover_of_a_file_cut_between_records_says_what_is_missing(log, tmp_path, capsys):
  """#15: a file cut exactly after a whole record gave 'the file was cut
  short: 0 trailing bytes dropped'. Say what was wrong: no end of data,
  summary or footer; never '0 bytes'."""
  src = log.read_bytes()
  second = round(1.0 / SimOptions().timestep)  # the physics block of t = 1-2 s
  end = _record_end(log, f"record/physics/{second:012d}")
  p = _write(tmp_path, "cut.mcap.part", src[:end])
  assert main(["recover", str(p), "-o", str(tmp_path / "fixed.mcap")]) == 0
  out = capsys.readouterr().out
  assert " 0 " not in out and "0 trailing" not in out
  assert "cut short" in out and "after its last complete record" in out
  # report names it too, and says the bytes missing (at least the end-of-data and footer records)
  code, _, err = _report(capsys, p)
  assert code == 1 and "cut short: at least 50 bytes missing" in err


def test_recover_of_a_file_missing_its_footer_is_not_complete(log, tmp_path, capsys):
  """#15: a log missing its last 10 bytes: recover said 'the input was
  complete and undamaged'."""
  src = log.read_bytes()
  p = _write(tmp_path, "tail.mcap", src[:-10])
  assert main(["recover", str(p), "-o", str(tmp_path / "fixed.mcap")]) == 0
  out = capsys.readouterr().out
  assert "complete and undamaged" not in out
  assert "cut short: 10 bytes missing" in out
