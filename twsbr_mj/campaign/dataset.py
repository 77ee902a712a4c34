"""A campaign's output folder: its spec, its rows in Parquet, and resume.

Layout of ``DIR``::

  campaign.json        the spec's identity and digest (a changed spec is refused)
  parts/part-*.parquet rows written while the campaign runs, each file atomic
  episodes.parquet     every row, one file (arrival order), once the campaign is complete
  report/              twsbr campaign report

The driver writes rows in parts as results arrive (:class:`RowWriter`); each
part is written to a temporary name and renamed, so a part either exists
whole or not at all, whenever the driver is killed. On a rerun the episodes
already in a part are not run again (:func:`done_mask`). When every episode
has a row the parts are merged into ``episodes.parquet`` and removed; a
folder holding ``episodes.parquet`` is complete (parts left by a kill during
the removal are ignored and removed).

Read the rows without twsbr: ``pyarrow.parquet.read_table("DIR/episodes.parquet")``,
``pandas.read_parquet(...)``, ``polars.read_parquet(...)`` or DuckDB
``SELECT * FROM 'DIR/episodes.parquet'``; while a campaign runs, the same
readers take ``DIR/parts/*.parquet``.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from twsbr_mj.campaign.factors import CampaignError
from twsbr_mj.campaign.schema import SCHEMA_VERSION, arrow_schema
from twsbr_mj.campaign.spec import CampaignSpec, difference

SPEC_FILE = "campaign.json"
PARTS = "parts"
EPISODES = "episodes.parquet"


def schema_for(spec: CampaignSpec):
  """The Arrow schema of ``spec``'s rows, with the spec in its metadata."""
  names = list(spec.factors) + [n for n in spec.sweep if n not in spec.factors]
  meta = {
    b"twsbr.schema_version": str(SCHEMA_VERSION).encode(),
    b"twsbr.campaign": json.dumps(spec.identity(), sort_keys=True).encode(),
    b"twsbr.digest": spec.digest().encode(),
    b"twsbr.factors": json.dumps(names).encode(),
  }
  return arrow_schema(names, metadata=meta)


def open_folder(out: Path, spec: CampaignSpec) -> dict[str, Any]:
  """Create ``out`` for ``spec``, or check that it holds the same spec.

  Refuses (CampaignError) a folder made for another spec, naming the first
  difference, and a path that is a file or a folder that is not a campaign.
  Returns the folder's record (identity, digest).
  """
  out = Path(out)
  if out.exists() and not out.is_dir():
    raise CampaignError(f"--out {str(out)!r} is a file, not a folder")
  record = {
    "format": "twsbr-campaign",
    "schema_version": SCHEMA_VERSION,
    "digest": spec.digest(),
    "episodes": spec.n_episodes,
    "identity": spec.identity(),
  }
  path = out / SPEC_FILE
  if path.exists():
    try:
      old = json.loads(path.read_text())
    except (OSError, ValueError) as e:
      raise CampaignError(
        f"--out {str(out)!r}: {SPEC_FILE} is unreadable ({e}); remove the folder or choose another"
      ) from None
    if old.get("digest") != record["digest"]:
      diff = difference(old.get("identity", {}), record["identity"]) or "the spec differs"
      raise CampaignError(
        f"--out {str(out)!r} holds another campaign: {diff}; rerun the same "
        f"spec to resume, or choose another --out"
      )
    return old
  if out.exists() and any(out.iterdir()):
    raise CampaignError(
      f"--out {str(out)!r} is a folder that holds no campaign ({SPEC_FILE} "
      f"missing) and is not empty; choose another"
    )
  (out / PARTS).mkdir(parents=True, exist_ok=True)
  tmp = path.with_suffix(".json.tmp")
  tmp.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
  os.replace(tmp, path)
  return record


def read_record(out: Path) -> dict[str, Any]:
  """The ``campaign.json`` record of an output folder (CampaignError if none)."""
  path = Path(out) / SPEC_FILE
  try:
    return json.loads(path.read_text())
  except FileNotFoundError:
    raise CampaignError(f"{str(out)!r} is no campaign folder ({SPEC_FILE} missing)") from None
  except (OSError, ValueError) as e:
    raise CampaignError(f"{str(path)!r} is unreadable: {e}") from None


def part_files(out: Path) -> list[Path]:
  return sorted((Path(out) / PARTS).glob("part-*.parquet"))


def is_complete(out: Path) -> bool:
  return (Path(out) / EPISODES).exists()


def done_mask(out: Path, n_episodes: int):
  """A bool array (n_episodes,): True for the episodes that have a row."""
  import numpy as np
  import pyarrow.parquet as pq

  mask = np.zeros(n_episodes, dtype=bool)
  files = [Path(out) / EPISODES] if is_complete(out) else part_files(out)
  for f in files:
    ep = pq.read_table(f, columns=["episode"]).column("episode").to_numpy()
    mask[ep[(ep >= 0) & (ep < n_episodes)]] = True
  return mask


def clean_temporaries(out: Path) -> None:
  """Remove the temporary files a killed driver left (never a whole part)."""
  for f in (Path(out) / PARTS).glob(".tmp-*"):
    f.unlink(missing_ok=True)
  (Path(out) / (EPISODES + ".tmp")).unlink(missing_ok=True)


class RowWriter:
  """Buffers rows and writes them as atomic Parquet parts.

  A part is written when ``flush_rows`` rows are buffered or ``flush_seconds``
  have passed since the last part (at the next :meth:`add`), and by
  :meth:`flush`. Memory: at most ``flush_rows`` rows plus one bit per episode.
  """

  def __init__(self, out: Path, spec: CampaignSpec, *, flush_rows: int = 1024, flush_seconds: float = 5.0):
    import numpy as np

    self.out = Path(out)
    self.schema = schema_for(spec)
    self.flush_rows = int(flush_rows)
    self.flush_seconds = float(flush_seconds)
    self.written = np.zeros(spec.n_episodes, dtype=bool)
    self._rows: list[dict] = []
    self._last = time.monotonic()
    self.parts = 0

  def mark_done(self, mask) -> None:
    self.written |= mask

  def add(self, rows: Sequence[dict]) -> list[dict]:
    """Buffer ``rows`` not written yet; returns the rows taken (a row of an
    episode already written or buffered is dropped: never a duplicate)."""
    taken = []
    for r in rows:
      k = int(r["episode"])
      if not self.written[k]:
        self.written[k] = True
        self._rows.append(r)
        taken.append(r)
    if len(self._rows) >= self.flush_rows or (
      self._rows and time.monotonic() - self._last >= self.flush_seconds
    ):
      self.flush()
    return taken

  def flush(self) -> Path | None:
    """Write the buffered rows as one part (atomic); None if there were none."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    self._last = time.monotonic()
    if not self._rows:
      return None
    rows, self._rows = self._rows, []
    rows.sort(key=lambda r: r["episode"])
    table = pa.Table.from_pylist(rows, schema=self.schema)
    name = f"part-{rows[0]['episode']:09d}-{uuid.uuid4().hex[:8]}.parquet"
    parts = self.out / PARTS
    tmp = parts / f".tmp-{name}"
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, parts / name)
    self.parts += 1
    return parts / name


def finalise(out: Path, spec: CampaignSpec) -> Path:
  """Merge the parts into ``episodes.parquet`` once every episode has
  exactly one row, then remove the parts.

  Streamed: one part in memory at a time (the rows keep their arrival
  order; sort by ``episode`` if you need index order, as :func:`read_rows`
  does). Checked first from the parts' ``episode`` columns and row counts:
  every episode present, none twice.
  """
  import pyarrow.parquet as pq

  out = Path(out)
  final = out / EPISODES
  if not final.exists():
    files = part_files(out)
    mask = done_mask(out, spec.n_episodes)
    rows = sum(pq.ParquetFile(f).metadata.num_rows for f in files)
    if rows != spec.n_episodes or not mask.all():
      raise CampaignError(
        f"{str(out)!r}: the parts hold {rows} rows for {int(mask.sum())} of "
        f"{spec.n_episodes} episodes; cannot finalise"
      )
    schema = schema_for(spec)
    tmp = out / (EPISODES + ".tmp")
    with pq.ParquetWriter(tmp, schema, compression="zstd") as writer:
      for f in files:
        writer.write_table(pq.read_table(f, schema=schema))
    os.replace(tmp, final)
  for f in part_files(out):
    f.unlink(missing_ok=True)
  return final


def read_rows(out: Path, columns: Sequence[str] | None = None):
  """Every row of the folder (complete or not) as a pyarrow Table, sorted by episode."""
  import pyarrow.parquet as pq

  out = Path(out)
  if is_complete(out):
    table = pq.read_table(out / EPISODES, columns=columns)
    return table.sort_by("episode") if "episode" in table.column_names else table
  files = part_files(out)
  if not files:
    raise CampaignError(f"{str(out)!r} holds no rows yet")
  table = pq.ParquetDataset(files).read(columns=columns)
  return table.sort_by("episode") if "episode" in table.column_names else table
