"""n messages of one channel, encoded in bulk, as MCAP Message records.

The encoders (:mod:`twsbr_mj.log.encoding`) build a flush's messages of one
channel in one NumPy buffer, each message already behind the room for its
MCAP Message record header (:data:`RECORD_HEADER` bytes: opcode, record
length, channel id, sequence, log time, publish time). The file writer
(:mod:`twsbr_mj.log.mcapfile`) fills the headers in one vectorised pass and
hands the buffer to a chunk as it is; a live stream takes the payloads of the
rows it sends (:meth:`MessageBatch.payloads`). Nothing is encoded twice.

Nothing here imports the MCAP or Foxglove libraries.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence

import numpy as np

# opcode u8, record length u64, channel id u16, sequence u32, log time u64, publish time u64
RECORD_HEADER = 31
MESSAGE_OPCODE = 0x05
_HEADER = np.dtype(
  [
    ("op", "u1"),
    ("length", "<u8"),
    ("channel", "<u2"),
    ("sequence", "<u4"),
    ("log", "<u8"),
    ("publish", "<u8"),
  ]
)
assert _HEADER.itemsize == RECORD_HEADER
_PACK = struct.Struct("<BQHIQQ")
_FEW = 16  # batches up to this many records get their headers from struct


@functools.lru_cache(maxsize=64)
def _splitter(n: int, w: int) -> struct.Struct:
  return struct.Struct(f"{w}s" * n)


def split_rows(buf: np.ndarray) -> Sequence[bytes]:
  """The rows of an (n, w) uint8 array as n bytes objects. One struct unpack
  makes them in C (10x a Python loop of slices); the formats are cached per
  shape, and a flush has one or two shapes."""
  n, w = buf.shape
  return _splitter(n, w).unpack(buf.tobytes()) if n else ()


class MessageBatch:
  """n messages of one channel, in row order, as MCAP Message records.

  Attributes:
    buf: (N,) uint8, the records back to back: each is RECORD_HEADER bytes
      (filled by :meth:`fill_headers`) and then the message's payload.
    starts: (n,) int64, the offset of each record in ``buf``.
    sizes: (n,) int64, each payload's length [bytes].
    log_ns: (n,) int64, each message's log time = publish time [ns].
    width: the records' common length [bytes], or None if they differ (then
      ``buf`` is not an (n, width) array).
  """

  __slots__ = ("buf", "starts", "sizes", "log_ns", "width")

  def __init__(self, buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray, log_ns: np.ndarray, width):
    self.buf, self.starts, self.sizes, self.log_ns, self.width = buf, starts, sizes, log_ns, width

  def __len__(self) -> int:
    return int(self.starts.shape[0])

  @classmethod
  def allocate(cls, runs: Sequence[tuple[int, int]], log_ns) -> tuple[MessageBatch, list[np.ndarray]]:
    """An unfilled batch of runs [(rows k, record width w)], in row order,
    and a (k, w) uint8 view of each run's records for the encoder to write."""
    log_ns = np.asarray(log_ns, dtype=np.int64).reshape(-1)
    n = sum(k for k, _ in runs)
    if len(runs) == 1:  # one layout (the common case): the batch is one (n, w) array
      w = runs[0][1]
      buf = np.empty(n * w, np.uint8)
      batch = cls(buf, np.arange(n, dtype=np.int64) * w, np.full(n, w - RECORD_HEADER, np.int64), log_ns, w)
      return batch, [buf.reshape(n, w)]
    widths = np.repeat(np.array([w for _, w in runs], np.int64), [k for k, _ in runs])
    starts = np.zeros(n, np.int64)
    np.cumsum(widths[:-1], out=starts[1:])
    buf = np.empty(int(widths.sum()), np.uint8)
    views, at = [], 0
    for k, w in runs:
      views.append(buf[at : at + k * w].reshape(k, w))
      at += k * w
    return cls(buf, starts, widths - RECORD_HEADER, log_ns, None), views

  @classmethod
  def of(cls, payloads: Sequence[bytes], log_ns) -> MessageBatch:
    """A batch of payloads encoded elsewhere (one /scene, /limits or /metrics message)."""
    log_ns = np.asarray(log_ns, dtype=np.int64).reshape(len(payloads))
    if len(payloads) == 1:  # /scene, /limits at every flush: no joins, no cumsum
      (p,) = payloads
      buf = np.empty(RECORD_HEADER + len(p), np.uint8)  # the header: fill_headers' to write
      buf[RECORD_HEADER:] = np.frombuffer(p, np.uint8)
      return cls(buf, np.zeros(1, np.int64), np.array([len(p)], np.int64), log_ns, None)
    sizes = np.array([len(p) for p in payloads], np.int64)
    starts = np.zeros(len(payloads), np.int64)
    np.cumsum(sizes[:-1] + RECORD_HEADER, out=starts[1:])
    hole = bytes(RECORD_HEADER)
    buf = np.frombuffer(b"".join(hole + bytes(p) for p in payloads), np.uint8).copy()
    return cls(buf, starts, sizes, log_ns, None)

  def fill_headers(self, channel_id: int, first_sequence: int) -> None:
    """Write every record's header: channel ``channel_id``, sequences
    first_sequence, first_sequence + 1, ..., log time = publish time = log_ns."""
    n = len(self)
    if n <= _FEW:  # a /scene, /limits or /control batch: struct is cheaper than NumPy calls
      for i, (at, size, t) in enumerate(zip(self.starts.tolist(), self.sizes.tolist(), self.log_ns.tolist())):
        _PACK.pack_into(
          self.buf.data,
          at,
          MESSAGE_OPCODE,
          size + RECORD_HEADER - 9,
          channel_id,
          first_sequence + i,
          t,
          t,
        )
      return
    seq = np.arange(first_sequence, first_sequence + n, dtype="<u4")
    if self.width is not None:  # one strided write per field, straight into the records
      rows = self.buf.reshape(n, self.width)
      w = self.width
      fields = _HEADER.fields
      assert fields is not None
      for name, value in (
        ("op", MESSAGE_OPCODE),
        ("length", self.sizes[0] + (RECORD_HEADER - 9)),  # the record's length after opcode and length
        ("channel", channel_id),
        ("sequence", seq),
        ("log", self.log_ns),
        ("publish", self.log_ns),
      ):
        dtype, offset = fields[name][:2]
        np.ndarray((n,), dtype=dtype, buffer=rows, offset=offset, strides=(w,))[...] = value
      return
    h = np.empty(n, _HEADER)
    h["op"] = MESSAGE_OPCODE
    h["length"] = self.sizes + (RECORD_HEADER - 9)
    h["channel"] = channel_id
    h["sequence"] = seq
    h["log"] = self.log_ns
    h["publish"] = self.log_ns
    self.buf[self.starts[:, None] + np.arange(RECORD_HEADER)] = h.view(np.uint8).reshape(n, RECORD_HEADER)

  def payloads(self, rows: np.ndarray | None = None) -> Sequence[bytes]:
    """The payloads (the encoded messages) of ``rows`` (indices; None: all) as bytes."""
    if self.width is not None:
      view = self.buf.reshape(len(self), self.width)
      return split_rows(view[:, RECORD_HEADER:] if rows is None else view[rows, RECORD_HEADER:])
    sel = range(len(self)) if rows is None else np.asarray(rows).tolist()
    starts, sizes, data = self.starts.tolist(), self.sizes.tolist(), self.buf.data
    return [bytes(data[starts[i] + RECORD_HEADER : starts[i] + RECORD_HEADER + sizes[i]]) for i in sel]


__all__ = ["MessageBatch", "RECORD_HEADER", "split_rows"]
