"""A campaign's output folder: its spec, its rows in Parquet, and resume.

Layout of ``DIR``::

  campaign.json        the spec's identity and digest (a changed spec is refused)
  campaign.lock        flock'ed by the run that writes the folder (its pid and host inside)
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

One run at a time: a run holds an exclusive ``flock`` on ``campaign.lock``
for as long as it runs (:class:`FolderLock`; the lock dies with the process)
and a second run is refused naming the holder. Before it runs anything a
run repairs the folder (:func:`repair`): a part that cannot be read is set
aside (renamed ``damaged-*``, never deleted) and its episodes run again; a
row repeated by two runs that wrote at once (before the lock) is dropped when
it equals the other copy in every deterministic column, and refused naming
the parts to remove when it does not. The readers (:func:`read_rows`) name a
damaged file in one line (:class:`CampaignError`).
"""

from __future__ import annotations

import datetime
import errno
import fcntl
import json
import math
import os
import socket
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from twsbr_mj.campaign.factors import CampaignError
from twsbr_mj.campaign.schema import ADDED_IN_VERSION, DETERMINISTIC, FIELDS, SCHEMA_VERSION, arrow_schema
from twsbr_mj.campaign.spec import CampaignSpec, difference

SPEC_FILE = "campaign.json"
LOCK_FILE = "campaign.lock"
PARTS = "parts"
EPISODES = "episodes.parquet"
DAMAGED_PREFIX = "damaged-"  # a part set aside by repair(): not read, never deleted


def schema_for(spec: CampaignSpec):
  """The Arrow schema of ``spec``'s rows, with the spec in its metadata."""
  names = list(spec.factors) + [n for n in spec.sweep if n not in spec.factors]
  return _schema(names, spec.identity(), spec.digest())


def _schema(names: list[str], identity: dict[str, Any], digest: str):
  meta = {
    b"twsbr.schema_version": str(SCHEMA_VERSION).encode(),
    b"twsbr.campaign": json.dumps(identity, sort_keys=True).encode(),
    b"twsbr.digest": digest.encode(),
    b"twsbr.factors": json.dumps(names).encode(),
  }
  return arrow_schema(names, metadata=meta)


def _record_for(spec: CampaignSpec) -> dict[str, Any]:
  return {
    "format": "twsbr-campaign",
    "schema_version": SCHEMA_VERSION,
    "digest": spec.digest(),
    "episodes": spec.n_episodes,
    "identity": spec.identity(),
  }


def check_folder(out: Path, spec: CampaignSpec, *, held: bool = True) -> dict[str, Any] | None:
  """Check, writing nothing, that ``out`` may take a run of ``spec``.

  Refuses (CampaignError) a path that is a file, a folder made for another
  spec (naming the first difference), a folder that is not a campaign and
  is not empty, and (``held``) a folder a run holds (naming its pid and
  host). Returns the folder's record, or None for a folder to be made.
  """
  out = Path(out)
  if out.exists() and not out.is_dir():
    raise CampaignError(f"--out {str(out)!r} is a file, not a folder")
  who = holder(out) if held else None
  if who is not None:
    raise _in_use(out, who)
  record = _record_for(spec)
  path = out / SPEC_FILE
  if path.exists():
    try:
      old = json.loads(path.read_text())
      if not isinstance(old, dict):
        raise ValueError("not a JSON object")
    except (OSError, ValueError) as e:
      raise CampaignError(
        f"--out {str(out)!r}: {SPEC_FILE} is unreadable ({e}); remove the folder or choose another"
      ) from None
    if old.get("schema_version") != SCHEMA_VERSION:
      raise CampaignError(
        f"--out {str(out)!r} holds rows of schema version {old.get('schema_version')!r}, this version "
        f"writes {SCHEMA_VERSION} (other columns: docs/campaigns.md); choose another --out, or move it away"
      )
    if old.get("digest") != record["digest"]:
      diff = difference(old.get("identity", {}), record["identity"]) or "the spec differs"
      raise CampaignError(
        f"--out {str(out)!r} holds another campaign: {diff}; rerun the same "
        f"spec to resume, or choose another --out"
      )
    return old
  if out.exists() and any(p.name != LOCK_FILE for p in out.iterdir()):
    raise CampaignError(
      f"--out {str(out)!r} is a folder that holds no campaign ({SPEC_FILE} "
      f"missing) and is not empty; choose another"
    )
  return None


def open_folder(out: Path, spec: CampaignSpec) -> dict[str, Any]:
  """Create ``out`` for ``spec``, or check that it holds the same spec.

  Refuses (CampaignError) what :func:`check_folder` refuses (but for the
  lock: the caller holds it, or knows no run does). Returns the folder's
  record (identity, digest).
  """
  out = Path(out)
  old = check_folder(out, spec, held=False)
  if old is not None:
    return old
  record = _record_for(spec)
  path = out / SPEC_FILE
  (out / PARTS).mkdir(parents=True, exist_ok=True)
  tmp = path.with_suffix(".json.tmp")
  tmp.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
  os.replace(tmp, path)
  return record


# --- one run at a time ----------------------------------------------------------------


def _in_use(out: Path, held: str) -> CampaignError:
  return CampaignError(
    f"--out {str(out)!r} is being written by another run ({held}): wait for it to end or stop "
    f"it; one folder takes one run at a time"
  )


def _describe_holder(text: str) -> str:
  try:
    info = json.loads(text)
    return f"pid {int(info['pid'])} on host {info['host']}, since {info['since']}"
  except (ValueError, TypeError, KeyError):
    return "pid unknown: it has not written it yet"


def holder(out: Path) -> str | None:
  """'pid P on host H, since T' of the run holding ``out``'s lock, or None
  if none does (writes nothing)."""
  path = Path(out) / LOCK_FILE
  try:
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
  except OSError:
    return None  # no lock file, or none we can open: FolderLock says why when it is taken
  try:
    fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # as twsbr_mj.log.lifecycle.is_locked
    return None  # closing drops our shared lock
  except OSError as e:
    if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
      return None
    return _describe_holder(os.pread(fd, 4096, 0).decode("utf-8", "replace"))
  finally:
    os.close(fd)


class FolderLock:
  """An exclusive ``flock`` on ``DIR/campaign.lock``, held for a whole run.

  As :class:`twsbr_mj.log.lifecycle.PartFile` locks a log's ``.part``: the
  lock dies with the process (a killed run leaves a folder the next run
  takes); the holder writes its pid and host into the file, and a second
  run is refused naming them. The file stays (emptied on release): removing
  it would let two runs lock two different files.
  """

  def __init__(self, out: str | os.PathLike):
    self.out = Path(out)
    self.path = self.out / LOCK_FILE
    self._fd: int | None = None

  def acquire(self) -> FolderLock:
    """Take the lock (creating the folder); CampaignError if another run holds it."""
    try:
      self.out.mkdir(parents=True, exist_ok=True)
      fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
      raise CampaignError(f"--out {str(self.out)!r}: cannot write there: {e.strerror or e}") from None
    try:
      fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
      try:
        text = os.pread(fd, 4096, 0).decode("utf-8", "replace")
      finally:
        os.close(fd)
      if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
        raise _in_use(self.out, _describe_holder(text)) from None
      raise CampaignError(f"--out {str(self.out)!r}: cannot lock {LOCK_FILE}: {e.strerror or e}") from None
    since = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    info = {"pid": os.getpid(), "host": socket.gethostname(), "since": since}
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    self._fd = fd
    return self

  def release(self) -> None:
    """Drop the lock (and empty the file). Safe to call twice."""
    fd, self._fd = self._fd, None
    if fd is not None:
      try:
        os.ftruncate(fd, 0)
      except OSError:
        pass
      os.close(fd)

  def __enter__(self) -> FolderLock:
    return self.acquire()

  def __exit__(self, *exc) -> None:
    self.release()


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


# --- reading, checked ---------------------------------------------------------------


class DamagedFile(CampaignError):
  """A Parquet file of the folder that cannot be read as this campaign's rows
  (truncated, corrupt, another schema); ``path`` and ``reason`` name it."""

  def __init__(self, path: Path, reason: str, remedy: str):
    super().__init__(f"{str(path)!r} is damaged ({reason}); {remedy}")
    self.path, self.reason = Path(path), reason


def _why(e: BaseException) -> str:
  text = " ".join(str(e).split()) or type(e).__name__
  return text if len(text) <= 160 else text[:157] + "..."


def _read_errors() -> tuple[type[BaseException], ...]:
  import pyarrow as pa

  # what pyarrow raises for bytes that are no Parquet file of ours (ArrowInvalid
  # is a ValueError, ArrowIOError an OSError, ArrowNotImplementedError for an
  # unknown encoding, ArrowTypeError, ArrowIndexError, ArrowKeyError, ...)
  return (
    pa.ArrowException,
    OSError,
    ValueError,
    TypeError,
    KeyError,
    IndexError,
    NotImplementedError,
    MemoryError,
  )


def _same_type(have, want) -> bool:
  import pyarrow as pa

  if pa.types.is_string(want):
    return pa.types.is_string(have) or pa.types.is_large_string(have)
  return have.equals(want)


def read_file(
  path: Path,
  schema,
  columns: Sequence[str] | None = None,
  *,
  n_episodes: int | None = None,
  remedy: str = "",
):
  """One Parquet file of a campaign folder as a pyarrow Table of ``schema``'s
  ``columns`` (default all), checked: every column there with its type, no
  null where the schema has none, every episode in 0..n_episodes-1.
  :class:`DamagedFile` (one line naming the file and ``remedy``) otherwise."""
  import pyarrow as pa
  import pyarrow.parquet as pq

  path = Path(path)
  names = list(schema.names if columns is None else columns)
  target = pa.schema([schema.field(n) for n in names], metadata=schema.metadata)
  try:
    with pq.ParquetFile(path) as pf:
      have = pf.schema_arrow
      older = _columns_newer_than(have, target)  # NaN in a file of an older schema version
      for f in target:
        i = have.get_field_index(f.name)
        if i < 0 and f.name in older:
          continue
        if i < 0:
          raise DamagedFile(path, f"no column {f.name!r}: not a part of this campaign", remedy)
        if not _same_type(have.field(i).type, f.type):
          why = f"column {f.name!r} is {have.field(i).type}, not {f.type}: not a part of this campaign"
          raise DamagedFile(path, why, remedy)
      table = pf.read(columns=[n for n in names if have.get_field_index(n) >= 0 or n not in older])
    for n in older:
      if have.get_field_index(n) < 0:
        table = table.add_column(names.index(n), n, pa.array([math.nan] * table.num_rows, pa.float64()))
    table.validate(full=True)  # bytes under an intact footer: a string that is no UTF-8, offsets out of range
    if table.num_columns != len(names) or table.column_names != names:
      raise DamagedFile(path, "its columns do not match its schema", remedy)
    for f in target:
      if not f.nullable and table.column(f.name).null_count:
        raise DamagedFile(path, f"column {f.name!r} holds nulls", remedy)
    table = table.cast(target)
    if "episode" in names and n_episodes is not None and table.num_rows:
      ep = table.column("episode").to_numpy()
      bad = ep[(ep < 0) | (ep >= n_episodes)]
      if bad.size:
        raise DamagedFile(path, f"episode {int(bad[0])} is not in 0..{n_episodes - 1}", remedy)
    return table
  except CampaignError:
    raise
  except _read_errors() as e:
    raise DamagedFile(path, _why(e), remedy) from None


def _columns_newer_than(have, target) -> set[str]:
  """The float columns of ``target`` added after the schema version ``have``'s
  metadata records (:data:`~.schema.ADDED_IN_VERSION`)."""
  meta = have.metadata or {}
  try:
    version = int(meta.get(b"twsbr.schema_version", b"").decode())
  except (ValueError, UnicodeDecodeError):
    return set()
  return {f.name for f in target if ADDED_IN_VERSION.get(f.name, 0) > version and str(f.type) == "double"}


def campaign_schema(out: Path, record: dict[str, Any] | None = None):
  """(the Arrow schema of the rows, the number of episodes) of the campaign in
  ``out``, from its campaign.json (no spec is built: cheap)."""
  record = read_record(out) if record is None else record
  try:
    identity, n = record["identity"], int(record["episodes"])
    factors = list(identity["factors"])
    names = factors + [k for k in identity.get("sweep", {}) if k not in factors]
    if not all(isinstance(k, str) for k in names):
      raise TypeError("a factor name is no string")
    return _schema(names, identity, str(record["digest"])), n
  except (KeyError, TypeError, ValueError, AttributeError) as e:
    raise CampaignError(f"{str(Path(out) / SPEC_FILE)!r} holds no valid campaign ({_why(e)})") from None


REMEDY_PART = "rerun the campaign: it sets the part aside and runs its episodes again"
REMEDY_EPISODES = "move it away and rerun the campaign: every episode runs again"


def read_rows(out: Path, columns: Sequence[str] | None = None):
  """Every row of the folder (complete or not) as a pyarrow Table, sorted by episode.

  Checked: a file that cannot be read as the campaign's rows, or an episode
  with two rows (two runs wrote at once; the next run repairs it), is a
  CampaignError of one line naming it.
  """
  import numpy as np
  import pyarrow as pa

  out = Path(out)
  schema, n = campaign_schema(out)
  if is_complete(out):
    files, remedy = [out / EPISODES], REMEDY_EPISODES
  else:
    files, remedy = part_files(out), REMEDY_PART
  if not files:
    raise CampaignError(f"{str(out)!r} holds no rows yet")
  table = pa.concat_tables([read_file(f, schema, columns, n_episodes=n, remedy=remedy) for f in files])
  if "episode" not in table.column_names:
    return table
  ep = table.column("episode").to_numpy()
  distinct, counts = np.unique(ep, return_counts=True)
  if (counts > 1).any():
    where = f"{str(files[0])!r} holds" if is_complete(out) else f"{str(out)!r}: the parts hold"
    cure = f"it is damaged: {REMEDY_EPISODES}" if is_complete(out) else "rerun the campaign to repair it"
    raise CampaignError(
      f"{where} {table.num_rows} rows for {distinct.size} of {n} episodes ({int((counts > 1).sum())} "
      f"episodes twice or more: two runs wrote into the folder at once); {cure}"
    )
  return table.sort_by("episode")


# --- repair before a run ----------------------------------------------------------------


def _set_aside(path: Path) -> Path:
  new = path.with_name(DAMAGED_PREFIX + path.name)
  n = 1
  while new.exists():
    n += 1
    new = path.with_name(f"{DAMAGED_PREFIX}{n}-{path.name}")
  os.rename(path, new)
  return new


def _same(a, b) -> bool:
  if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
    return True
  return a == b and type(a) is type(b)


def repair(out: Path, spec: CampaignSpec) -> list[str]:
  """Make the parts of ``out`` fit to resume from; returns one-line notes of
  what was done. Call it holding the folder's :class:`FolderLock`.

  * a part that cannot be read as ``spec``'s rows (:func:`read_file`) is set
    aside as ``parts/damaged-NAME`` (kept, never read again) and its
    episodes have no row, so they run again;
  * an episode with two rows (two runs wrote at once, before the lock): a
    row equal to the first one (in part-name order) in every deterministic
    column and factor is dropped (its part is rewritten without it,
    atomically); rows that differ are refused (CampaignError) naming the
    parts that hold the later copies, to be removed.

  Streamed: one part in memory at a time, plus the episode column of each.
  """
  import numpy as np

  out = Path(out)
  schema = schema_for(spec)
  notes: list[str] = []
  episodes: dict[Path, Any] = {}
  for f in part_files(out):
    try:
      episodes[f] = read_file(f, schema, n_episodes=spec.n_episodes).column("episode").to_numpy()
    except DamagedFile as e:
      new = _set_aside(f)
      notes.append(
        f"twsbr campaign: {str(f)!r} is damaged ({e.reason}); set aside as {new.name}, its episodes run again"
      )
  if not episodes:
    return notes
  distinct, counts = np.unique(np.concatenate(list(episodes.values())), return_counts=True)
  twice = distinct[counts > 1]
  if not twice.size:
    return notes
  compared = [c for c in schema.names if c in DETERMINISTIC or c not in _FIELD_NAMES]
  first: dict[int, dict] = {}
  drop: dict[Path, list[int]] = {}
  conflicts: list[tuple[int, str, Any, Any, Path]] = []
  for f, ep in episodes.items():
    idx = np.flatnonzero(np.isin(ep, twice))
    if not idx.size:
      continue
    rows = read_file(f, schema, compared).take(idx).to_pylist()
    for i, row in zip(idx.tolist(), rows):
      k = int(row["episode"])
      if k not in first:
        first[k] = row
        continue
      drop.setdefault(f, []).append(i)
      col = next((c for c in compared if not _same(first[k][c], row[c])), None)
      if col is not None:
        conflicts.append((k, col, first[k][col], row[col], f))
  if conflicts:
    k, col, a, b, _ = conflicts[0]
    later = sorted({str(Path(PARTS) / c[4].name) for c in conflicts})
    more = f"; {len(conflicts)} episodes differ in all" if len(conflicts) > 1 else ""
    raise CampaignError(
      f"{str(out)!r}: two runs wrote into this folder at once and their rows differ: episode {k} "
      f"in {col} ({a!r}, then {b!r}){more}; remove {', '.join(later)} (the later copies) and rerun: "
      f"the episodes only they hold run again"
    )
  for f, dropped in drop.items():
    keep = np.ones(len(episodes[f]), dtype=bool)
    keep[dropped] = False
    table = read_file(f, schema).filter(keep)
    if table.num_rows:
      _write_part(out, table)  # the kept rows first: a kill in between leaves duplicates, repaired again
    f.unlink()
  n = sum(len(i) for i in drop.values())
  notes.append(
    f"twsbr campaign: {str(out)!r}: dropped {n} duplicate rows from {len(drop)} "
    f"part{'s' if len(drop) > 1 else ''} (two runs wrote "
    f"into the folder at once; each row equal to another row of its episode in every deterministic column)"
  )
  return notes


_FIELD_NAMES = frozenset(f.name for f in FIELDS)


def _write_part(out: Path, table) -> Path:
  """``table`` (sorted by episode) as a new part, atomically."""
  import pyarrow.parquet as pq

  name = f"part-{table.column('episode')[0].as_py():09d}-{uuid.uuid4().hex[:8]}.parquet"
  parts = Path(out) / PARTS
  tmp = parts / f".tmp-{name}"
  pq.write_table(table, tmp, compression="zstd")
  os.replace(tmp, parts / name)
  return parts / name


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

    self._last = time.monotonic()
    if not self._rows:
      return None
    rows, self._rows = self._rows, []
    rows.sort(key=lambda r: r["episode"])
    path = _write_part(self.out, pa.Table.from_pylist(rows, schema=self.schema))
    self.parts += 1
    return path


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
