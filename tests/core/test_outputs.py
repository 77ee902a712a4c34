"""The output layer (:mod:`twsbr_mj.core.outputs`): regular files only,
parents checked, atomic replacement, every OSError as one line."""

from __future__ import annotations

import errno
import os
import stat

import pytest

from twsbr_mj.core import outputs
from twsbr_mj.core.errors import InputError, UsageError


def _one_line(e: pytest.ExceptionInfo, *needles: str) -> str:
  text = str(e.value)
  assert "\n" not in text
  for n in needles:
    assert n in text, text
  return text


@pytest.fixture
def things(tmp_path):
  fifo = tmp_path / "fifo"
  os.mkfifo(fifo)
  folder = tmp_path / "dir"
  folder.mkdir()
  link_dev = tmp_path / "to_null"
  link_dev.symlink_to("/dev/null")
  broken = tmp_path / "broken"
  broken.symlink_to(tmp_path / "nowhere")
  return {
    "fifo": (fifo, "a FIFO"),
    "dir": (folder, "a folder"),
    "/dev/null": ("/dev/null", "a character device"),
    "/dev/full": ("/dev/full", "a character device"),
    "link to /dev/null": (link_dev, "a character device"),
    "broken link": (broken, "a broken symbolic link"),
  }


@pytest.mark.parametrize("force", [False, True])
@pytest.mark.parametrize(
  "name", ["fifo", "dir", "/dev/null", "/dev/full", "link to /dev/null", "broken link"]
)
def test_what_is_not_a_regular_file_is_refused_force_or_not(things, name, force):
  path, kind = things[name]
  before = os.lstat(path).st_mode
  with pytest.raises(UsageError) as e:
    outputs.check_file("--log", path, force=force)
  _one_line(e, "--log", repr(str(path)), kind, "not a regular file")
  assert os.lstat(path).st_mode == before


def test_a_regular_file_needs_force(tmp_path):
  f = tmp_path / "x.mcap"
  f.write_text("keep")
  with pytest.raises(UsageError) as e:
    outputs.check_file("--log", f)
  _one_line(e, "--log", "exists", "--force")
  assert outputs.check_file("--log", f, force=True) == f
  assert f.read_text() == "keep"  # checking creates and changes nothing


def test_names_and_parents(tmp_path):
  with pytest.raises(UsageError, match="--log must be a file name, got ''"):
    outputs.check_file("--log", "")
  with pytest.raises(UsageError, match="must be a file name"):
    outputs.check_file("--log", None)
  with pytest.raises(UsageError, match="is a folder, not a file name"):
    outputs.check_file("--log", str(tmp_path) + "/")
  with pytest.raises(UsageError) as e:
    outputs.check_file("--log", tmp_path / ("a" * 300))
  _one_line(e, "--log", os.strerror(errno.ENAMETOOLONG))
  with pytest.raises(UsageError, match="File name too long"):  # fits, but not with a suffix
    outputs.check_file("-o", tmp_path / ("b" * 253), reserve=5)
  (tmp_path / "f").write_text("")
  with pytest.raises(UsageError) as e:
    outputs.check_file("--log", tmp_path / "f" / "g" / "x.mcap")
  _one_line(e, "--log", "not a folder")
  # a folder to be created is fine; nothing is created by the check
  assert outputs.check_file("--log", tmp_path / "new" / "x.mcap") == tmp_path / "new" / "x.mcap"
  assert not (tmp_path / "new").exists()

  # the class of the error is the caller's
  class Mine(InputError):
    pass

  with pytest.raises(Mine):
    outputs.check_file("x", "", error=Mine)


def test_a_non_utf8_name_is_written_and_quoted(tmp_path):
  name = os.fsdecode(b"caf\xff.json")
  with outputs.writing("--out", tmp_path / name) as f:
    f.write("{}")
  assert (tmp_path / name).read_text() == "{}"
  with pytest.raises(UsageError) as e:
    outputs.check_file("--out", tmp_path / name)
  assert "\\udcff" in str(e.value)


def test_replacing_is_atomic_and_leaves_nothing_behind(tmp_path):
  f = tmp_path / "paper.json"
  f.write_text("old")
  with pytest.raises(RuntimeError):
    with outputs.writing("--out", f, force=True) as out:
      out.write("half")
      raise RuntimeError("boom")
  assert f.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["paper.json"]
  with outputs.writing("--out", f, force=True) as out:
    out.write("new")
  assert f.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["paper.json"]
  assert stat.S_IMODE(os.stat(f).st_mode) == 0o666 & ~_umask()


def _umask() -> int:
  old = os.umask(0)
  os.umask(old)
  return old


def test_an_oserror_while_writing_is_one_line_naming_the_file(tmp_path):
  f = tmp_path / "x.json"
  with pytest.raises(UsageError) as e:
    with outputs.replacing("--out", f) as tmp:
      raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))
  _one_line(e, "--out", repr(str(f)), "No space left on device")
  assert list(tmp_path.iterdir()) == []


def test_writing_to_dev_full_like_failure_is_one_line(tmp_path, monkeypatch):
  """A write that fails as on /dev/full (ENOSPC at close)."""
  f = tmp_path / "x.json"
  with pytest.raises(UsageError) as e:
    with outputs.writing("--out", f) as out:
      real = out.write

      def full(data):
        real(data)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

      out.write = full
      out.write("{}")
  _one_line(e, "No space left on device")
  assert list(tmp_path.iterdir()) == []


def test_put_in_place_checks_the_target_again(tmp_path):
  src = tmp_path / "src"
  src.write_text("new")
  dst = tmp_path / "dst"
  os.mkfifo(dst)  # appeared after the first check
  with pytest.raises(UsageError, match="a FIFO, not a regular file"):
    outputs.put_in_place("-o", src, dst, force=True)
  assert stat.S_ISFIFO(os.lstat(dst).st_mode) and src.read_text() == "new"
  os.unlink(dst)
  dst.write_text("appeared")
  with pytest.raises(UsageError, match="appeared meanwhile"):
    outputs.put_in_place("-o", src, dst, force=False)
  assert dst.read_text() == "appeared" and src.exists()
  os.unlink(dst)
  assert outputs.put_in_place("-o", src, dst, force=False) == dst
  assert dst.read_text() == "new" and not src.exists()


def test_folder_validators_turn_every_oserror_into_one_line(tmp_path):
  long = str(tmp_path / ("d" * 300))
  with pytest.raises(UsageError) as e:
    outputs.folder_option("--out", long)
  _one_line(e, "--out", "File name too long")
  with pytest.raises(UsageError) as e:
    outputs.output_dir("--out", long)
  _one_line(e, "--out", "File name too long")
  with pytest.raises(UsageError) as e:
    outputs.output_dir("--out", "/proc/twsbr_out")
  _one_line(e, "--out", "/proc/twsbr_out")
  assert outputs.output_dir("--out", tmp_path / "a" / "b") == tmp_path / "a" / "b"
