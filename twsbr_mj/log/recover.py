"""Recover a log whose writer was killed: NAME.mcap.part -> NAME.mcap.

A writer killed with ``kill -9`` leaves no footer or summary, so
``mcap.reader.make_reader`` cannot open the file. Every record written before
the kill is still there, though: this module walks the record framing
(opcode + length) from the start, parses each complete record with mcap's
``StreamReader`` (chunks CRC-checked and decompressed by ``breakup_chunk``)
and stops at the first record cut short. The complete records are written to
a new, indexed MCAP file (:func:`twsbr_mj.log.writer.write_records`).

The writer flushes a chunk every simulated second, so a recovered log misses
at most the last second before the kill.
"""

from __future__ import annotations

import dataclasses
import io
import mmap
import os
from pathlib import Path
from typing import Iterator

from twsbr_mj.log.reader import LogError, MCAP_MAGIC

_INDEX_OPCODES = frozenset({0x07, 0x08, 0x0A, 0x0B, 0x0D, 0x0E})  # indexes and summary records
_FOOTER, _CHUNK, _DATA_END = 0x02, 0x06, 0x0F


@dataclasses.dataclass
class ScanStats:
  """What a scan of a (possibly truncated) MCAP file found."""

  size: int = 0
  complete: bool = False       # the data section ended with DataEnd / a footer was found
  chunks: int = 0              # chunks read whole and CRC-valid
  bad_chunks: int = 0          # chunks complete in length but failing CRC / decompression
  truncated_bytes: int = 0     # bytes after the last complete record
  end_offset: int = 0          # where the last complete record ends


def _open_bytes(path: Path):
  try:
    f = open(path, "rb")
  except IsADirectoryError:
    raise LogError(f"{str(path)!r} is a directory, not an MCAP file") from None
  size = os.fstat(f.fileno()).st_size
  if size < len(MCAP_MAGIC):
    f.close()
    raise LogError(f"{str(path)!r} is not an MCAP file (only {size} bytes)")
  buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
  return f, buf


def iter_complete_records(path: str | os.PathLike, stats: ScanStats | None = None) -> Iterator:
  """Yield the data-section records of ``path`` that were written completely,
  in file order: Header, Schema, Channel, Message (from complete chunks),
  Metadata, Attachment. ``stats`` (if given) is filled in as the scan goes.

  Raises LogError if the file is not MCAP at all.
  """
  from mcap.exceptions import McapError
  from mcap.records import Chunk
  from mcap.stream_reader import StreamReader, breakup_chunk

  stats = stats if stats is not None else ScanStats()
  path = Path(path)
  f, buf = _open_bytes(path)
  try:
    n = stats.size = len(buf)
    if buf[:len(MCAP_MAGIC)] != MCAP_MAGIC:
      raise LogError(f"{str(path)!r} is not an MCAP file (bad magic bytes)")
    pos = len(MCAP_MAGIC)
    first = True
    while True:
      if pos + 9 > n:
        break
      opcode = buf[pos]
      if first and opcode != 0x01:
        raise LogError(f"{str(path)!r} is not a valid MCAP file (no header record)")
      length = int.from_bytes(buf[pos + 1:pos + 9], "little")
      end = pos + 9 + length
      if end > n:
        break
      first = False
      if opcode in (_FOOTER, _DATA_END):
        stats.complete = True
        stats.end_offset = end
        break
      if opcode not in _INDEX_OPCODES:
        try:
          rec = next(iter(StreamReader(io.BytesIO(buf[pos:end]), skip_magic=True,
                                       emit_chunks=True).records))
        except (McapError, ValueError, EOFError, IndexError, UnicodeDecodeError) as e:
          if opcode == _CHUNK:
            stats.bad_chunks += 1
            pos = end
            continue
          raise LogError(f"{str(path)!r}: corrupt record at byte {pos}: {e}") from None
        except Exception as e:  # struct.error and the like: a record cut inside
          raise LogError(f"{str(path)!r}: corrupt record at byte {pos}: {e!r}") from None
        if isinstance(rec, Chunk):
          try:
            inner = breakup_chunk(rec, validate_crc=True)
          except Exception:  # CRC mismatch, bad compression: skip this chunk only
            stats.bad_chunks += 1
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
  finally:
    buf.close()
    f.close()


@dataclasses.dataclass
class RecoverResult:
  output: Path
  messages: int
  channels: int
  metadata: int
  attachments: int
  stats: ScanStats
  first_time: float | None   # s, log time of the first/last message
  last_time: float | None


def default_output(path: Path) -> Path:
  """NAME.mcap.part -> NAME.mcap; anything else -> NAME.recovered.mcap."""
  if path.name.endswith(".part"):
    return path.with_name(path.name[:-len(".part")])
  return path.with_name(path.stem + ".recovered.mcap")


def recover(path: str | os.PathLike, output: str | os.PathLike | None = None, *,
            force: bool = False) -> RecoverResult:
  """Write every complete record of ``path`` to a valid MCAP file.

  Args:
    path: the unfinished log (normally NAME.mcap.part).
    output: where to write (default :func:`default_output`).
    force: replace ``output`` if it exists.
  """
  from twsbr_mj.log.writer import write_records

  path = Path(path)
  if not path.exists():
    raise FileNotFoundError(f"{str(path)!r} does not exist")
  out = Path(output) if output is not None else default_output(path)
  if out.resolve() == path.resolve():
    raise LogError(f"output {str(out)!r} is the input file; choose another with -o")
  if out.exists() and not force:
    raise LogError(f"{str(out)!r} exists; pass --force to replace it or -o for another name")
  stats = ScanStats()
  times: list[int] = []

  def records():
    for rec in iter_complete_records(path, stats):
      lt = getattr(rec, "log_time", None)
      if lt is not None and hasattr(rec, "channel_id"):
        if not times:
          times.append(lt)
          times.append(lt)
        else:
          times[0] = min(times[0], lt)
          times[1] = max(times[1], lt)
      yield rec

  tmp = out.with_name(out.name + ".recovering")
  try:
    counts = write_records(tmp, records())
    os.replace(tmp, out)
  finally:
    if tmp.exists():
      tmp.unlink()
  return RecoverResult(output=out, stats=stats, first_time=times[0] / 1e9 if times else None,
                       last_time=times[1] / 1e9 if times else None, **counts)
