"""Walk an MCAP file record by record, trusting nothing but the framing.

A writer killed with ``kill -9`` leaves no footer or summary, so
``mcap.reader.make_reader`` cannot open the file; a damaged file may have a
broken chunk in the middle. Every record that was written whole is still
readable, though: :func:`iter_records` walks the record framing (opcode +
length) from the start, parses each complete record with mcap's
``StreamReader`` (chunks CRC-checked and decompressed by ``breakup_chunk``
only when their messages are wanted), skips what is damaged and stops at the
first record cut short. :class:`ScanStats` counts what it saw.

This is the lowest room of the log package: the reader and ``recover`` both
build on it; it imports neither.
"""

from __future__ import annotations

import dataclasses
import io
import mmap
import os
import zlib
from collections.abc import Iterator
from pathlib import Path

from twsbr_mj.core.errors import InputError

MCAP_MAGIC = b"\x89MCAP0\r\n"
_INDEX_OPCODES = frozenset({0x08, 0x0A, 0x0B, 0x0D, 0x0E})  # summary-section records
_FOOTER, _CHUNK, _MESSAGE_INDEX, _ATTACHMENT, _DATA_END = 0x02, 0x06, 0x07, 0x09, 0x0F


class LogError(InputError):
  """A file is not a readable twsbr MCAP log; the message says why in one line."""


@dataclasses.dataclass
class ScanStats:
  """What a scan of a (possibly truncated or damaged) MCAP file found."""

  size: int = 0
  complete: bool = False  # the data section ended with DataEnd / a footer was found
  chunks: int = 0  # chunks read whole (CRC-valid when their messages were read)
  bad_chunks: int = 0  # chunks complete in length but failing CRC / decompression
  bad_chunk_spans: list = dataclasses.field(default_factory=list)  # [(start ns, end ns)]
  bad_attachments: list = dataclasses.field(default_factory=list)  # names failing their CRC
  truncated_bytes: int = 0  # bytes after the last complete record
  end_offset: int = 0  # where the last complete record ends
  message_counts: dict = dataclasses.field(default_factory=dict)  # channel id -> messages indexed


def check_file(path: Path) -> None:
  """Refuse a path that is missing, a directory, or not MCAP (one-line LogError)."""
  if not path.exists():
    raise LogError(f"{str(path)!r} does not exist")
  if path.is_dir():
    raise LogError(f"{str(path)!r} is a directory, not an MCAP file")
  try:
    with open(path, "rb") as f:
      head = f.read(len(MCAP_MAGIC))
  except OSError as e:
    raise LogError(f"{str(path)!r} cannot be read: {e.strerror or e}") from None
  if head != MCAP_MAGIC:
    raise LogError(f"{str(path)!r} is not an MCAP file (bad magic bytes)")


def parse_attachment(raw: bytes):
  """An mcap ``Attachment`` from its whole record (opcode, length, body), or
  None if the body fails its CRC (mcap's own parser skips that check)."""
  from mcap.data_stream import ReadDataStream
  from mcap.records import Attachment

  body = raw[9:]
  if len(body) < 4:
    return None
  crc = int.from_bytes(body[-4:], "little")
  if crc and zlib.crc32(body[:-4]) != crc:
    return None
  try:
    return Attachment.read(ReadDataStream(io.BytesIO(body)))
  except Exception:  # a CRC of 0 (unset) over a damaged body
    return None


CHUNK_MODES = ("messages", "check", "skip")


def check_chunk(rec) -> bool:
  """True if an mcap ``Chunk`` decompresses and matches its CRC."""
  from mcap.stream_reader import get_chunk_data_stream

  try:
    get_chunk_data_stream(rec, validate_crc=True)
  except Exception:  # CRC mismatch, bad compression
    return False
  return True


def iter_records(
  path: str | os.PathLike, stats: ScanStats | None = None, *, chunks: str = "messages"
) -> Iterator:
  """Yield the data-section records of ``path`` that were written whole, in
  file order: Header, Schema, Channel, Message (from CRC-valid chunks),
  Metadata, Attachment (CRC-valid ones). ``stats`` (if given) is filled in as
  the scan goes.

  ``chunks``: "messages" yields the messages of every valid chunk; "check"
  only checks each chunk (decompression and CRC, counted in ``stats``);
  "skip" neither (the fastest: chunks hold only the viewer messages).

  Raises LogError if the file is not MCAP at all.
  """
  from mcap.exceptions import McapError
  from mcap.records import Chunk
  from mcap.stream_reader import StreamReader, breakup_chunk

  if chunks not in CHUNK_MODES:
    raise ValueError(f"chunks must be one of {CHUNK_MODES}, got {chunks!r}")
  stats = stats if stats is not None else ScanStats()
  path = Path(path)
  check_file(path)
  with open(path, "rb") as f:
    size = os.fstat(f.fileno()).st_size
    if size <= len(MCAP_MAGIC):
      raise LogError(f"{str(path)!r} holds no complete MCAP record")
    buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
  try:
    n = stats.size = len(buf)
    pos = len(MCAP_MAGIC)
    first = True
    while pos + 9 <= n:
      opcode = buf[pos]
      if first and opcode != 0x01:
        raise LogError(f"{str(path)!r} is not a valid MCAP file (no header record)")
      length = int.from_bytes(buf[pos + 1 : pos + 9], "little")
      end = pos + 9 + length
      if end > n:
        break
      first = False
      if opcode in (_FOOTER, _DATA_END):
        stats.complete = True
        stats.end_offset = end
        break
      if opcode == _MESSAGE_INDEX and length >= 6:
        cid = int.from_bytes(buf[pos + 9 : pos + 11], "little")
        nbytes = int.from_bytes(buf[pos + 11 : pos + 15], "little")
        stats.message_counts[cid] = stats.message_counts.get(cid, 0) + nbytes // 16
      elif opcode == _CHUNK and chunks == "skip":
        stats.chunks += 1
      elif opcode == _ATTACHMENT:
        att = parse_attachment(buf[pos:end])
        if att is None:
          stats.bad_attachments.append(f"at byte {pos}")
        else:
          yield att
      elif opcode not in _INDEX_OPCODES and opcode != _MESSAGE_INDEX:
        try:
          rec = next(iter(StreamReader(io.BytesIO(buf[pos:end]), skip_magic=True, emit_chunks=True).records))
        except Exception as e:  # McapError, struct.error, UnicodeDecodeError...: a damaged record
          if opcode == _CHUNK:
            stats.bad_chunks += 1
            pos = end
            continue
          raise LogError(f"{str(path)!r}: corrupt record at byte {pos}: {e}") from None
        if isinstance(rec, Chunk):
          inner = []
          try:
            if chunks == "messages":
              inner = breakup_chunk(rec, validate_crc=True)
            elif not check_chunk(rec):
              raise ValueError("bad chunk")
          except Exception:  # CRC mismatch, bad compression: skip this chunk only
            stats.bad_chunks += 1
            stats.bad_chunk_spans.append((rec.message_start_time, rec.message_end_time))
            pos = end
            continue
          stats.chunks += 1
          yield from inner
        else:
          yield rec
      pos = end
      stats.end_offset = end
    if first:
      raise LogError(f"{str(path)!r} holds no complete MCAP record")
    stats.truncated_bytes = 0 if stats.complete else n - stats.end_offset
  except McapError as e:
    raise LogError(f"{str(path)!r} is a damaged MCAP file: {e}") from None
  finally:
    buf.close()
