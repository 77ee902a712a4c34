"""A damaged campaign folder: one line naming the file, never a traceback, and
nothing lost.

* a truncated ``episodes.parquet``: ``twsbr campaign report`` and ``replay``
  exit 2 naming it; a truncated part: ``report`` exits 2 naming it, and the
  next run sets it aside (renamed, kept) and runs its episodes again;
* ``twsbr campaign report`` on a folder it cannot write: one line naming the
  path;
* a bad ``--scheduler``: refused before the status line and before anything
  is written to the folder.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from twsbr_mj.campaign import dataset, replay
from twsbr_mj.campaign.factors import CampaignError

ROOT = Path(__file__).resolve().parents[2]


def _twsbr(*args, timeout=120):
  return subprocess.run(
    [sys.executable, "-m", "twsbr_mj.cli", *args],
    capture_output=True,
    text=True,
    timeout=timeout,
    env={**os.environ, "PYTHONPATH": str(ROOT)},
  )


def _one_line(r, *needles):
  lines = r.stderr.strip().splitlines()
  assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
  for n in needles:
    assert n in lines[0], lines[0]
  return lines[0]


def _folder(out: Path, spec, rows, *, flush_rows=10_000) -> None:
  dataset.open_folder(out, spec)
  w = dataset.RowWriter(out, spec, flush_rows=flush_rows)
  for i in range(0, len(rows), flush_rows):  # one part per flush_rows rows
    w.add(rows[i : i + flush_rows])
  w.flush()


def _truncate(path: Path, keep: float = 0.6) -> None:
  data = path.read_bytes()
  path.write_bytes(data[: int(len(data) * keep)])


def test_truncated_episodes_parquet_report_and_replay_name_it(tiny, tmp_path):
  path, spec, rows = tiny
  out = tmp_path / "c"
  _folder(out, spec, rows)
  dataset.finalise(out, spec)
  _truncate(out / "episodes.parquet")
  with pytest.raises(CampaignError, match="episodes.parquet"):
    dataset.read_rows(out)
  r = _twsbr("campaign", "report", str(out), "--no-figures")
  assert r.returncode == 2, r.stderr
  _one_line(r, str(out / "episodes.parquet"))
  r = _twsbr("campaign", "replay", str(out), "--episode", "0")
  assert r.returncode == 2, r.stderr
  _one_line(r, str(out / "episodes.parquet"))


def test_truncated_part_report_names_it(tiny, tmp_path):
  path, spec, rows = tiny
  out = tmp_path / "c"
  _folder(out, spec, rows[:4], flush_rows=2)
  damaged = dataset.part_files(out)[1]
  _truncate(damaged)
  r = _twsbr("campaign", "report", str(out), "--no-figures")
  assert r.returncode == 2, r.stderr
  _one_line(r, str(damaged))


def test_a_truncated_part_is_set_aside_on_resume(tiny, tmp_path):
  """No cluster: the resume's scan of the parts (what engine.run does first)."""
  path, spec, rows = tiny
  out = tmp_path / "c"
  _folder(out, spec, rows[:4], flush_rows=2)
  damaged = dataset.part_files(out)[1]  # episodes 2, 3
  _truncate(damaged)
  data = damaged.read_bytes()
  with dataset.FolderLock(out):
    notes = dataset.repair(out, spec)
  assert len(notes) == 1 and str(damaged) in notes[0] and "\n" not in notes[0], notes
  assert not damaged.exists()
  aside = [p for p in (out / "parts").iterdir() if p.read_bytes() == data]
  assert len(aside) == 1 and aside[0].name in notes[0]  # renamed, not deleted
  assert aside[0] not in dataset.part_files(out)
  assert dataset.done_mask(out, spec.n_episodes).tolist() == [True, True, False, False, False, False]


def _bad_utf8(part: Path) -> None:
  """Rewrite ``part`` plain (no compression, no dictionary), then put a byte
  that is no UTF-8 into one controller key: a string page damaged under an
  intact footer (found by fuzz_dataset: pyarrow reads it, to_pylist fails)."""
  import pyarrow.parquet as pq

  table = pq.read_table(part)
  pq.write_table(table, part, compression="none", use_dictionary=False, write_statistics=False)
  data = bytearray(part.read_bytes())
  at = data.index(b"lqr2")
  data[at + 1] = 0xC8
  part.write_bytes(bytes(data))


def test_a_part_with_a_string_that_is_no_utf8_is_damaged_and_set_aside(tiny, tmp_path):
  path, spec, rows = tiny
  out = tmp_path / "c"
  _folder(out, spec, rows[:4], flush_rows=2)
  damaged = dataset.part_files(out)[1]  # episodes 2, 3
  _bad_utf8(damaged)
  with pytest.raises(CampaignError, match="damaged") as e:
    dataset.read_rows(out)
  assert str(damaged) in str(e.value) and "\n" not in str(e.value)
  with dataset.FolderLock(out):
    notes = dataset.repair(out, spec)
  assert len(notes) == 1 and str(damaged) in notes[0], notes
  assert dataset.done_mask(out, spec.n_episodes).tolist() == [True, True, False, False, False, False]


def test_a_duplicate_part_with_a_string_that_is_no_utf8_is_set_aside_not_a_crash(tiny, tmp_path):
  """The fuzz case exactly: the damaged part repeats the intact part's episodes."""
  path, spec, rows = tiny
  out = tmp_path / "c"
  _folder(out, spec, rows[:2])
  (first,) = dataset.part_files(out)
  w = dataset.RowWriter(out, spec)
  w.add(rows[:2])
  w.flush()
  (second,) = set(dataset.part_files(out)) - {first}
  _bad_utf8(second)
  with dataset.FolderLock(out):
    notes = dataset.repair(out, spec)
  assert len(notes) == 1 and str(second) in notes[0], notes
  assert dataset.part_files(out) == [first]
  assert dataset.read_rows(out).num_rows == 2


@pytest.mark.cluster
@pytest.mark.slow
def test_resume_over_a_truncated_part_runs_its_episodes_again(tiny, tmp_path):
  path, spec, rows = tiny
  out = tmp_path / "c"
  _folder(out, spec, rows[:4], flush_rows=2)
  damaged = dataset.part_files(out)[1]
  _truncate(damaged)
  args = ("campaign", str(path), "--out", str(out), "--workers", "1", "--quiet", "--no-report")
  r = _twsbr(*args, timeout=300)
  assert r.returncode == 0, r.stderr
  notes = [line for line in r.stderr.splitlines() if str(damaged) in line]
  assert len(notes) == 1 and "set aside" in notes[0], r.stderr
  assert "Traceback" not in r.stderr
  got = dataset.read_rows(out).to_pylist()
  assert [g["episode"] for g in got] == list(range(spec.n_episodes))
  assert [d for a, b in zip(rows, got) for d in replay.compare(a, b)] == []
  assert len([p for p in (out / "parts").iterdir() if "damaged" in p.name]) == 1  # kept


def test_report_on_a_folder_it_cannot_write_names_the_path(tiny, tmp_path, cli_run, monkeypatch):
  path, spec, rows = tiny
  out = tmp_path / "c"
  _folder(out, spec, rows)
  dataset.finalise(out, spec)
  os.chmod(out, 0o555)
  if os.geteuid() == 0:  # root writes anywhere: make the folder refuse as a read-only one does
    real_mkdir = Path.mkdir

    def mkdir(self, *a, **k):
      if Path(self).resolve().parent == out.resolve():
        raise PermissionError(13, "Permission denied", str(self))
      return real_mkdir(self, *a, **k)

    monkeypatch.setattr(Path, "mkdir", mkdir)
  try:
    code, stdout, stderr = cli_run(["campaign", "report", str(out), "--no-figures"])
  finally:
    os.chmod(out, 0o755)
  assert code == 2, stderr
  lines = stderr.strip().splitlines()
  assert len(lines) == 1 and str(out / "report") in lines[0] and "Permission denied" in lines[0], stderr


@pytest.mark.slow
def test_a_bad_scheduler_is_refused_before_anything_is_written(tiny, tmp_path):
  path, spec, rows = tiny
  new = tmp_path / "new"
  r = _twsbr("campaign", str(path), "--out", str(new), "--scheduler", "tcp://127.0.0.1:1", "--quiet")
  assert r.returncode == 2, r.stderr
  _one_line(r, "--scheduler 'tcp://127.0.0.1:1'")
  assert not new.exists()
  old = tmp_path / "old"  # a partial campaign: left exactly as it was
  _folder(old, spec, rows[:2])
  before = sorted((p.relative_to(old), p.stat().st_mtime_ns) for p in old.rglob("*"))
  r = _twsbr("campaign", str(path), "--out", str(old), "--scheduler", "tcp://127.0.0.1:1", "--quiet")
  assert r.returncode == 2, r.stderr
  _one_line(r, "--scheduler")
  assert sorted((p.relative_to(old), p.stat().st_mtime_ns) for p in old.rglob("*")) == before


def test_a_folder_of_another_schema_version_is_refused_before_anything_is_written(tiny, tmp_path):
  """A folder written by a version whose rows have other columns: resuming
  would set every part aside as damaged; it is one line naming the version."""
  import json

  path, spec, rows = tiny
  out = tmp_path / "c"
  _folder(out, spec, rows[:2])
  record = json.loads((out / "campaign.json").read_text())
  record["schema_version"] = 1
  (out / "campaign.json").write_text(json.dumps(record))
  before = sorted(p.name for p in (out / "parts").iterdir())
  with pytest.raises(CampaignError, match="schema version 1") as e:
    dataset.check_folder(out, spec)
  assert "\n" not in str(e.value)
  assert sorted(p.name for p in (out / "parts").iterdir()) == before


def test_a_part_of_schema_version_2_reads_with_the_newer_columns_nan(tiny, tmp_path):
  """CHANGELOG: a reader of this package reads every format listed there. A part
  written before psi_est_bias existed (version 2) reads with it NaN; the same part
  claiming version 3 is damaged."""
  import math

  import pyarrow.parquet as pq

  path, spec, rows = tiny
  out = tmp_path / "c"
  _folder(out, spec, rows[:3])
  part = next((out / "parts").iterdir())
  table = pq.read_table(part)
  assert "psi_est_bias" in table.column_names
  old = table.drop_columns(["psi_est_bias"])
  meta = dict(old.schema.metadata)
  for version, ok in ((b"2", True), (b"3", False)):
    meta[b"twsbr.schema_version"] = version
    pq.write_table(old.replace_schema_metadata(meta), part)
    if ok:
      got = dataset.read_file(part, dataset.schema_for(spec))
      assert got.column_names == table.column_names
      assert all(math.isnan(v) for v in got.column("psi_est_bias").to_pylist())
      assert got.column("episode").to_pylist() == table.column("episode").to_pylist()
    else:
      with pytest.raises(dataset.DamagedFile, match="psi_est_bias"):
        dataset.read_file(part, dataset.schema_for(spec))
