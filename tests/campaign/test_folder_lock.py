"""Two runs into one folder: the folder lock, and the repair of a folder two
runs already wrote into (no cluster: every test here runs no episode on Dask).

* a second ``twsbr campaign ... --out D`` while a run holds D's lock is refused
  at once, in one line naming the holder's pid and host; the lock dies with
  its process;
* a folder whose parts hold an episode twice (two runs at once, before the
  lock) is repaired by the next run when the copies agree in every
  deterministic column, and refused naming the parts to remove when they do
  not; ``twsbr campaign report`` on it names the problem (exit 2).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from twsbr_mj.campaign import dataset, replay
from twsbr_mj.campaign.factors import CampaignError

ROOT = Path(__file__).resolve().parents[2]
HOLDER = """
import sys, time
from twsbr_mj.campaign.dataset import FolderLock
lock = FolderLock(sys.argv[1])
lock.acquire()
print("locked", flush=True)
time.sleep(120)
"""


def _env():
  return {**os.environ, "PYTHONPATH": str(ROOT)}


def _twsbr(*args, timeout=120):
  return subprocess.run(
    [sys.executable, "-m", "twsbr_mj.cli", *args],
    capture_output=True,
    text=True,
    timeout=timeout,
    env=_env(),
  )


def _again(rows, **changes):
  """The same rows as a second run gives them: other wall times and worker."""
  return [dict(r, wall_s=r["wall_s"] + 1.0, worker="other:1", **changes) for r in rows]


def _stuck_folder(out: Path, spec, rows, second_rows) -> None:
  """What two runs at once left: each wrote every episode, in its own parts."""
  dataset.open_folder(out, spec)
  first = dataset.RowWriter(out, spec, flush_rows=4)
  first.add(rows[:4])  # a part of episodes 0-3
  first.add(rows[4:])
  first.flush()
  second = dataset.RowWriter(out, spec, flush_rows=10_000)
  second.add(second_rows)
  second.flush()


def _holder(out: Path):
  proc = subprocess.Popen(
    [sys.executable, "-c", HOLDER, str(out)], stdout=subprocess.PIPE, text=True, env=_env()
  )
  assert proc.stdout is not None
  assert proc.stdout.readline().strip() == "locked"
  return proc


def test_a_second_run_is_refused_at_once_naming_the_holder(tiny, tmp_path):
  path, spec, rows = tiny
  out = tmp_path / "c"
  holder = _holder(out)
  try:
    t0 = time.monotonic()
    r = _twsbr("campaign", str(path), "--out", str(out), "--quiet", "--no-report", timeout=60)
    took = time.monotonic() - t0
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"pid {holder.pid}" in lines[0] and socket.gethostname() in lines[0], lines[0]
    assert took < 20, took  # refused before any cluster starts
    assert not (out / "campaign.json").exists() and not (out / "parts").exists()
    # the library refuses it too
    with pytest.raises(CampaignError, match=f"pid {holder.pid}"):
      dataset.FolderLock(out).acquire()
  finally:
    holder.kill()
    holder.wait()
  # the lock died with its process: the next run takes it and names itself
  with dataset.FolderLock(out) as lock:
    assert json.loads(lock.path.read_text())["pid"] == os.getpid()


def test_identical_duplicates_are_dropped_by_the_next_run(tiny, tmp_path):
  path, spec, rows = tiny
  out = tmp_path / "c"
  _stuck_folder(out, spec, rows, _again(rows))
  with pytest.raises(CampaignError, match="cannot finalise"):
    dataset.finalise(out, spec)  # the stuck state of the issue
  rep = _twsbr("campaign", "report", str(out), "--no-figures")
  assert rep.returncode == 2, rep.stdout + rep.stderr
  assert len(rep.stderr.strip().splitlines()) == 1 and "Traceback" not in rep.stderr, rep.stderr
  assert "twice" in rep.stderr and f"{2 * len(rows)} rows" in rep.stderr, rep.stderr
  assert not (out / "report").exists()
  r = _twsbr("campaign", str(path), "--out", str(out), "--quiet", "--no-report")
  assert r.returncode == 0, r.stderr
  assert f"dropped {len(rows)} duplicate rows" in r.stderr, r.stderr
  got = dataset.read_rows(out).to_pylist()
  assert [g["episode"] for g in got] == list(range(spec.n_episodes))
  assert [d for a, b in zip(rows, got) for d in replay.compare(a, b)] == []
  assert dataset.part_files(out) == []


@pytest.mark.slow
def test_differing_duplicates_are_refused_naming_the_parts_to_remove(tiny, tmp_path):
  path, spec, rows = tiny
  out = tmp_path / "c"
  second = _again(rows)
  second[2] = dict(second[2], max_abs_psi=second[2]["max_abs_psi"] + 1e-9)
  _stuck_folder(out, spec, rows, second)
  before = sorted(p.name for p in dataset.part_files(out))
  r = _twsbr("campaign", str(path), "--out", str(out), "--quiet", "--no-report")
  assert r.returncode == 2, r.stderr
  line = r.stderr.strip()
  assert len(line.splitlines()) == 1 and "Traceback" not in line, line
  assert "episode 2" in line and "max_abs_psi" in line, line
  later = [p for p in before if p.startswith("part-000000000-")]
  named = [p for p in before if p in line]
  assert len(named) == 1 and named[0] in later, line  # the part that holds the second copy
  assert sorted(p.name for p in dataset.part_files(out)) == before  # nothing lost
  # following the remedy completes the campaign (the first run's parts hold every episode)
  (out / "parts" / named[0]).unlink()
  r = _twsbr("campaign", str(path), "--out", str(out), "--quiet", "--no-report")
  assert r.returncode == 0, r.stderr
  got = dataset.read_rows(out).to_pylist()
  assert [g["episode"] for g in got] == list(range(spec.n_episodes))
