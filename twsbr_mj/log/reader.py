"""Read a log back into the run record that wrote it.

:func:`read_record` returns a :class:`twsbr_mj.sim.record.RunRecord` equal to the
one the run returned, bit for bit (the log stores the record's columns as
exact Arrow blocks, :mod:`twsbr_mj.log.blocks`), with the same settings, so
its metrics equal the in-run metrics. :func:`read_log` also gives the
metadata, attachments, channel list and the metrics stored by the writer.

Only the blocks, the metadata and the summary are read: the viewer messages
(most of the file) are never decompressed, so reading is fast whatever the
log's length. A complete file is read through its summary's indexes
(``mcap.reader.make_reader``); a file without summary or footer (a ``.part``
left by a killed run) by walking its top-level records
(:mod:`twsbr_mj.log.scan`). Such a log has no "episode" record: its status is
INTERRUPTED and it ends at its last complete block. Rows that a damaged file
lost are NaN in the record and listed in ``gaps``.

Input that is not a twsbr log raises :class:`LogError` with a one-line message.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from twsbr_mj.core import validators
from twsbr_mj.log import blocks, metajson
from twsbr_mj.log.scan import LogError, ScanStats, check_chunk, check_file, iter_records, parse_attachment
from twsbr_mj.sim.record import EpisodeStatus, RunRecord, RunSettings, control_rows, physics_rows

__all__ = ["LogError", "LogData", "ChannelInfo", "read_log", "read_record"]


@dataclasses.dataclass
class ChannelInfo:
  topic: str
  schema_name: str
  schema_encoding: str
  message_encoding: str
  metadata: dict[str, str]
  messages: int = 0  # messages the file indexes on this channel


@dataclasses.dataclass
class LogData:
  """A log's contents.

  record: the run record (:class:`twsbr_mj.sim.record.RunRecord`).
  metadata: record name -> {key: value} (values decoded from JSON).
  attachments: name -> bytes (the record blocks excepted).
  channels: topic -> :class:`ChannelInfo`.
  stored_metrics: the metrics the writer computed in the run (None if the
    run did not finish).
  complete: the file has a footer, the run finished and no row was lost.
  gaps: [(t_start, t_stop)] [s] of physics rows the file lost: rows with
    t_start <= t < t_stop.
  damaged_viewer: [(t_start, t_end)] [s] of viewer-message chunks that fail
    their CRC (Foxglove shows nothing there; the record does not need them).
  bad_chunks: chunks that fail their CRC or decompression, or whose framing is
    damaged (those have no span in ``damaged_viewer``).
  bad_attachments: attachments that fail their CRC (a record block among
    them: its rows are in ``gaps``).
  cut_short: what the end of the file lacks, in words ("": it ends whole
    with its footer), :meth:`twsbr_mj.log.scan.ScanStats.cut_short`.
  missing_bytes: bytes the file lacks at its end (a lower bound unless the
    message says the exact count).
  """

  path: Path
  record: RunRecord
  metadata: dict[str, dict[str, Any]]
  attachments: dict[str, bytes]
  channels: dict[str, ChannelInfo]
  stored_metrics: dict | None
  complete: bool
  gaps: list[tuple[float, float]]
  damaged_viewer: list[tuple[float, float]] = dataclasses.field(default_factory=list)
  profile: str = ""
  bad_chunks: int = 0
  bad_attachments: int = 0
  cut_short: str = ""
  missing_bytes: int = 0


def decode_metadata(records) -> dict[str, dict[str, Any]]:
  """[(name, {key: JSON text})] -> {name: {key: value}} (a value that is not
  JSON stays text: the plain strings of old logs' "twsbr" record; non-finite
  floats as :mod:`twsbr_mj.log.metajson` writes them, or old logs' tokens)."""
  out = {}
  for name, m in records:
    vals = {}
    for k, v in m.items():
      try:
        vals[k] = metajson.loads(v)
      except (ValueError, TypeError):
        vals[k] = v
    out[name] = vals
  return out


@dataclasses.dataclass
class _Raw:
  meta: list
  attachments: list  # mcap Attachment records
  channels: dict[str, ChannelInfo]
  footer: bool
  profile: str
  bad_blocks: int = 0  # attachments failing their CRC
  bad_chunk_spans: list = dataclasses.field(default_factory=list)  # [(start ns, end ns)]
  bad_chunks: int = 0  # with those whose framing is damaged (no span)
  cut_short: str = ""  # how the file's end is cut ("" if it ends whole)
  missing_bytes: int = 0


def _channel_info(ch, schema, count: int) -> ChannelInfo:
  return ChannelInfo(
    topic=ch.topic,
    schema_name=schema.name if schema else "",
    schema_encoding=schema.encoding if schema else "",
    message_encoding=ch.message_encoding,
    metadata=dict(ch.metadata),
    messages=count,
  )


def _read_indexed(path: Path, check_chunks: bool) -> _Raw | None:
  """Through the summary; None if the file has none (a .part)."""
  from mcap.reader import make_reader
  from mcap.records import Chunk
  from mcap.stream_reader import StreamReader

  with open(path, "rb") as f:
    reader = make_reader(f)
    try:
      summary = reader.get_summary()
      profile = reader.get_header().profile
    except Exception:  # no footer / summary: read the records instead
      return None
    if summary is None or (not summary.attachment_indexes and not summary.metadata_indexes):
      return None
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    channels = {
      ch.topic: _channel_info(ch, summary.schemas.get(ch.schema_id), counts.get(cid, 0))
      for cid, ch in summary.channels.items()
    }
    meta = [(m.name, m.metadata) for m in reader.iter_metadata()]
    atts, bad = [], 0
    for index in summary.attachment_indexes:  # read whole, to check each CRC
      f.seek(index.offset)
      a = parse_attachment(f.read(index.length))
      if a is None:
        bad += 1
      else:
        atts.append(a)
    spans = []
    if check_chunks:
      for index in summary.chunk_indexes:
        f.seek(index.chunk_start_offset)
        try:
          rec = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
          ok = isinstance(rec, Chunk) and check_chunk(rec)
        except Exception:  # a chunk damaged in its framing
          ok = False
        if not ok:
          spans.append((index.message_start_time, index.message_end_time))
    return _Raw(meta, atts, channels, True, profile, bad, spans, len(spans))


def _read_linear(path: Path, check_chunks: bool) -> _Raw:
  from mcap import records as R

  stats = ScanStats()
  schemas, chans, meta, atts, profile = {}, {}, [], [], ""
  for rec in iter_records(path, stats, chunks="check" if check_chunks else "skip"):
    if isinstance(rec, R.Header):
      profile = rec.profile
    elif isinstance(rec, R.Schema):
      schemas[rec.id] = rec
    elif isinstance(rec, R.Channel):
      chans[rec.id] = rec
    elif isinstance(rec, R.Metadata):
      meta.append((rec.name, rec.metadata))
    elif isinstance(rec, R.Attachment):
      atts.append(rec)
  channels = {
    ch.topic: _channel_info(ch, schemas.get(ch.schema_id), stats.message_counts.get(cid, 0))
    for cid, ch in chans.items()
  }
  return _Raw(
    meta,
    atts,
    channels,
    stats.footer,
    profile,
    len(stats.bad_attachments),
    list(stats.bad_chunk_spans),
    stats.bad_chunks,
    stats.cut_short(),
    stats.missing_bytes,
  )


def read_log(path: str | os.PathLike, *, check_chunks: bool = True) -> LogData:
  """Everything in a twsbr log; see :class:`LogData`.

  ``check_chunks``: also decompress every chunk of viewer messages and check
  its CRC (C speed; their messages are not parsed), so damage there is
  reported in ``damaged_viewer`` even though the record does not need them.
  """
  path = Path(path)
  check_file(path)
  try:
    raw = _read_indexed(path, check_chunks) or _read_linear(path, check_chunks)
  except LogError:
    raise
  except Exception as e:  # whatever a damaged file makes the mcap parser raise
    raise LogError(f"{str(path)!r} is a damaged MCAP file: {e}") from None
  md = decode_metadata(raw.meta)
  settings = settings_of(md, path)
  ep = episode_of(md, settings, path)
  block_data, others = [], {}
  for a in raw.attachments:
    if blocks.parse_name(a.name) is not None:
      block_data.append(bytes(a.data))
    else:
      others[a.name] = bytes(a.data)
  if not block_data:
    raise LogError(
      f"{str(path)!r} holds no run record blocks (not a twsbr log, or cut short before its first flush)"
    )
  try:
    columns, rows, gap_rows = blocks.assemble(
      settings,
      block_data,
      n_phys=None if ep is None else int(ep["n_phys"]),
      n_ctrl=None if ep is None else int(ep["n_ctrl"]),
    )
  except Exception as e:  # a block that passed its CRC but is no Arrow stream of ours
    raise LogError(f"{str(path)!r}: a run record block is damaged ({e})") from None
  dt = settings.dt
  gaps = [(a * dt, b * dt) for a, b in gap_rows]
  if ep is not None:
    status, message = ep["status"], ep["message"]
  else:
    status = EpisodeStatus.INTERRUPTED
    message = "log incomplete: the run did not finish (read up to its last complete block)"
  if gaps:
    lost = sum(b - a for a, b in gap_rows) * dt
    spans = ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in gaps)
    message = (
      message + "; " if message else ""
    ) + f"log damaged: rows at t = {spans} lost ({lost:.3f} s, NaN in the record)"
  try:
    rec = RunRecord.from_columns(
      settings,
      {k: v[: rows[c]] for k, v, c in _with_rates(columns)},
      status=status,
      message=message,
      gaps=gaps,
    )
  except (KeyError, ValueError) as e:  # a block without a declared column: another version?
    raise LogError(f"{str(path)!r}: its run record does not match this version's ({e})") from None
  return LogData(
    path=path,
    record=rec,
    metadata=md,
    attachments=others,
    channels=raw.channels,
    stored_metrics=md.get("metrics"),
    complete=raw.footer and ep is not None and not gaps,
    gaps=gaps,
    damaged_viewer=[(a / 1e9, b / 1e9) for a, b in raw.bad_chunk_spans],
    profile=raw.profile,
    bad_chunks=raw.bad_chunks,
    bad_attachments=raw.bad_blocks,
    cut_short=raw.cut_short,
    missing_bytes=raw.missing_bytes,
  )


def settings_of(md: dict, path: Path) -> RunSettings:
  """The run's settings from a log's decoded metadata; refuses a file that has
  none (not a twsbr log) or damaged ones."""
  if "settings" not in md:
    raise LogError(f"{str(path)!r} is an MCAP file but not a twsbr log (no 'settings' metadata)")
  try:
    return RunSettings.from_dict(md["settings"])
  except (KeyError, TypeError, ValueError) as e:
    raise LogError(f"{str(path)!r}: its 'settings' metadata is damaged ({e})") from None


def episode_of(md: dict, settings: RunSettings, path: Path) -> dict | None:
  """The 'episode' metadata record (None for a run that did not finish),
  checked: a status, a message, and row counts within what the run's
  duration allows (a damaged count must not make the reader allocate
  without bound)."""
  ep = md.get("episode")
  if ep is None:
    return None
  try:
    if not isinstance(ep, dict):
      raise ValueError("not a mapping")
    status = validators.choice("status", ep["status"], [e.value for e in EpisodeStatus])
    message = ep.get("message", "")
    if not isinstance(message, str):
      raise ValueError(f"message must be a string, got {message!r:.40}")
    most = physics_rows(settings.duration, settings.dt)
    n_phys = validators.positive_int("n_phys", ep["n_phys"])
    n_ctrl = validators.positive_int("n_ctrl", ep["n_ctrl"], minimum=0)
    for name, n, limit in (
      ("n_phys", n_phys, most),
      ("n_ctrl", n_ctrl, control_rows(most, settings.n_steps)),
    ):
      if n > limit:
        raise ValueError(f"{name} = {n} is more than a run of {settings.duration:g} s has ({limit})")
  except (KeyError, TypeError, ValueError) as e:
    raise LogError(f"{str(path)!r}: its 'episode' metadata is damaged ({e})") from None
  return {"status": EpisodeStatus(status), "message": message, "n_phys": n_phys, "n_ctrl": n_ctrl}


def _with_rates(columns: dict):
  from twsbr_mj.sim import record

  for name, a in columns.items():
    yield name, a, record.COLUMN[name].rate


def read_record(path: str | os.PathLike) -> RunRecord:
  """The :class:`twsbr_mj.sim.record.RunRecord` stored in a log (complete, recovered or .part)."""
  return read_log(path).record
