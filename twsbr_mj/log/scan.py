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
  footer: bool = False  # the file ends whole: its footer record, then the closing magic bytes
  missing_bytes: int = 0  # bytes the file lacks at its end (0 if it ends whole; see missing_exact)
  missing_exact: bool = True  # missing_bytes is the exact count, not only a lower bound
  cut_in: str = ""  # where the file ends, if it does not end whole ("the data section", "its footer"...)

  def cut_short(self) -> str:
    """What the end of the file lacks, in words ("" if it ends whole)."""
    if self.footer:
      return ""
    n = self.missing_bytes
    count = f"{n} bytes missing" if self.missing_exact else f"at least {n} bytes missing"
    return f"cut short: {count} ({self.cut_in})"


# the fixed sizes of what closes a file: DataEnd (opcode, length, CRC), Footer
# (opcode, length, summary start, summary offset start, CRC), the magic bytes
_DATA_END_SIZE, _FOOTER_SIZE = 13, 29
_LENGTH_LIMIT = 1 << 32  # mcap's own limit on a record's length


def _record_at(buf, pos: int) -> tuple[int, int] | None:
  """(opcode, end) of the record starting at ``pos``; None if its framing is cut."""
  if pos + 9 > len(buf):
    return None
  return buf[pos], pos + 9 + int.from_bytes(buf[pos + 1 : pos + 9], "little")


def _check_end(buf, stats: ScanStats, pos: int) -> None:
  """Fill in how the file ends (``footer``, ``missing_bytes``, ``cut_in``);
  ``pos``: where the scan of the data section stopped (a DataEnd or Footer
  record if ``stats.complete``, else the first record not written whole)."""
  n, magic = len(buf), len(MCAP_MAGIC)
  if not stats.complete:  # cut in the data section: at least the rest of that record and the end
    rec = _record_at(buf, pos)
    rest = 0 if rec is None else rec[1] - n
    closing = _DATA_END_SIZE + _FOOTER_SIZE + magic
    stats.missing_exact = False
    if pos >= n:
      stats.missing_bytes = closing
      stats.cut_in = (
        f"it ends after its last complete record, at byte {pos}: no end-of-data record, summary or footer"
      )
    elif rec is not None and rec[1] - pos > _LENGTH_LIMIT:
      stats.missing_bytes = closing
      stats.cut_in = f"the record at byte {pos} has a length past any file's end: cut there, or damaged"
    else:
      stats.missing_bytes = max(rest, pos + 9 - n, 0) + closing
      stats.cut_in = f"it ends inside a record of its data section at byte {pos}: no summary or footer"
    return
  if buf[pos] != _FOOTER:  # after DataEnd: walk the summary's framing to the footer
    rec = _record_at(buf, pos)
    pos = rec[1] if rec else n
    while (rec := _record_at(buf, pos)) is not None and rec[1] <= n and rec[0] != _FOOTER:
      pos = rec[1]
  rec = _record_at(buf, pos)
  if rec is not None and rec[0] == _FOOTER and rec[1] <= n:  # the footer is whole: then the magic
    tail = bytes(buf[rec[1] :])
    if len(tail) < magic and MCAP_MAGIC.startswith(tail):
      stats.missing_bytes = magic - len(tail)
      stats.cut_in = "it ends inside its closing magic bytes"
    else:
      stats.footer = True  # (bytes after the magic, if any, are not ours to judge)
    return
  if rec is not None and rec[0] == _FOOTER and rec[1] - pos == _FOOTER_SIZE:
    stats.missing_bytes = rec[1] - n + magic
    stats.cut_in = "it ends inside its footer"
    return
  stats.missing_exact = False
  if pos >= n:
    stats.missing_bytes = _FOOTER_SIZE + magic
    stats.cut_in = f"its summary ends at byte {pos} with no footer"
  elif rec is None or rec[1] - pos > _LENGTH_LIMIT:
    stats.missing_bytes = max(pos + 9 - n, 0) + _FOOTER_SIZE + magic
    stats.cut_in = f"it ends inside its summary at byte {pos}: no footer"
  else:
    stats.missing_bytes = rec[1] - n + _FOOTER_SIZE + magic
    stats.cut_in = f"it ends inside its summary at byte {pos}: no footer"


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
        _check_end(buf, stats, pos)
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
    if not stats.complete:
      _check_end(buf, stats, pos)
    stats.truncated_bytes = 0 if stats.complete else n - stats.end_offset
  except McapError as e:
    raise LogError(f"{str(path)!r} is a damaged MCAP file: {e}") from None
  finally:
    buf.close()
