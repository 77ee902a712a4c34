"""The log's MCAP file writer: pre-encoded message batches into chunks, in bulk.

The Foxglove SDK's MCAP writer takes one message per call (about 1.6 us each
on the 2-core machine, more than the rest of a message's cost, and it has no
batch call); this writer takes a channel's whole batch of a flush
(:class:`twsbr_mj.log.batch.MessageBatch`) in one call: the records' headers
are filled in one NumPy pass, the batch's buffer joins the chunk as it is,
its message index is one array. Small records (header, schemas, channels,
metadata, indexes, summary) are the mcap library's own
(:mod:`mcap.records`).

The file it writes is laid out as the SDK's was: schema and channel records
in the chunk of a channel's first message (ids in order of first use),
sequences counted per channel from 1, a chunk closed by every attachment and
every :meth:`McapFile.flush`, message indexes after each chunk, and a summary
of schemas, channels, statistics, chunk, attachment and metadata indexes and
summary offsets. Chunk and attachment CRCs are written; the data section's
CRC is left 0 ("not computed", as the MCAP spec allows: the readers check
the chunks and attachments, each with its own CRC).

Every write goes straight to the file descriptor (the ``.part``'s locked
one); an OSError (a full disk, a file size limit) is raised to the caller.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
  AttachmentIndex,
  Channel,
  ChunkIndex,
  DataEnd,
  Footer,
  Header,
  Metadata,
  MetadataIndex,
  Schema,
  Statistics,
  SummaryOffset,
)

from twsbr_mj.log.batch import MessageBatch

MAGIC = b"\x89MCAP0\r\n"
_IOV_MAX = 1024  # buffers per writev (Linux's IOV_MAX)
COMPRESSIONS = ("lz4", "zstd", None)


def _compressor(compression: str | None):
  if compression == "lz4":
    import lz4.frame

    return lz4.frame.compress
  if compression == "zstd":
    import zstandard

    return zstandard.ZstdCompressor().compress
  if compression is None:
    return None
  raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")


def _record(rec) -> bytes:
  b = RecordBuilder()
  rec.write(b)
  return bytes(b.end())


def _lp(s: str) -> bytes:
  """An MCAP string: u32 length, UTF-8 bytes."""
  e = s.encode()
  return struct.pack("<I", len(e)) + e


class FileChannel:
  """A channel of the file: topic, message encoding, schema (name, encoding,
  data), metadata; its id is given at its first message (as the SDK did)."""

  __slots__ = ("topic", "message_encoding", "schema", "metadata", "id", "sequence", "record")

  def __init__(self, topic: str, message_encoding: str, schema: tuple[str, str, bytes], metadata):
    self.topic, self.message_encoding, self.schema = topic, message_encoding, schema
    self.metadata = dict(metadata)
    self.id = 0  # 0: not in the file yet
    self.sequence = 0  # messages written so far
    self.record: Channel | None = None  # its Channel record, once in the file


class McapFile:
  """An MCAP file written through ``fd`` (opened for writing at offset 0).

  Args:
    fd: the file descriptor (not closed by :meth:`close`).
    profile, library: the Header record's fields.
    compression: chunk compression "lz4", "zstd" or None.
    chunk_size: [bytes] a chunk is closed once its records pass this.
  """

  def __init__(
    self, fd: int, *, profile: str, library: str, compression: str | None = "lz4", chunk_size: int = 4 << 20
  ):
    self._fd = fd
    self._compress = _compressor(compression)
    self._compression = compression or ""
    self._chunk_size = chunk_size
    self._pos = 0
    self._schemas: dict[tuple[str, str, bytes], int] = {}
    self._schema_records: list[Schema] = []
    self._channels: list[FileChannel] = []
    self._chunk_indexes: list[ChunkIndex] = []
    self._attachment_indexes: list[AttachmentIndex] = []
    self._metadata_indexes: list[MetadataIndex] = []
    self._counts: dict[int, int] = {}
    self._t_min: int | None = None
    self._t_max = 0
    self._closed = False
    self._pending: list[memoryview] = []  # held back by _write(later=True)
    self._new_chunk()
    self._write([MAGIC, _record(Header(profile=profile, library=library))])

  # --- the open chunk -----------------------------------------------------------
  def _new_chunk(self) -> None:
    self._parts: list = []  # buffers of the chunk's records, in order
    self._size = 0
    self._index: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}  # channel -> [(log ns, offsets)]
    self._chunk_t: list[int] = []  # [min, max] log time of the chunk's messages

  def _append(self, data) -> int:
    """Append records to the open chunk; their offset in it."""
    at = self._size
    self._parts.append(data)
    self._size += len(data)
    return at

  def _open(self, ch: FileChannel) -> None:
    """The schema (once per distinct schema) and channel records, before the
    channel's first message, in the open chunk (as the SDK writes them)."""
    sid = self._schemas.get(ch.schema)
    if sid is None:
      sid = self._schemas[ch.schema] = len(self._schemas) + 1
      name, encoding, data = ch.schema
      s = Schema(id=sid, name=name, encoding=encoding, data=data)
      self._schema_records.append(s)
      self._append(_record(s))
    self._channels.append(ch)
    ch.id = len(self._channels)
    rec = Channel(
      id=ch.id, topic=ch.topic, message_encoding=ch.message_encoding, schema_id=sid, metadata=ch.metadata
    )
    ch.record = rec
    self._append(_record(rec))

  def write(self, ch: FileChannel, batch: MessageBatch) -> None:
    """Every message of ``batch`` on ``ch``, into the open chunk, in one pass."""
    n = len(batch)
    if n == 0:
      return
    if not ch.id:
      self._open(ch)
    batch.fill_headers(ch.id, ch.sequence + 1)
    ch.sequence += n
    at = self._append(batch.buf)
    self._index.setdefault(ch.id, []).append((batch.log_ns, batch.starts + at))
    if n <= 16:  # a /scene, /limits or /control batch: Python's min and max are cheaper than NumPy's
      times = batch.log_ns.tolist()
      lo, hi = min(times), max(times)
    else:
      lo, hi = int(batch.log_ns.min()), int(batch.log_ns.max())
    self._chunk_t = [lo, hi] if not self._chunk_t else [min(lo, self._chunk_t[0]), max(hi, self._chunk_t[1])]
    self._counts[ch.id] = self._counts.get(ch.id, 0) + n
    if self._size > self._chunk_size:
      self._close_chunk()

  def _close_chunk(self) -> None:
    if not self._index:
      return
    data = b"".join(self._parts)
    crc = zlib.crc32(data)
    stored = self._compress(data) if self._compress is not None else data
    t0, t1 = self._chunk_t
    comp = _lp(self._compression)
    body_len = 8 + 8 + 8 + 4 + len(comp) + 8 + len(stored)
    head = struct.pack("<BQQQQI", Opcode.CHUNK, body_len, t0, t1, len(data), crc) + comp
    head += struct.pack("<Q", len(stored))
    chunk_start = self._pos
    chunk_length = 9 + body_len
    # message indexes, one per channel in id order: (log time, offset) u64 pairs
    indexes: list = []
    offsets: dict[int, int] = {}
    at = chunk_start + chunk_length
    index_length = 0
    for cid in sorted(self._index):
      entries = self._index[cid]
      pairs = np.empty((sum(t.shape[0] for t, _ in entries), 2), "<u8")  # written from the batches' arrays
      k = 0
      for t, o in entries:
        pairs[k : k + t.shape[0], 0], pairs[k : k + t.shape[0], 1] = t, o
        k += t.shape[0]
      rec = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + pairs.nbytes, cid, pairs.nbytes)
      offsets[cid] = at + index_length
      indexes += [rec, pairs]
      index_length += len(rec) + pairs.nbytes
    self._write([head, stored, *indexes], later=True)
    self._chunk_indexes.append(
      ChunkIndex(
        message_start_time=t0,
        message_end_time=t1,
        chunk_start_offset=chunk_start,
        chunk_length=chunk_length,
        message_index_offsets=offsets,
        message_index_length=index_length,
        compression=self._compression,
        compressed_size=len(stored),
        uncompressed_size=len(data),
      )
    )
    self._t_min = t0 if self._t_min is None else min(self._t_min, t0)
    self._t_max = max(self._t_max, t1)
    self._new_chunk()

  # --- records outside chunks ---------------------------------------------------
  def _write(self, parts: Sequence, *, later: bool = False) -> None:
    """Write ``parts`` (buffers) at the end of the file, whole (OSError if
    not), after any held back; ``later``: hold them back until the next write
    (a chunk and the attachment that closed it go out in one system call)."""
    views = [memoryview(p).cast("B") for p in parts]
    self._pending += [v for v in views if v.nbytes]
    self._pos += sum(v.nbytes for v in views)
    if not later:
      self._drain()

  def _drain(self) -> None:
    views, self._pending = self._pending, []
    while views:
      n = os.writev(self._fd, views[:_IOV_MAX])
      while views and n >= len(views[0]):
        n -= len(views.pop(0))
      if n:
        views[0] = views[0][n:]

  def write_metadata(self, name: str, metadata: Mapping[str, str]) -> None:
    self._close_chunk()
    data = _record(Metadata(name=name, metadata=dict(metadata)))
    self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(data), name=name))
    self._write([data])

  def attach(self, *, log_time: int, create_time: int, name: str, media_type: str, data) -> None:
    """An attachment; ``data`` bytes or a sequence of buffers (written as they
    are, one after the other: an Arrow stream's messages need no joining)."""
    self._close_chunk()
    parts = [data] if isinstance(data, (bytes, bytearray, memoryview)) else list(data)
    size = sum(memoryview(p).nbytes for p in parts)
    fields = struct.pack("<QQ", log_time, create_time) + _lp(name) + _lp(media_type) + struct.pack("<Q", size)
    crc = zlib.crc32(fields)
    for p in parts:
      crc = zlib.crc32(p, crc)
    length = len(fields) + size + 4
    offset = self._pos
    self._write([struct.pack("<BQ", Opcode.ATTACHMENT, length), fields, *parts, struct.pack("<I", crc)])
    self._attachment_indexes.append(
      AttachmentIndex(
        offset=offset,
        length=9 + length,
        log_time=log_time,
        create_time=create_time,
        data_size=size,
        name=name,
        media_type=media_type,
      )
    )

  def flush(self) -> None:
    """Close the open chunk; everything written so far is then with the OS."""
    self._close_chunk()
    self._drain()

  def close(self) -> None:
    """The last chunk, the data end, the summary and the footer. Once."""
    if self._closed:
      return
    self._closed = True
    self._close_chunk()
    self._write([_record(DataEnd(data_section_crc=0))])
    start = self._pos
    groups: list[tuple[int, list[Any]]] = [
      (Opcode.SCHEMA, self._schema_records),
      (Opcode.CHANNEL, [c.record for c in self._channels]),
      (Opcode.STATISTICS, [self._statistics()]),
      (Opcode.CHUNK_INDEX, self._chunk_indexes),
      (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
      (Opcode.METADATA_INDEX, self._metadata_indexes),
    ]
    summary, offsets = bytearray(), []
    for opcode, records in groups:
      if not records:
        continue
      group = b"".join(_record(r) for r in records)
      offsets.append(
        SummaryOffset(group_opcode=opcode, group_start=start + len(summary), group_length=len(group))
      )
      summary += group
    offset_start = start + len(summary)
    summary += b"".join(_record(o) for o in offsets)
    crc = zlib.crc32(summary)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, start, offset_start), crc)
    footer = _record(Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc))
    self._write([summary, footer, MAGIC])

  def _statistics(self) -> Statistics:
    return Statistics(
      message_count=sum(self._counts.values()),
      schema_count=len(self._schema_records),
      channel_count=len(self._channels),
      attachment_count=len(self._attachment_indexes),
      metadata_count=len(self._metadata_indexes),
      chunk_count=len(self._chunk_indexes),
      message_start_time=self._t_min or 0,
      message_end_time=self._t_max,
      channel_message_counts=dict(self._counts),
    )


__all__ = ["McapFile", "FileChannel", "COMPRESSIONS"]
