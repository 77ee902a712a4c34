"""Recover a log whose writer was killed, or a damaged one: -> a valid MCAP.

Every record that was written whole (:func:`twsbr_mj.log.scan.iter_records`:
CRC-valid chunks and attachments, metadata, schemas, channels) is copied to a
new, indexed MCAP file (:func:`write_records`); what was lost is reported:
the bytes cut off, the corrupt chunks and the rows of the run record that no
block holds (gaps, with the time they span).

Refused, with one line: a ``.part`` still locked by the run writing it (named
by its pid and host), anything that is not a twsbr log (no run settings, no
record block), and an existing output without ``force``, which is never
replaced, even if it appears while recovering.

The writer flushes every simulated second, so a killed run's recovered log
misses at most the last second before the kill.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable
from pathlib import Path

from twsbr_mj.core import outputs
from twsbr_mj.log import blocks
from twsbr_mj.log.lifecycle import PART_SUFFIX, is_locked
from twsbr_mj.log.reader import decode_metadata, episode_of, settings_of
from twsbr_mj.log.scan import LogError, ScanStats, iter_records
from twsbr_mj.sim.record import RunSettings

PROFILE = "twsbr"
OPTION = "output"  # how the output is named in messages (twsbr recover's -o)


@dataclasses.dataclass
class RecoverResult:
  output: Path
  messages: int
  channels: int
  metadata: int
  attachments: int
  stats: ScanStats
  first_time: float | None  # s, log time of the first/last message
  last_time: float | None
  record_end: float | None  # s, time of the last physics row a record block holds
  gaps: list[tuple[float, float]]  # [(t_start, t_stop)) s of physics rows no block holds
  lost_s: float  # s of physics rows lost inside the run (gaps)
  input_kept: bool  # the input file still exists after recovery


def default_output(path: Path) -> Path:
  """NAME.mcap.part -> NAME.mcap; anything else -> NAME.recovered.mcap."""
  if path.name.endswith(PART_SUFFIX):
    return path.with_name(path.name[: -len(PART_SUFFIX)])
  return path.with_name(path.stem + ".recovered.mcap")


def write_records(
  path: str | os.PathLike, records: Iterable, *, profile: str = PROFILE, library: str = "twsbr-mj recover"
) -> dict[str, int]:
  """Write mcap records (Schema, Channel, Message, Metadata, Attachment, as read
  by :class:`mcap.stream_reader.StreamReader`, in file order) to a new, indexed
  MCAP file. Schema and channel ids are renumbered consistently.

  Returns counts: {"messages", "channels", "metadata", "attachments"}.
  """
  from mcap import records as R
  from mcap.writer import CompressionType, Writer

  counts = {"messages": 0, "channels": 0, "metadata": 0, "attachments": 0}
  with open(path, "wb") as f:
    w = Writer(f, compression=CompressionType.ZSTD)
    started = False
    schema_ids: dict[int, int] = {0: 0}
    pending_channels: dict[int, R.Channel] = {}
    channel_ids: dict[int, int] = {}
    for rec in records:
      if isinstance(rec, R.Header):
        if not started:
          w.start(profile=rec.profile or profile, library=library)
          started = True
        continue
      if not started:
        w.start(profile=profile, library=library)
        started = True
      if isinstance(rec, R.Schema):
        if rec.id not in schema_ids:
          schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
      elif isinstance(rec, R.Channel):
        if rec.id not in channel_ids and rec.id not in pending_channels:
          pending_channels[rec.id] = rec
      elif isinstance(rec, R.Message):
        cid = channel_ids.get(rec.channel_id)
        if cid is None:
          ch = pending_channels.pop(rec.channel_id, None)
          if ch is None or ch.schema_id not in schema_ids:
            continue  # a message whose channel record was lost: cannot be decoded
          cid = channel_ids[rec.channel_id] = w.register_channel(
            ch.topic, ch.message_encoding, schema_ids[ch.schema_id], dict(ch.metadata)
          )
          counts["channels"] += 1
        w.add_message(
          cid, log_time=rec.log_time, data=rec.data, publish_time=rec.publish_time, sequence=rec.sequence
        )
        counts["messages"] += 1
      elif isinstance(rec, R.Metadata):
        w.add_metadata(rec.name, dict(rec.metadata))
        counts["metadata"] += 1
      elif isinstance(rec, R.Attachment):
        w.add_attachment(
          create_time=rec.create_time,
          log_time=rec.log_time,
          name=rec.name,
          media_type=rec.media_type,
          data=rec.data,
        )
        counts["attachments"] += 1
    if not started:
      w.start(profile=profile, library=library)
    w.finish()
  return counts


def _writer_of(path: Path) -> str:
  """ "process PID on HOST" from the log's provenance record, if readable."""
  from mcap import records as R

  try:
    for rec in iter_records(path, chunks="skip"):
      if isinstance(rec, R.Metadata) and rec.name == "twsbr":
        md = decode_metadata([("twsbr", rec.metadata)])["twsbr"]  # JSON text (plain in old logs)
        pid, host = md.get("pid"), md.get("host")
        if pid:
          return f"process {pid}" + (f" on {host}" if host else "")
  except LogError:
    pass
  return "another process"


def _survey(path: Path) -> tuple[RunSettings, dict | None, list[tuple[str, int, int]]]:
  """(the run's settings, its 'episode' record or None, [(rate, first row,
  rows)] of the record blocks) of ``path``; refuses a file that is not a
  twsbr log or whose settings are damaged."""
  from mcap import records as R

  meta, found = [], []
  for rec in iter_records(path, chunks="skip"):
    if isinstance(rec, R.Metadata):
      meta.append((rec.name, rec.metadata))
    elif isinstance(rec, R.Attachment) and blocks.parse_name(rec.name) is not None:
      try:
        rate, first, cols = blocks.decode(bytes(rec.data))
      except Exception:  # CRC-valid but not our Arrow: counted as lost
        continue
      found.append((rate, first, len(next(iter(cols.values()))) if cols else 0))
  md = decode_metadata(meta)
  if "settings" not in md:
    raise LogError(f"{str(path)!r} is not a twsbr log (no run settings in it); nothing to recover")
  settings = settings_of(md, path)
  if not any(rate == "physics" for rate, _, _ in found):
    raise LogError(
      f"{str(path)!r} holds no complete run record block (cut short before its "
      f"first flush?); nothing to recover"
    )
  return settings, episode_of(md, settings, path), found


def recover(
  path: str | os.PathLike, output: str | os.PathLike | None = None, *, force: bool = False
) -> RecoverResult:
  """Write every complete record of ``path`` to a valid MCAP file.

  Args:
    path: the unfinished or damaged log (normally NAME.mcap.part).
    output: where to write (default :func:`default_output`).
    force: replace ``output`` if it exists.
  """
  path = Path(path)
  if output is not None and (not isinstance(output, (str, os.PathLike)) or not os.fspath(output)):
    raise LogError(f"{OPTION} must be a file name, got {output!r}")  # Path("") would be "."
  out = Path(output) if output is not None else default_output(path)
  try:
    if not path.exists():
      raise LogError(f"{outputs.quote(path)} does not exist")
  except OSError as e:
    raise outputs.os_error("input", path, e, error=LogError) from None
  # regular files only, --force or not; the folder and the name's length: one line each
  kind = outputs.kind_of(OPTION, out, error=LogError)
  if kind is not None and os.path.realpath(out) == os.path.realpath(path):
    raise LogError(f"{OPTION} {outputs.quote(out)} is the input file; choose another with -o")
  if kind == "file" and not force:
    raise LogError(f"{outputs.quote(out)} exists; pass --force to replace it or -o for another name")
  outputs.check_file(OPTION, out, force=True, error=LogError)
  if is_locked(path):
    raise LogError(
      f"{str(path)!r} is still being written by {_writer_of(path)}; wait until the "
      f"run ends (it then renames it) or stop that process first"
    )
  settings, episode, found = _survey(path)
  dt = settings.dt
  phys = sorted((first, first + n) for rate, first, n in found if rate == "physics")
  n_phys = episode["n_phys"] if episode else phys[-1][1]
  covered, gaps, at = 0, [], 0
  for a, b in phys:
    if a > at:
      gaps.append((at, a))
    at = max(at, b)
    covered += b - a
  if n_phys > at:
    if episode:
      gaps.append((at, n_phys))
  stats = ScanStats()
  times: list[int] = []

  def records():
    for rec in iter_records(path, stats):
      lt = getattr(rec, "log_time", None)
      if lt is not None and hasattr(rec, "channel_id"):
        if not times:
          times.extend((lt, lt))
        else:
          times[0] = min(times[0], lt)
          times[1] = max(times[1], lt)
      yield rec

  # written under a temporary name in the output's folder, then put in place
  # (without --force a link, not a rename: it fails if the output appeared
  # meanwhile, a run that finished); the temporary file never stays behind
  with outputs.replacing(
    OPTION,
    out,
    force=force,
    appeared="appeared while recovering (did the run finish?); it was not replaced: pass --force "
    "to replace it or -o for another name",
    error=LogError,
  ) as tmp:
    counts = write_records(tmp, records())
  return RecoverResult(
    output=out,
    stats=stats,
    first_time=times[0] / 1e9 if times else None,
    last_time=times[1] / 1e9 if times else None,
    record_end=(min(at, n_phys) - 1) * dt if phys else None,
    gaps=[(a * dt, b * dt) for a, b in gaps],
    lost_s=sum(b - a for a, b in gaps) * dt,
    input_kept=path.exists(),
    **counts,
  )
