"""The exact run record inside a log: Arrow IPC blocks, one per rate per flush.

The writer stores the record's columns (:data:`twsbr_mj.sim.record.COLUMNS`)
exactly, as the rows it flushes, in MCAP attachments named
``record/<rate>/<first row>`` (media type :data:`MEDIA_TYPE`): each is one
Arrow IPC stream holding one record batch, a column per record column
(fixed-size lists for vector columns), units and meanings in the field
metadata, the first row's index in the schema metadata. Any Arrow reader
(pyarrow, polars, DuckDB) opens a block; :func:`assemble` puts them back
into a :class:`~twsbr_mj.sim.record.RunRecord`, vectorised (no Python per row).

Attachments sit outside MCAP's chunks, so the reader finds them through the
summary's attachment index (or, in a ``.part`` with no summary, by walking
the top-level records) without decompressing the viewer messages.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pyarrow as pa
import pyarrow.ipc

from twsbr_mj.sim import record
from twsbr_mj.sim.record import RATES, RunRecord, RunSettings

MEDIA_TYPE = "application/vnd.apache.arrow.stream"
PREFIX = "record/"
_ARROW = {"f8": pa.float64(), "i1": pa.int8(), "i4": pa.int32(), "?": pa.bool_()}


def block_name(rate: str, first_row: int) -> str:
  return f"{PREFIX}{rate}/{first_row:012d}"


def parse_name(name: str) -> tuple[str, int] | None:
  """(rate, first row) of a block's attachment name, None for another attachment."""
  if not name.startswith(PREFIX):
    return None
  rate, _, first = name[len(PREFIX) :].partition("/")
  if rate not in RATES or not first.isdigit():
    return None
  return rate, int(first)


def arrow_schema(settings: RunSettings, rate: str) -> pa.Schema:
  """The Arrow schema of one rate's blocks (present columns only)."""
  fields = []
  for c in record.columns_at(rate):
    if not c.present(settings):
      continue
    t = _ARROW[c.dtype]
    w = c.width(settings)
    if c.parts or c.width_setting:
      t = pa.list_(t, w)
    meta = {"unit": c.unit or ", ".join(p.unit for p in c.parts), "doc": c.doc}
    if c.parts:
      meta["parts"] = ",".join(p.name for p in c.parts)
    fields.append(pa.field(c.name, t, nullable=False, metadata=meta))
  return pa.schema(fields)


# the end of an Arrow IPC stream: continuation marker, then a zero length
_EOS = b"\xff\xff\xff\xff\x00\x00\x00\x00"


def _array(field: pa.Field, data: np.ndarray) -> pa.Array:
  """``data`` (rows of a record buffer) as an Arrow array of ``field``'s type,
  on the buffer's own memory (no copy; booleans are bit-packed)."""
  n = data.shape[0]
  if pa.types.is_fixed_size_list(field.type):
    child = field.type.value_type
    values = pa.Array.from_buffers(child, data.size, [None, pa.py_buffer(np.ascontiguousarray(data))])
    return pa.Array.from_buffers(field.type, n, [None], children=[values])
  if pa.types.is_boolean(field.type):
    return pa.Array.from_buffers(field.type, n, [None, pa.py_buffer(np.packbits(data, bitorder="little"))])
  return pa.Array.from_buffers(field.type, n, [None, pa.py_buffer(np.ascontiguousarray(data))])


# (rate's columns: (name, dtype, row shape), rows) -> the record batch message's
# bytes before its body (continuation, length, flatbuffer metadata); or None
# where the body is not the columns' buffers back to back (see _batch_message)
_PREFIXES: dict[tuple, bytes | None] = {}
_UNKNOWN = object()
_ZEROS = bytes(8)


def _body(columns: list[np.ndarray]) -> list:
  """The buffers of a record batch body of non-nullable ``columns``: each
  column's values (booleans bit-packed, LSB first), zero-padded to a multiple
  of 8 bytes (Arrow IPC's alignment; no validity bitmaps, and a fixed-size
  list has no buffer of its own). Contiguous columns are the record's memory
  as it is."""
  parts: list = []
  for c in columns:
    data = np.packbits(c, bitorder="little") if c.dtype == np.bool_ else np.ascontiguousarray(c)
    parts.append(data)
    if data.nbytes % 8:
      parts.append(_ZEROS[: -data.nbytes % 8])
  return parts


def _batch_message(schema: pa.Schema, columns: list[np.ndarray]) -> list:
  """The record batch IPC message of ``columns`` (rows of the record's
  buffers, in schema order), as buffers to write one after the other.

  Its body is the columns' buffers back to back (:func:`_body`), and its
  metadata part depends only on the schema and the row count: it is taken
  once per row count from pyarrow's own serialisation (and the body checked
  against it), then the columns are written from the record's memory (the
  physics rows, all float64, not copied at all; the control rows' flags
  packed). Should pyarrow's body ever differ from :func:`_body`, the block is
  pyarrow's serialisation every time."""
  n = columns[0].shape[0]
  key = (tuple((f.name, c.dtype.str, c.shape[1:]) for f, c in zip(schema, columns)), n)
  prefix = _PREFIXES.get(key, _UNKNOWN)
  if isinstance(prefix, bytes):
    return [prefix, *_body(columns)]
  arrays = [_array(f, c) for f, c in zip(schema, columns)]
  message = pa.RecordBatch.from_arrays(arrays, schema=schema).serialize()
  if prefix is _UNKNOWN:
    prefix = None
    body = b"".join(memoryview(p).cast("B") for p in _body(columns))
    head = message.size - len(body)
    if head > 0 and message[head:].equals(pa.py_buffer(body)):
      prefix = message[:head].to_pybytes()
    _PREFIXES[key] = prefix
  return [message]


# (id of a rate's schema, rate, digits of the first row) -> (that schema, its
# message for some first row, where those digits are in it, checked): the
# message of another first row of as many digits is the same but for them
_SCHEMA_MESSAGES: dict[tuple, tuple[pa.Schema, bytes, int, bool]] = {}
_MAX_SCHEMAS = 64  # entries kept (a process logs many runs: two schemas each)


def _serialize(schema: pa.Schema, rate: str, start: int) -> bytes:
  return schema.with_metadata({"first_row": str(start), "rate": rate}).serialize().to_pybytes()


def _schema_message(schema: pa.Schema, rate: str, start: int) -> bytes:
  """The IPC schema message of ``schema`` with the metadata ``first_row`` =
  ``start`` and ``rate``: pyarrow's serialisation, made once per number of
  digits of ``start`` (the flatbuffer's layout depends only on the strings'
  lengths), then the digits written into a copy (checked against pyarrow
  once, at its first reuse; serialised every time if it ever differed)."""
  digits = str(start).encode()
  key = (id(schema), rate, len(digits))
  hit = _SCHEMA_MESSAGES.get(key)
  if hit is None or hit[0] is not schema:  # new, or another schema at a reused id
    message = _serialize(schema, rate, start)
    needle = len(digits).to_bytes(4, "little") + digits + b"\0"
    at = message.find(needle) + 4 if message.count(needle) == 1 else -1
    if len(_SCHEMA_MESSAGES) >= _MAX_SCHEMAS:
      _SCHEMA_MESSAGES.clear()
    _SCHEMA_MESSAGES[key] = (schema, message, at, False)
    return message
  _, message, at, checked = hit
  if at < 0:
    return _serialize(schema, rate, start)
  out = message[:at] + digits + message[at + len(digits) :]
  if not checked:
    real = _serialize(schema, rate, start)
    _SCHEMA_MESSAGES[key] = (schema, message, at if real == out else -1, True)
    return real
  return out


def encode_parts(
  rec: RunRecord, rate: str, start: int, stop: int, *, schema: pa.Schema | None = None
) -> list:
  """Rows [start, stop) of ``rate`` as one Arrow IPC stream, in its parts
  (schema message, record batch message, end of stream) for a writer to write
  one after the other: the physics rows are not copied at all
  (:func:`_batch_message`; ``schema``: the rate's :func:`arrow_schema`, if
  the caller keeps it across blocks)."""
  base = schema or arrow_schema(rec.settings, rate)
  columns = [rec.buffers[f.name][start:stop] for f in base]
  return [_schema_message(base, rate, start), *_batch_message(base, columns), _EOS]


def encode(rec: RunRecord, rate: str, start: int, stop: int, *, schema: pa.Schema | None = None) -> bytes:
  """Rows [start, stop) of ``rate`` as one Arrow IPC stream (:func:`encode_parts`, joined)."""
  return b"".join(encode_parts(rec, rate, start, stop, schema=schema))


def decode(data: bytes) -> tuple[str, int, dict[str, np.ndarray]]:
  """(rate, first row, column name -> array) of one block."""
  table = pa.ipc.open_stream(data).read_all()
  meta = table.schema.metadata or {}
  rate = meta.get(b"rate", b"").decode()
  first = int(meta.get(b"first_row", b"-1"))
  if rate not in RATES or first < 0:
    raise ValueError("not a twsbr record block (no rate/first_row metadata)")
  cols = {}
  for name in table.column_names:
    col = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
      w = col.type.list_size
      cols[name] = col.flatten().to_numpy(zero_copy_only=False).reshape(-1, w)
    else:
      cols[name] = col.to_numpy(zero_copy_only=False)
  return rate, first, cols


def assemble(
  settings: RunSettings, blocks: Iterable[bytes], *, n_phys: int | None = None, n_ctrl: int | None = None
) -> tuple[dict[str, np.ndarray], dict[str, int], list[tuple[int, int]]]:
  """The record's columns from its blocks.

  Args:
    n_phys, n_ctrl: the row counts the run ended with (None: up to the last
      row any block holds, as for a log cut short).
  Returns:
    (columns, rows per rate, physics gaps [(first, stop)) of row indices no
    block held; their values are the columns' initial values, NaN for floats).
  """
  decoded: dict[str, list[tuple[int, dict]]] = {r: [] for r in RATES}
  for data in blocks:
    rate, first, cols = decode(data)
    decoded[rate].append((first, cols))
  want = {record.PHYSICS: n_phys, record.CONTROL: n_ctrl}
  rows: dict[str, int] = {}
  for rate in RATES:
    ends = [first + len(next(iter(cols.values()))) for first, cols in decoded[rate] if cols]
    wanted = want[rate]
    rows[rate] = wanted if wanted is not None else max(ends, default=0)
  rec = RunRecord.allocate(settings, rows[record.PHYSICS], rows[record.CONTROL])
  covered = {r: np.zeros(rows[r], bool) for r in RATES}
  for rate in RATES:
    for first, cols in decoded[rate]:
      for name, a in cols.items():
        buf = rec.buffers.get(name)
        if buf is None:
          continue
        stop = min(first + a.shape[0], buf.shape[0])
        if stop > first:
          buf[first:stop] = a[: stop - first]
          covered[rate][first:stop] = True
  columns = {c.name: rec.buffers[c.name] for c in record.COLUMNS if c.name in rec.buffers}
  return columns, rows, _runs(~covered[record.PHYSICS])


def _runs(missing: np.ndarray) -> list[tuple[int, int]]:
  """[(first, stop)) of the runs of True in ``missing``."""
  if not missing.any():
    return []
  edges = np.flatnonzero(np.diff(np.concatenate([[0], missing.astype(np.int8), [0]])))
  return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]
