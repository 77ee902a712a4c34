"""Output paths of the commands that write a file (the output layer,
:mod:`twsbr_mj.core.outputs`): ``twsbr run --log``, ``twsbr recover -o``,
``twsbr campaign replay --log``, ``twsbr validate --out``, ``twsbr bench
--out``. Each test names the defect of the issue it pins (#1 a device or FIFO
replaced by ``--force``, #6 a full disk, #9 tracebacks on output paths, #10
an empty ``--log``).

/dev/null and /dev/full are used as they are, never replaced: every test runs
under :func:`no_device_writes`, which makes any attempt to create, rename or
link a file under /dev fail the test instead (in-process calls), and checks
afterwards that both are still character devices.
"""

from __future__ import annotations

import contextlib
import os
import resource
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.log.lifecycle import part_path
from twsbr_mj.log.writer import McapLogger
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

TS = 0.1
DEVICES = ("/dev/null", "/dev/full")
LONG = "a" * 300 + ".mcap"


pytestmark = pytest.mark.usefixtures("no_device_writes")  # the guard: tests/conftest.py


@pytest.fixture(scope="module")
def short(tmp_path_factory):
  path = tmp_path_factory.mktemp("sc") / "short.toml"
  path.write_text('name = "short"\nduration = 0.3\n[initial]\npsi = 0.05\n')
  return str(path)


@pytest.fixture(scope="module")
def part(robot, tmp_path_factory):
  """A .part as a killed run leaves it (a complete log, renamed)."""
  folder = tmp_path_factory.mktemp("part")
  path = folder / "run.mcap"
  sc = scenarios.load("tilt").with_changes(duration=1.5)
  with McapLogger(path, robot=robot) as lg:
    sim.run(robot, LQRController(robot.params, Ts=TS), sc, observers=[lg])
  p = part_path(path)
  path.rename(p)
  return p


def _targets(tmp_path: Path) -> dict[str, Path]:
  """Things in the way that are not regular files."""
  fifo = tmp_path / "fifo.mcap"
  os.mkfifo(fifo)
  folder = tmp_path / "dir.mcap"
  folder.mkdir()
  null = tmp_path / "null.mcap"  # a private copy of /dev/null (root only)
  with contextlib.suppress(PermissionError):
    os.mknod(null, stat.S_IFCHR | 0o666, os.makedev(1, 3))
  found = {"fifo": fifo, "dir": folder, "/dev/null": Path("/dev/null"), "/dev/full": Path("/dev/full")}
  if null.exists():
    found["chardev"] = null
  return found


def _mode(path: Path) -> int:
  return stat.S_IFMT(os.lstat(path).st_mode)


def _one_line(err: str, command: str, *needles: str) -> str:
  err = err.strip()
  assert "Traceback" not in err, err
  assert len(err.splitlines()) == 1 and err.startswith(f"twsbr {command}"), err
  assert ": error: " in err, err
  for n in needles:
    assert n in err, err
  return err


KINDS = ["fifo", "dir", "chardev", "/dev/null", "/dev/full"]


def _target(tmp_path, kind):
  targets = _targets(tmp_path)
  if kind not in targets:
    pytest.skip("mknod needs root")
  return targets[kind]


# --- #1: --force only ever replaces a regular file ----------------------------------------


@pytest.mark.parametrize("force", [True, False])
@pytest.mark.parametrize("kind", KINDS)
def test_run_log_never_replaces_what_is_not_a_regular_file(tmp_path, cli_run, short, kind, force):
  """#1: ``twsbr run --log /dev/null --force`` replaced the device node with a
  regular file (so did /dev/full and a FIFO)."""
  target = _target(tmp_path, kind)
  before = _mode(target)
  code, out, err = cli_run(["run", "--scenario", short, "--log", str(target)] + ["--force"] * force)
  assert code == 2
  _one_line(err, "run", "--log", repr(str(target)))
  assert _mode(target) == before
  assert not part_path(target).exists()
  assert "log:" not in out  # refused before the run


@pytest.mark.parametrize("kind", KINDS)
def test_recover_output_never_replaces_what_is_not_a_regular_file(tmp_path, cli_run, part, kind):
  """#1 and #9: ``twsbr recover P -o F --force`` replaced a device or FIFO; on
  a folder (``-o DIR --force``) it ended with a traceback."""
  target = _target(tmp_path, kind)
  before = _mode(target)
  code, out, err = cli_run(["recover", str(part), "-o", str(target), "--force"])
  assert code == 2
  _one_line(err, "recover", repr(str(target)))
  assert _mode(target) == before
  assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temp left


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
  """A finished one-episode campaign folder."""
  from twsbr_mj.campaign import dataset, episode
  from twsbr_mj.campaign import spec as specs

  s = specs.from_dict(
    {
      "name": "t",
      "samples": 1,
      "seed": 7,
      "scenarios": [{"name": "short", "duration": 0.3, "initial": {"psi": 0.05}}],
      "controller": [{"key": "lqr", "kind": "lqr"}],
      "factors": {"robot.M": {"dist": "relative", "spread": 0.1}},
    }
  )
  out = tmp_path_factory.mktemp("campaign") / "c"
  dataset.open_folder(out, s)
  w = dataset.RowWriter(out, s)
  w.add(episode.run_batch(s.identity(), s.digest(), range(s.n_episodes)))
  w.flush()
  dataset.finalise(out, s)
  return out


@pytest.mark.parametrize("kind", KINDS)
def test_replay_log_never_replaces_what_is_not_a_regular_file(tmp_path, cli_run, campaign, kind):
  """#1: ``twsbr campaign replay DIR --episode K --log F --force`` replaced a
  device or FIFO."""
  target = _target(tmp_path, kind)
  before = _mode(target)
  code, out, err = cli_run(
    ["campaign", "replay", str(campaign), "--episode", "0", "--log", str(target), "--force"]
  )
  assert code == 2
  _one_line(err, "campaign", "--log", repr(str(target)))
  assert _mode(target) == before


def test_replay_log_replaces_a_regular_file_with_force(tmp_path, cli_run, campaign):
  target = tmp_path / "old.mcap"
  target.write_bytes(b"old")
  code, out, err = cli_run(
    ["campaign", "replay", str(campaign), "--episode", "0", "--log", str(target), "--force"]
  )
  assert code == 0, err
  assert target.read_bytes()[:8] == b"\x89MCAP0\r\n"


# --- #9: output paths that gave tracebacks ------------------------------------------------


def test_run_log_name_too_long_is_one_line(tmp_path, cli_run, short):
  """#9: ``twsbr run --log aaa...(300).mcap`` ended with an OSError traceback."""
  code, out, err = cli_run(["run", "--scenario", short, "--log", str(tmp_path / LONG)])
  assert code == 2
  _one_line(err, "run", "--log", "File name too long")
  assert list(tmp_path.iterdir()) == []


def test_run_log_name_that_fits_but_not_with_part_is_one_line(tmp_path, cli_run, short):
  """#9: a 252-byte name fits, its .part (257 bytes) does not."""
  name = "b" * 247 + ".mcap"
  code, out, err = cli_run(["run", "--scenario", short, "--log", str(tmp_path / name)])
  assert code == 2
  _one_line(err, "run", "--log", "File name too long")


def test_run_log_below_a_regular_file_is_one_line(tmp_path, cli_run, short):
  (tmp_path / "f").write_text("keep")
  code, out, err = cli_run(["run", "--scenario", short, "--log", str(tmp_path / "f" / "x.mcap")])
  assert code == 2
  _one_line(err, "run", "--log", "not a folder")
  assert (tmp_path / "f").read_text() == "keep"


def test_recover_output_name_too_long_is_one_line(tmp_path, cli_run, part):
  """#9: ``twsbr recover P -o aaa...(300)`` ended with a traceback."""
  code, out, err = cli_run(["recover", str(part), "-o", str(tmp_path / ("a" * 300))])
  assert code == 2
  _one_line(err, "recover", "File name too long")
  assert list(tmp_path.iterdir()) == []


def test_recover_replaces_a_regular_file_with_force_atomically(tmp_path, cli_run, part):
  out = tmp_path / "r.mcap"
  out.write_bytes(b"old")
  code, _, err = cli_run(["recover", str(part), "-o", str(out)])
  assert code == 2 and out.read_bytes() == b"old"
  _one_line(err, "recover", "--force")
  code, _, err = cli_run(["recover", str(part), "-o", str(out), "--force"])
  assert code == 0, err
  assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"
  assert sorted(p.name for p in tmp_path.iterdir()) == ["r.mcap"]


@contextlib.contextmanager
def _immutable(folder: Path):
  """``folder`` that even root cannot write to (chattr +i), or a skip."""
  if os.geteuid() != 0 or shutil.which("chattr") is None:
    pytest.skip("chattr +i needs root")
  if subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode != 0:
    pytest.skip("this file system has no immutable flag")
  try:
    yield folder
  finally:
    subprocess.run(["chattr", "-i", str(folder)], check=True)


def test_validate_out_in_an_unwritable_folder_is_one_line_before_any_check(tmp_path, cli_run):
  """#9: ``twsbr validate --out DIR`` in an unwritable folder ended, after
  the checks, with a traceback from the plots. Now refused before any work."""
  locked = tmp_path / "locked"
  locked.mkdir()
  with _immutable(locked):
    code, out, err = cli_run(["validate", "--lines", "7", "--out", str(locked / "v")])
  assert code == 2
  _one_line(err, "validate", "--out", "v'")
  assert out == ""


def test_validate_out_in_proc_is_one_line(cli_run):
  code, out, err = cli_run(["validate", "--lines", "7", "--out", "/proc/twsbr_validate"])
  assert code == 2
  _one_line(err, "validate", "--out", "/proc/twsbr_validate")


@pytest.mark.parametrize("option", ["--out", "--log-dir"])
def test_bench_folder_name_too_long_is_one_line(tmp_path, cli_run, option):
  """#9: ``twsbr bench paper --out aaa...(300)`` ended with an OSError
  traceback while parsing."""
  code, out, err = cli_run(["bench", "paper", option, str(tmp_path / ("a" * 300))])
  assert code == 2
  _one_line(err, "bench", option, "File name too long")


def test_bench_sweep_out_name_too_long_is_one_line(tmp_path, cli_run):
  code, out, err = cli_run(["bench", "sweep", "--out", str(tmp_path / ("a" * 300))])
  assert code == 2
  _one_line(err, "bench", "--out", "File name too long")


def test_bench_paper_files_in_the_way_are_refused_before_any_run(tmp_path, monkeypatch, robot):
  """#9: a folder (or FIFO) named like one of the study's files ended, after
  the whole study, with a traceback; refused before the first run now."""
  from twsbr_mj.core.errors import InputError
  from twsbr_mj.paper import study

  ran = []
  empty = {"rows": [], "episodes": {}, "scenario": {}}
  monkeypatch.setattr(study, "run_case", lambda *a, **k: ran.append(1) or empty)
  for name in ("paper.json", "case1_mujoco.png", "case1_lqr_mujoco.mcap"):
    out = tmp_path / name.replace(".", "_")
    out.mkdir()
    os.mkfifo(out / name)
    with pytest.raises(InputError, match="not a regular file"):
      study.run_paper(
        out=out, robot=robot, plants=("mujoco",), figures=True, log_dir=out, echo=lambda *a: None
      )
    assert stat.S_ISFIFO(os.lstat(out / name).st_mode)
  assert ran == []


def test_study_json_is_written_atomically(tmp_path, monkeypatch, robot):
  """paper.json replaces the previous one only when complete."""
  from twsbr_mj.paper import study

  monkeypatch.setattr(study, "run_case", lambda *a, **k: {"rows": [], "episodes": {}, "scenario": {}})
  (tmp_path / "paper.json").write_text("old")
  study.run_paper(out=tmp_path, robot=robot, plants=("mujoco",), figures=False, echo=lambda *a: None)
  assert (tmp_path / "paper.json").read_text().startswith("{")
  assert sorted(p.name for p in tmp_path.iterdir()) == ["paper.json"]


# --- #10: an empty --log ----------------------------------------------------------------


def test_run_empty_log_name_is_refused(cli_run, short):
  """#10: ``twsbr run --log ""`` ran without a log and exited 0."""
  code, out, err = cli_run(["run", "--scenario", short, "--log", ""])
  assert code == 2
  _one_line(err, "run", "--log", "''")
  assert out == ""


def test_replay_empty_log_name_is_refused(cli_run, campaign):
  code, out, err = cli_run(["campaign", "replay", str(campaign), "--episode", "0", "--log", ""])
  assert code == 2
  _one_line(err, "campaign", "--log", "''")


# --- #6: a full disk -------------------------------------------------------------------


def _limited(max_bytes: int):
  def limit():
    resource.setrlimit(resource.RLIMIT_FSIZE, (max_bytes, max_bytes))

  return limit


@pytest.mark.slow
def test_run_with_a_full_disk_keeps_the_part_and_prints_the_metrics(tmp_path):
  """#6: ``ulimit -f 1000; twsbr run --scenario balance --log x.mcap`` gave
  three chained FoxgloveError tracebacks, exit 1 and no metrics table. Now:
  one line naming the file and the error, the metrics table, the .part kept
  for ``twsbr recover``, exit 1 (the run completed, its log could not be
  written)."""
  env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
  r = subprocess.run(
    [sys.executable, "-m", "twsbr_mj.cli", "run", "--scenario", "balance", "--log", "x.mcap"],
    cwd=tmp_path,
    capture_output=True,
    text=True,
    timeout=300,
    env=env,
    preexec_fn=_limited(1000 * 1024),
  )
  assert r.returncode == 1, r.stderr
  _one_line(r.stderr, "run", "'x.mcap.part'", "File too large", "twsbr recover")
  assert "on scenario 'balance'" in r.stdout and "completed" in r.stdout, r.stdout
  assert "log: x.mcap.part" in r.stdout
  assert not (tmp_path / "x.mcap").exists()
  part = tmp_path / "x.mcap.part"
  assert part.exists()
  rec = subprocess.run(
    [sys.executable, "-m", "twsbr_mj.cli", "recover", "x.mcap.part"],
    cwd=tmp_path,
    capture_output=True,
    text=True,
    timeout=300,
    env=env,
  )
  assert rec.returncode in (0, 1), rec.stderr
  assert "Traceback" not in rec.stderr
  assert (tmp_path / "x.mcap").exists() and part.exists()


@pytest.mark.slow
def test_run_with_a_full_disk_json(tmp_path):
  """#6 with --json: the one JSON object still printed, the error on stderr."""
  import json

  env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
  r = subprocess.run(
    [sys.executable, "-m", "twsbr_mj.cli", "run", "--scenario", "balance", "--log", "x.mcap", "--json"],
    cwd=tmp_path,
    capture_output=True,
    text=True,
    timeout=300,
    env=env,
    preexec_fn=_limited(1000 * 1024),
  )
  assert r.returncode == 1, r.stderr
  _one_line(r.stderr, "run", "'x.mcap.part'")
  m = json.loads(r.stdout)
  assert m["status"] == "completed" and m["log"] == "x.mcap.part"


def test_replay_library_refuses_an_empty_log_name(campaign):
  from twsbr_mj.campaign.replay import replay
  from twsbr_mj.core.errors import InputError

  with pytest.raises(InputError, match="--log must be a file name, got ''"):
    replay(campaign, 0, log="")


def test_a_writer_that_fails_mid_run_keeps_the_run_and_the_part(robot, tmp_path):
  """#6 in the library, as /dev/full would fail: the SDK's writer raises
  (``RuntimeError: FoxgloveError: ...``) at a flush. The run goes on to its
  end, :meth:`close` raises nothing, the .part (every chunk written before)
  is kept and ``write_error`` is one line naming it."""
  from twsbr_mj.log.recover import recover

  path = tmp_path / "r.mcap"

  class Full:
    def __getattr__(self, name):
      def fail(*args, **kwargs):
        raise RuntimeError(
          "FoxgloveError: MCAP error: I/O error from writing, or reading a compression stream"
        )

      return fail

  class FillTheDisk:
    def start(self, rec):
      pass

    def period(self, rec, period):
      if period.k == 25:  # after the first flush (1 s)
        lg._writer._writer = Full()

    def finish(self, rec):
      pass

  lg = McapLogger(path, robot=robot)
  sc = scenarios.load("tilt").with_changes(duration=3.0)
  try:
    rec = sim.run(robot, LQRController(robot.params, Ts=TS), sc, observers=[lg, FillTheDisk()])
  finally:
    written = lg.close()
  assert rec.status.value == "completed" and rec.end_time == pytest.approx(3.0)
  assert written == part_path(path) and not path.exists()
  e = lg.write_error
  assert e is not None and "\n" not in str(e)
  assert repr(str(part_path(path))) in str(e) and "twsbr recover" in str(e)
  res = recover(part_path(path))
  assert res.record_end is not None and res.record_end >= 1.0 - 1e-9


def test_a_final_name_taken_meanwhile_is_not_replaced(robot, tmp_path):
  """A FIFO that appears at the final name while the run is written is never
  replaced, ``force`` or not: the .part is kept, ``write_error`` says why."""
  path = tmp_path / "r.mcap"

  class Squat:
    def start(self, rec):
      pass

    def period(self, rec, period):
      if period.k == 3:
        os.mkfifo(path)

    def finish(self, rec):
      pass

  lg = McapLogger(path, robot=robot, force=True)
  sc = scenarios.load("tilt").with_changes(duration=0.5)
  try:
    sim.run(robot, LQRController(robot.params, Ts=TS), sc, observers=[lg, Squat()])
  finally:
    written = lg.close()
  assert stat.S_ISFIFO(os.lstat(path).st_mode)
  assert written == part_path(path) and part_path(path).exists()
  assert "a FIFO, not a regular file" in str(lg.write_error)
