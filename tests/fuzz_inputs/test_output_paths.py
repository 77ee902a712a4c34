"""The output paths of ``twsbr run --log`` and ``twsbr recover -o``: random
names (printable, very long, non-UTF-8 through surrogateescape, empty, ``.``),
with something or nothing already there (a regular file, a folder, a FIFO, a
character device, /dev/null, /dev/full, a link to /dev/null), with and
without ``--force`` (invariant: strategies.py, and the output layer's own):

* exit 0, or exit 2 with one line naming the option; never a traceback;
* what is not a regular file is never replaced (still the same kind of file
  afterwards, /dev/null and /dev/full still character devices);
* a regular file is replaced only with ``--force``, and then by a whole log;
* no temporary file is left in the folder.

/dev/null and /dev/full are never at risk: :func:`no_device_writes` makes any
attempt to create, rename or link a file under /dev fail the test instead.
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path

import pytest
from hypothesis import event, given
from hypothesis import strategies as st
from strategies import Expect, _settings, check, invoke

from twsbr_mj import cli

MAGIC = b"\x89MCAP0\r\n"
DEVICES = ("/dev/null", "/dev/full")  # what the guard of tests/conftest.py checks too


@pytest.fixture(scope="module")
def part(tmp_path_factory, short_scenario):
  """A complete log renamed to .part (what a killed run leaves, undamaged)."""
  path = tmp_path_factory.mktemp("part") / "run.mcap"
  assert cli.main(["run", "--scenario", str(short_scenario), "--log", str(path)]) == 0
  p = path.with_name(path.name + ".part")
  path.rename(p)
  return p


_NAME_CHARS = st.characters(blacklist_categories=("Cs",), blacklist_characters="/\x00")
NAMES = st.one_of(
  st.text(_NAME_CHARS, min_size=1, max_size=16).map(lambda s: s + ".mcap"),
  st.text(_NAME_CHARS, min_size=1, max_size=16),
  st.integers(230, 320).map(lambda n: "a" * n + ".mcap"),  # around NAME_MAX (255 bytes), .part too
  st.text(st.sampled_from("é€😀"), min_size=60, max_size=90),  # few characters, many bytes
  st.tuples(st.binary(max_size=8), st.sampled_from([b"\xff", b"\x80", b"\xc3(", b"\xed\xa0\x80"]))
  .map(lambda t: (t[0] + t[1]).replace(b"/", b"_").replace(b"\0", b"_"))
  .map(os.fsdecode),  # not UTF-8: the name as Python sees it (surrogateescape)
  st.sampled_from(["", ".", "..", " ", "x.mcap", "sub/x.mcap", "missing/dir/x.mcap"]),
)
THERE = st.sampled_from([None, "regular", "dir", "fifo", "chardev", "/dev/null", "/dev/full", "link"])


def _kind(path) -> int | None:
  try:
    return stat.S_IFMT(os.lstat(path).st_mode)
  except OSError:
    return None


def _make(folder: Path, name: str, there: str | None) -> str:
  """The target's text as given on the command line, and what is put there."""
  if there in DEVICES:
    return there
  if name == "":
    return ""
  target = os.path.join(folder, name)
  if there is None:
    return target
  with contextlib.suppress(OSError):  # a name the file system refuses: nothing can be there
    os.makedirs(os.path.dirname(target), exist_ok=True)
    if there == "regular":
      Path(target).write_bytes(b"precious")
    elif there == "dir":
      os.mkdir(target)
    elif there == "fifo":
      os.mkfifo(target)
    elif there == "chardev":
      os.mknod(target, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # a copy of /dev/null
    elif there == "link":
      os.symlink("/dev/null", target)
  return target


def _holds(res, target: str, before: int | None, force: bool, folder: Path) -> None:
  why = res.explain()
  if target and before is not None and before != stat.S_IFREG:
    assert _kind(target) == before, f"a {stat.filemode(before)} was replaced\n{why}"
    assert res.code == 2, why
  if target and before == stat.S_IFREG:
    data = Path(target).read_bytes()
    if not force:
      assert res.code == 2 and data == b"precious", f"a file was replaced without --force\n{why}"
    else:
      assert data in (b"precious",) or data.startswith(MAGIC), why
  if res.code == 0:
    assert target and _kind(target) == stat.S_IFREG and Path(target).read_bytes().startswith(MAGIC), why
  leftovers = [p for p in folder.rglob("*") if ".tmp" in p.name or p.name.endswith(".recovering")]
  assert not leftovers, f"temporary files left: {leftovers}\n{why}"
  for dev in DEVICES:
    assert stat.S_ISCHR(os.stat(dev).st_mode), why


@_settings(60)
@given(name=NAMES, there=THERE, force=st.booleans())
def test_run_log_any_path(
  capfd, workdir, short_scenario, tmp_path_factory, no_device_writes, name, there, force
):
  """``twsbr run --log PATH [--force]``."""
  folder = tmp_path_factory.mktemp("runlog")
  target = _make(folder, name, there)
  before = _kind(target) if target else None
  argv = ["run", "--scenario", str(short_scenario), "--log", target] + ["--force"] * force
  res = invoke(capfd, workdir, argv)
  event(f"there: {there}, exit {res.code}")
  in_the_way = before is not None and (before != stat.S_IFREG or not force)
  invalid = [[r"--log"]] if (not target or in_the_way) else []
  check(res, Expect(invalid=invalid, varied=[[r"--log"]], codes=(0, 2)), command="run")
  _holds(res, target, before, force, folder)
  if res.code == 0 and target:
    assert not os.path.exists(target + ".part"), res.explain()


@_settings(100)
@given(name=NAMES, there=THERE, force=st.booleans())
def test_recover_output_any_path(
  capfd, workdir, part, tmp_path_factory, no_device_writes, name, there, force
):
  """``twsbr recover P -o PATH [--force]``."""
  folder = tmp_path_factory.mktemp("recout")
  target = _make(folder, name, there)
  before = _kind(target) if target else None
  argv = ["recover", str(part), "-o", target] + ["--force"] * force
  res = invoke(capfd, workdir, argv)
  event(f"there: {there}, exit {res.code}")
  named = [[r"output", r"(?<![\w-])-o(?![\w])"]]
  invalid = named if (before is not None and (before != stat.S_IFREG or not force)) else []
  if not target:  # -o "": refused (not taken as ".")
    invalid = named
  check(res, Expect(invalid=invalid, varied=named, codes=(0, 2)), command="recover")
  if target:
    _holds(res, target, before, force, folder)
  assert part.exists(), res.explain()
