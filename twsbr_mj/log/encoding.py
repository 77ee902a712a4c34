"""Message schemas of the log and fast, lossless encoders for them.

The viewer channels ``/state`` and ``/control`` are derived from the run
record's declaration (:data:`twsbr_mj.sim.record.COLUMNS`); ``/limits`` is
declared here, ``/metrics`` follows the run's metrics. All are protobuf: a
double holds NaN and infinities exactly, JSON cannot, and Foxglove Studio
1.48's JSON-schema parser reads no nullable type (``["number", "null"]``).
``/tf`` uses Foxglove's well-known ``foxglove.FrameTransforms`` protobuf
schema.

Protobuf rows are encoded for a whole block at once with NumPy (doubles are
written as their 8 IEEE bytes, so values round-trip exactly), straight into a
:class:`~twsbr_mj.log.batch.MessageBatch` of MCAP records that the file
writer takes whole (no call per message). A per-message Python encoder (the SDK's typed
messages) costs 7-14 us per message, more than a physics step: see
docs/logging.md for the measured figures.

Nothing here imports the MCAP or Foxglove libraries.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from collections.abc import Mapping, Sequence

import numpy as np
from google.protobuf import descriptor_pb2

from twsbr_mj.controllers.base import ControlStatus
from twsbr_mj.log.batch import RECORD_HEADER, MessageBatch
from twsbr_mj.sim import record

PROTO_PACKAGE = "twsbr"
PROTO_FILE = "twsbr/log.proto"
ENUM_NAME = "ControlStatus"

# protobuf wire types
_VARINT, _I64, _LEN = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class Field:
  """One field of a scalar message.

  kind: "double", "bool", "int32", "int64", "string", "enum" (ControlStatus) or "doubles"
  (a packed repeated double of ``count`` values; ``count`` 0 = variable, given
  at encoding time).
  """

  name: str
  number: int
  kind: str
  unit: str
  doc: str
  count: int = 0


@dataclasses.dataclass(frozen=True)
class MessageSpec:
  name: str  # schema name, e.g. "twsbr.State"
  doc: str
  fields: tuple[Field, ...]

  @property
  def short_name(self) -> str:
    return self.name.split(".", 1)[1]

  def field(self, name: str) -> Field:
    for f in self.fields:
      if f.name == name:
        return f
    raise KeyError(name)

  def units(self) -> dict[str, str]:
    return {f.name: f.unit for f in self.fields}


def _viewer_fields(rate: str) -> tuple[Field, ...]:
  """The viewer message fields of one rate, in declaration order: a "split"
  column gives one double per part (or one scalar field), a "packed" column
  one repeated double, then the derived fields."""
  kinds = {"f8": "double", "?": "bool", "i4": "int32", "i1": "int32"}
  fields: list[Field] = []

  def add(name, kind, unit, doc, count=0):
    fields.append(Field(name, len(fields) + 1, kind, unit, doc, count))

  for c in record.columns_at(rate):
    if c.viewer == "time":
      continue
    if c.viewer == "split" and c.parts:
      for p in c.parts:
        add(p.name, kinds[c.dtype], p.unit, p.doc or c.doc)
    elif c.viewer == "packed":
      add(c.field_name, "doubles", c.unit, c.doc, len(c.parts))
    elif c.viewer == "enum":
      add(c.field_name, "enum", c.unit, c.doc)
    else:
      add(c.field_name, kinds[c.dtype], c.unit, c.doc)
  for d in record.DERIVED:
    if d.rate == rate:
      add(d.name, "double", d.unit, d.doc)
  return tuple(fields)


STATE = MessageSpec(
  "twsbr.State",
  "one physics-rate row of the run record (twsbr_mj.sim.record.COLUMNS): state, axle position, "
  "the voltages applied from this instant on, the output reference (and qpos)",
  _viewer_fields(record.PHYSICS),
)

CONTROL = MessageSpec(
  "twsbr.Control",
  "one controller call, control rate (twsbr_mj.sim.record.COLUMNS)",
  _viewer_fields(record.CONTROL),
)

VIEWER_SPECS = {record.PHYSICS: STATE, record.CONTROL: CONTROL}


def _viewer_columns(rec, rate: str, rows) -> tuple[dict[str, np.ndarray], dict[tuple[str, ...], np.ndarray]]:
  """:func:`viewer_columns`, and the (n, k) block of each split column of k
  > 1 doubles (its parts' names -> block), for :func:`protobuf_batch`."""
  cols: dict[str, np.ndarray] = {}
  split: dict[tuple[str, ...], np.ndarray] = {}
  for c in record.columns_at(rate):
    buf = rec.buffers.get(c.name)
    if buf is None or c.viewer == "time":
      continue
    if c.viewer == "split" and c.parts:
      block = buf[rows]
      for j, p in enumerate(c.parts):
        cols[p.name] = block[:, j]
      if len(c.parts) > 1 and block.dtype == np.float64:
        split[tuple(p.name for p in c.parts)] = block
    else:
      cols[c.field_name] = buf[rows]
  for d in record.DERIVED:
    if d.rate == rate:
      cols[d.name] = record.derived_values(d.name, rec, rows)
  return cols, split


def viewer_columns(rec, rate: str, rows) -> dict[str, np.ndarray]:
  """The viewer message columns (field name -> (n,) or (n, k) array) of
  ``rows`` (an index array or slice) of the record ``rec``: the writer's one
  mapping from the record to the viewer channels."""
  return _viewer_columns(rec, rate, rows)[0]


def viewer_batch(rec, rate: str, rows, log_ns) -> MessageBatch:
  """The viewer messages of ``rows`` of ``rec`` stamped ``log_ns`` (n,) [ns]:
  :func:`protobuf_batch` of :func:`viewer_columns` (the same bytes), each
  split column's doubles written in one strided copy."""
  cols, split = _viewer_columns(rec, rate, rows)
  return protobuf_batch(VIEWER_SPECS[rate], cols, log_ns, blocks=split)


LIMITS = MessageSpec(
  "twsbr.Limits",
  "voltage limits, logged with the scene (about once per simulated second)",
  (
    Field("supply_max", 1, "double", "V", "motor driver limit +v_supply"),
    Field("supply_min", 2, "double", "V", "motor driver limit -v_supply"),
    Field("controller_max", 3, "double", "V", "controller's own limit (NaN if none)"),
    Field("controller_min", 4, "double", "V", "controller's own lower limit (NaN if none)"),
    Field("psi_max", 5, "double", "rad", "the controller's pitch bound +psi_limit (MPC; NaN if none)"),
    Field("psi_min", 6, "double", "rad", "the controller's pitch bound -psi_limit (NaN if none)"),
    Field("fall_max", 7, "double", "rad", "the fall limit +psi_limit of the run (it ends there)"),
    Field("fall_min", 8, "double", "rad", "the fall limit -psi_limit of the run"),
  ),
)

SPECS: tuple[MessageSpec, ...] = (STATE, CONTROL, LIMITS)

METRICS_SCHEMA_NAME = "twsbr.Metrics"
METRICS_FILE = "twsbr/metrics.proto"

# units of the channels that are not twsbr.* messages (their metadata "units")
TF_UNITS = {
  "translation": "m",
  "rotation": "1 (unit quaternion x, y, z, w)",
  "timestamp": "s, ns (simulation time)",
}
SCENE_UNITS = {
  "pose.position": "m",
  "pose.orientation": "1 (unit quaternion x, y, z, w)",
  "size": "m",
  "color": "1 (RGBA in [0, 1])",
}

# metric name suffix -> unit; names are the keys of twsbr_mj.sim.metrics.record_metrics
_METRIC_UNITS = (
  ("_pct", "%"),
  ("_us", "us"),
  ("_s", "s"),
  ("_m", "m"),
  ("_time", "s"),
  ("_at", "s"),
  ("psi", "rad"),
  ("psi_ctrl", "rad"),
  ("theta", "rad"),
  ("phi", "rad"),
  ("_u", "V"),
  ("_u_cmd", "V"),
)


def metric_unit(name: str, value: object) -> str:
  """The unit of metric ``name`` (value ``value``): "" for text, "1" for counts
  and flags, else from the name's suffix (``_s`` seconds, ``_pct`` percent,
  ``_us`` microseconds, ``psi``/``theta``/``phi`` rad, ``_u`` volts)."""
  if isinstance(value, str):
    return ""
  if isinstance(value, (bool, int, np.bool_, np.integer)):
    return "1"
  for suffix, unit in _METRIC_UNITS:
    if name.endswith(suffix):
      return unit
  return "1"


def metrics_spec(metrics: Mapping[str, object]) -> MessageSpec:
  """The ``twsbr.Metrics`` message of a run's metrics (field per metric, in order):
  text -> string, flags -> bool, counts -> int64, numbers -> double (None -> NaN)."""
  fields = []
  for i, (k, v) in enumerate(metrics.items()):
    v = v.item() if isinstance(v, np.generic) else v
    if isinstance(v, str):
      kind = "string"
    elif isinstance(v, bool):
      kind = "bool"
    elif isinstance(v, int):
      kind = "int64"
    else:
      kind = "double"
    doc = "NaN if none" if v is None else ""
    fields.append(Field(str(k), i + 1, kind, metric_unit(str(k), v), doc))
  return MessageSpec(
    METRICS_SCHEMA_NAME,
    "final metrics of the run (twsbr_mj.sim.metrics."
    "record_metrics); exact values also in the 'metrics' metadata record",
    tuple(fields),
  )


def channel_units(spec: MessageSpec) -> str:
  """The channel metadata value "units": JSON text {field: unit}."""
  return json.dumps(spec.units())


# --- schemas -----------------------------------------------------------------


def file_descriptor_set(specs: Sequence[MessageSpec] = SPECS, *, file: str = PROTO_FILE) -> bytes:
  """A serialised FileDescriptorSet holding ``specs`` (default: every fixed twsbr
  message, with the ControlStatus enum; protobuf schema data)."""
  fd = descriptor_pb2.FileDescriptorProto(name=file, package=PROTO_PACKAGE, syntax="proto3")
  F = descriptor_pb2.FieldDescriptorProto
  types = {
    "double": F.TYPE_DOUBLE,
    "doubles": F.TYPE_DOUBLE,
    "bool": F.TYPE_BOOL,
    "int32": F.TYPE_INT32,
    "int64": F.TYPE_INT64,
    "string": F.TYPE_STRING,
    "enum": F.TYPE_ENUM,
  }
  if any(f.kind == "enum" for spec in specs for f in spec.fields):
    enum = fd.enum_type.add(name=ENUM_NAME)
    for member in ControlStatus:
      enum.value.add(name=f"{member.name}", number=int(member))
  for spec in specs:
    msg = fd.message_type.add(name=spec.short_name)
    for f in spec.fields:
      fp = msg.field.add(
        name=f.name,
        number=f.number,
        type=types[f.kind],
        label=F.LABEL_REPEATED if f.kind == "doubles" else F.LABEL_OPTIONAL,
        json_name=f.name,
      )
      if f.kind == "enum":
        fp.type_name = f".{PROTO_PACKAGE}.{ENUM_NAME}"
      if f.kind == "doubles":
        fp.options.packed = True
  return descriptor_pb2.FileDescriptorSet(file=[fd]).SerializeToString()


def encode_metrics(spec: MessageSpec, metrics: Mapping[str, object]) -> bytes:
  """The one ``twsbr.Metrics`` message of ``metrics`` (:func:`metrics_spec`):
  doubles bit for bit (NaN and infinities kept, None as NaN)."""
  from google.protobuf import descriptor_pool, message_factory

  fds = descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set((spec,), file=METRICS_FILE))
  pool = descriptor_pool.DescriptorPool()
  pool.Add(fds.file[0])
  cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(spec.name))
  msg = cls()
  for f in spec.fields:
    v = metrics[f.name]
    v = v.item() if isinstance(v, np.generic) else v
    setattr(msg, f.name, math.nan if v is None and f.kind == "double" else v)
  return msg.SerializeToString()


# --- vectorised protobuf -----------------------------------------------------
#
# Rows of one message type differ only in the lengths of their varints (and of
# the Timestamp inside a FrameTransform). Rows are grouped by those lengths;
# within a group every row has the same byte layout: a constant template with
# the values written into fixed columns of a (k, RECORD_HEADER + width) uint8
# array, each row the room for its MCAP record header and then the message
# (:class:`~twsbr_mj.log.batch.MessageBatch`). Doubles are written straight
# into their columns through a strided float64 view of the array (one copy per
# field, no temporaries).


def _uvarint(value: int) -> bytes:
  out = bytearray()
  while True:
    b = value & 0x7F
    value >>= 7
    out.append(b | (0x80 if value else 0))
    if not value:
      return bytes(out)


def _tag(number: int, wire: int) -> bytes:
  return _uvarint((number << 3) | wire)


# a varint of v is j + 1 bytes long for 2^(7 j) <= v < 2^(7 (j + 1)) (v as uint64)
_VARINT_LIMITS = np.array([1 << (7 * j) for j in range(1, 10)], dtype=np.uint64)
_SEVENS = np.arange(0, 70, 7, dtype=np.uint64)


def varint(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Protobuf varints of (n,) integers: bytes (n, w) uint8 and lengths (n,),
  w the longest (a row's bytes past its length are 0).

  Negative values become 10-byte two's complement, as protobuf's int32/int64.
  All rows at once: their lengths from the thresholds, their 7-bit groups by
  one broadcast shift, the continuation bits by one comparison.
  """
  v = np.asarray(values).astype(np.int64).view(np.uint64)
  if v.size and v.max() < 0x80:  # one byte each (flags, status, small counts): the byte is the value
    return v.astype(np.uint8)[:, None], np.ones(v.shape[0], np.intp)
  length = np.searchsorted(_VARINT_LIMITS, v, side="right") + 1
  w = int(length.max()) if v.size else 1
  out = ((v[:, None] >> _SEVENS[:w]) & np.uint64(0x7F)).astype(np.uint8)
  out |= (np.arange(w) < (length - 1)[:, None]).view(np.uint8) << 7
  return out, length


def _doubles(buf: np.ndarray, offset: int, count: int, stride: int = 8) -> np.ndarray:
  """A (k, count) little-endian float64 view of ``count`` doubles per row of
  the (k, w) uint8 array ``buf``, the first at byte ``offset``, ``stride``
  bytes apart (unaligned: numpy copies into it all the same)."""
  k, w = buf.shape
  return np.ndarray((k, count), dtype="<f8", buffer=buf, offset=offset, strides=(w, stride))


# (spec name, fields present with their value counts, varint lengths) -> layout
_LAYOUTS: dict[tuple, tuple[np.ndarray, tuple[tuple[int, int, str, int], ...]]] = {}


def _layout(spec: MessageSpec, present: tuple[tuple[int, int], ...], widths: tuple[int, ...]):
  """The record layout of ``spec`` rows with the fields ``present`` ((index
  in spec.fields, count of a "doubles" field or 0), in field order) and
  varints of lengths ``widths``: (template (w,) uint8, RECORD_HEADER bytes of
  room first; slots (offset, index in ``present``, kind, values or bytes)).
  Built once per layout (a run has one or two), so encoding a batch is only
  the copies into it."""
  key = (spec.name, present, widths)
  hit = _LAYOUTS.get(key)
  if hit is not None:
    return hit
  template = bytearray(RECORD_HEADER)
  slots = []
  v = 0
  for j, (i, count) in enumerate(present):
    f = spec.fields[i]
    if f.kind == "double":
      template += _tag(f.number, _I64)
      slots.append((len(template), j, "f8", 1))
      template += bytes(8)
    elif f.kind == "doubles":
      template += _tag(f.number, _LEN) + _uvarint(8 * count)
      slots.append((len(template), j, "f8", count))
      template += bytes(8 * count)
    else:
      template += _tag(f.number, _VARINT)
      slots.append((len(template), j, "varint", widths[v]))
      template += bytes(widths[v])
      v += 1
  out = np.frombuffer(bytes(template), np.uint8), tuple(slots)
  _LAYOUTS[key] = out
  return out


def _runs(lengths: np.ndarray) -> list[tuple[int, int, tuple[int, ...]]]:
  """The maximal runs of consecutive rows whose varints have the same lengths
  (so the same layout): [(first row, stop, lengths)]; lengths (n, v). A
  flush's /tf has three (the row on a whole second has a 1-byte nsec, the
  rows from 0.27 s on a 5-byte one), /state one."""
  n, nv = lengths.shape
  if n == 0:
    return []
  if nv == 0:
    return [(0, n, ())]
  bounds = [0, *(np.flatnonzero((lengths[1:] != lengths[:-1]).any(axis=1)) + 1).tolist(), n]
  return [(a, b, tuple(lengths[a].tolist())) for a, b in zip(bounds[:-1], bounds[1:])]


def _no_times(n: int) -> np.ndarray:
  return np.zeros(n, np.int64)


_GROUPS: dict[tuple, dict[int, tuple[tuple[str, ...], int]]] = {}


def _grouped(slots, present_names: tuple[str, ...], groups: tuple[tuple[str, ...], ...]) -> dict:
  """{slot index s: (names, k)} where slots s..s+k-1 are the double fields
  ``names`` (one of ``groups``), in order, 9 bytes apart (one tag byte each):
  one strided copy of their (n, k) block writes them all. Found once per
  layout."""
  key = (slots, present_names, groups)
  hit = _GROUPS.get(key)
  if hit is not None:
    return hit
  out = {}
  for s, (offset, j, kind, size) in enumerate(slots):
    if kind != "f8" or size != 1:
      continue
    for names in groups:
      k = len(names)
      if tuple(present_names[j : j + k]) == names and all(
        s + i < len(slots) and slots[s + i][:4] == (offset + 9 * i, j + i, "f8", 1) for i in range(k)
      ):
        out[s] = (names, k)
  _GROUPS[key] = out
  return out


def protobuf_batch(
  spec: MessageSpec,
  columns: Mapping[str, np.ndarray],
  log_ns=None,
  *,
  blocks: Mapping[tuple[str, ...], np.ndarray] | None = None,
) -> MessageBatch:
  """n rows of ``spec`` as one :class:`MessageBatch` stamped ``log_ns`` (n,)
  [ns] (None: 0); one array per field present, (n,) or (n, count).

  Fields missing from ``columns`` (or a "doubles" field with 0 columns) are
  left out of the message. ``blocks``: {consecutive double fields' names:
  (n, k) array of their columns}, the same values as ``columns`` holds,
  written in one copy where the fields lie 9 bytes apart (the parts of a
  record column: :func:`viewer_batch`).
  """
  n = None
  present = []  # (field index, count)
  cols = []  # the field's column: doubles as they are, varint fields as (bytes (n, w), lengths)
  for i, f in enumerate(spec.fields):
    col = columns.get(f.name)
    if col is None:
      continue
    col = np.asarray(col)
    if n is None:
      n = col.shape[0]
    elif col.shape[0] != n:
      raise ValueError(f"column {f.name!r} has {col.shape[0]} rows, expected {n}")
    count = 0
    if f.kind == "doubles":
      count = col.shape[1] if col.ndim == 2 else 0
      if f.count and count != f.count:
        raise ValueError(f"column {f.name!r} must have shape (n, {f.count}), got {col.shape}")
      if count == 0:
        continue
    elif col.ndim != 1:
      raise ValueError(f"column {f.name!r} must have shape (n,), got {col.shape}")
    present.append((i, count))
    cols.append(varint(col) if f.kind in ("bool", "int32", "enum") else col)
  if n is None:
    raise ValueError(f"no columns given for {spec.name}")
  varints = [c[1] for c in cols if isinstance(c, tuple)]
  lengths = np.stack(varints, 1) if varints else np.zeros((n, 0), np.int64)
  key = tuple(present)
  runs = [(a, b, _layout(spec, key, widths)) for a, b, widths in _runs(lengths)]
  batch, views = MessageBatch.allocate(
    [(b - a, lay[0].size) for a, b, lay in runs], _no_times(n) if log_ns is None else log_ns
  )
  names = tuple(spec.fields[i].name for i, _ in present) if blocks else ()
  for buf, (a, b, (template, slots)) in zip(views, runs):
    buf[:] = template
    grouped = _grouped(slots, names, tuple(blocks)) if blocks else {}
    skip = 0
    for s, (offset, j, kind, size) in enumerate(slots):
      if skip:
        skip -= 1
        continue
      c = cols[j]
      if s in grouped:
        group, k = grouped[s]
        _doubles(buf, offset, k, 9)[...] = blocks[group][a:b]
        skip = k - 1
      elif kind == "f8":
        _doubles(buf, offset, size)[...] = c[a:b].reshape(b - a, size)
      else:
        buf[:, offset : offset + size] = c[0][a:b, :size]
  return batch


def encode_protobuf(spec: MessageSpec, columns: Mapping[str, np.ndarray]) -> list[bytes]:
  """n rows of ``spec`` as n protobuf messages (:func:`protobuf_batch`'s payloads)."""
  return list(protobuf_batch(spec, columns).payloads())


@dataclasses.dataclass(frozen=True)
class _TfLayout:
  """The byte layout of one FrameTransforms record (header room + message)
  whose timestamp varints are ``ls`` and ``ln`` bytes long: the template and
  its frame groups, each (first frame's offsets of its sec and nsec varints,
  of its first translation double and of its first rotation double, frames
  in the group, bytes from one frame's transform to the next). Consecutive
  frames whose slots lie the same distance apart (``chassis -> wheel_l``,
  ``chassis -> wheel_r``: names of the same lengths) are one group, written
  by one strided copy per field (the doubles of a Vector3 or Quaternion are 9 bytes apart: a tag
  byte, then 8)."""

  template: np.ndarray
  ls: int
  ln: int
  groups: tuple[tuple[int, int, int, int, int, int], ...]


@functools.lru_cache(maxsize=64)
def _tf_layout(frames: tuple[tuple[str, str], ...], ls: int, ln: int) -> _TfLayout:
  """Built once per layout; encoding then only copies columns into it."""
  stamp_size = 2 + ls + ln
  template = bytearray(RECORD_HEADER)
  at: dict[str, list[int]] = {"sec": [], "nsec": [], "tr": [], "rot": [], "start": []}

  def slot(kind, width):
    at[kind].append(len(template))
    template.extend(bytes(width))

  for parent, child in frames:
    p, c = parent.encode(), child.encode()
    size = 2 + stamp_size + 2 + len(p) + 2 + len(c) + 2 + 27 + 2 + 36
    at["start"].append(len(template))
    template.extend(_tag(1, _LEN) + _uvarint(size))  # FrameTransforms.transforms[j]
    template.extend(_tag(1, _LEN) + _uvarint(stamp_size))  # .timestamp
    template.extend(_tag(1, _VARINT))
    slot("sec", ls)
    template.extend(_tag(2, _VARINT))
    slot("nsec", ln)
    template.extend(_tag(2, _LEN) + _uvarint(len(p)) + p + _tag(3, _LEN) + _uvarint(len(c)) + c)
    template.extend(_tag(4, _LEN) + _uvarint(27))  # .translation (3 doubles)
    for i in range(3):
      template.extend(_tag(i + 1, _I64))
      slot("tr", 8) if i == 0 else template.extend(bytes(8))
    template.extend(_tag(5, _LEN) + _uvarint(36))  # .rotation (4 doubles)
    for i in range(4):
      template.extend(_tag(i + 1, _I64))
      slot("rot", 8) if i == 0 else template.extend(bytes(8))
  at["start"].append(len(template))
  slots = list(zip(at["sec"], at["nsec"], at["tr"], at["rot"]))
  groups, j = [], 0
  while j < len(frames):  # a group: every slot the same step past the previous frame's
    step = at["start"][j + 1] - at["start"][j]
    k = j + 1
    while k < len(frames) and all(b - a == step for a, b in zip(slots[k - 1], slots[k])):
      k += 1
    groups.append((*slots[j], k - j, step))
    j = k
  return _TfLayout(np.frombuffer(bytes(template), np.uint8), ls, ln, tuple(groups))


def _strided(buf: np.ndarray, dtype: str, offset: int, shape: tuple[int, ...], strides: tuple[int, ...]):
  """A view of ``shape`` (rows first) into the (k, w) uint8 array ``buf``, at
  byte ``offset`` of each row, ``strides`` bytes apart past the rows'."""
  return np.ndarray(
    (buf.shape[0], *shape), dtype=dtype, buffer=buf, offset=offset, strides=(buf.shape[1], *strides)
  )


def frame_transforms_batch(
  log_ns: np.ndarray, frames: Sequence[tuple[str, str]], translations: np.ndarray, rotations: np.ndarray
) -> MessageBatch:
  """foxglove.FrameTransforms messages, one per row, as one :class:`MessageBatch`.

  Args:
    log_ns: (n,) timestamps [ns] (stamped on every transform, and the log time).
    frames: (parent, child) frame ids, m of them.
    translations: (n, m, 3) [m].
    rotations: (n, m, 4) quaternions in Foxglove's order x, y, z, w.
  """
  log_ns = np.asarray(log_ns, dtype=np.int64)
  n = log_ns.shape[0]
  frames = tuple((str(a), str(b)) for a, b in frames)
  m = len(frames)
  tr = np.asarray(translations, dtype=float).reshape(n, m, 3)
  rot = np.asarray(rotations, dtype=float).reshape(n, m, 4)
  sec, sec_len = varint(log_ns // 1_000_000_000)
  nsec, nsec_len = varint(log_ns % 1_000_000_000)
  runs = [(a, b, _tf_layout(frames, ls, ln)) for a, b, (ls, ln) in _runs(np.stack([sec_len, nsec_len], 1))]
  batch, views = MessageBatch.allocate([(b - a, lay.template.size) for a, b, lay in runs], log_ns)
  for buf, (a, b, lay) in zip(views, runs):
    buf[:] = lay.template
    s, ns_ = sec[a:b, None, : lay.ls], nsec[a:b, None, : lay.ln]  # the same stamp on every frame
    j = 0
    for at_sec, at_nsec, at_tr, at_rot, g, step in lay.groups:
      _strided(buf, "u1", at_sec, (g, lay.ls), (step, 1))[...] = s
      _strided(buf, "u1", at_nsec, (g, lay.ln), (step, 1))[...] = ns_
      _strided(buf, "<f8", at_tr, (g, 3), (step, 9))[...] = tr[a:b, j : j + g]
      _strided(buf, "<f8", at_rot, (g, 4), (step, 9))[...] = rot[a:b, j : j + g]
      j += g
  return batch


def encode_frame_transforms(
  log_ns: np.ndarray, frames: Sequence[tuple[str, str]], translations: np.ndarray, rotations: np.ndarray
) -> list[bytes]:
  """foxglove.FrameTransforms messages, one per row (:func:`frame_transforms_batch`'s payloads)."""
  return list(frame_transforms_batch(log_ns, frames, translations, rotations).payloads())


def _check_encoding(encoding: str) -> None:
  if encoding != "protobuf":
    raise ValueError(f"scalar encoding must be 'protobuf', got {encoding!r}")


def encode(spec: MessageSpec, columns: Mapping[str, np.ndarray], encoding: str = "protobuf") -> list[bytes]:
  """n messages of ``spec`` (protobuf, the one encoding of the viewer channels)."""
  _check_encoding(encoding)
  return encode_protobuf(spec, columns)


def encode_batch(
  spec: MessageSpec, columns: Mapping[str, np.ndarray], log_ns, encoding: str = "protobuf"
) -> MessageBatch:
  """n messages of ``spec`` stamped ``log_ns`` (n,) [ns], as one :class:`MessageBatch`."""
  _check_encoding(encoding)
  return protobuf_batch(spec, columns, log_ns)


# --- /scene: the same entities at every flush, stamped anew --------------------


def _read_uvarint(data: bytes, at: int) -> tuple[int, int]:
  """(value, offset after it) of the varint at ``data[at]``."""
  value = shift = 0
  while True:
    b = data[at]
    at += 1
    value |= (b & 0x7F) << shift
    shift += 7
    if not b & 0x80:
      return value, at


def scene_entity_bodies(unstamped: bytes) -> list[bytes]:
  """The entities of an encoded ``foxglove.SceneUpdate`` whose entities have
  no timestamp (only field 2, ``entities``): each entity's own bytes."""
  out, at = [], 0
  while at < len(unstamped):
    tag, at = _read_uvarint(unstamped, at)
    if tag != (2 << 3) | _LEN:
      raise ValueError(f"not a SceneUpdate of entities only (tag {tag})")
    size, at = _read_uvarint(unstamped, at)
    out.append(unstamped[at : at + size])
    at += size
  return out


def stamped_scene_update(bodies: Sequence[bytes], t_ns: int) -> bytes:
  """The ``foxglove.SceneUpdate`` of the entities ``bodies``
  (:func:`scene_entity_bodies`), each stamped ``t_ns`` [ns]: the
  SceneEntity's timestamp is its field 1, written first (the SDK's encoder
  writes fields in number order, and a set timestamp even when it is 0: two
  bytes), so the entity is its timestamp, then its other fields as they
  were. Built once per flush from cached bytes instead of SDK objects."""
  sec, nsec = divmod(int(t_ns), 1_000_000_000)
  stamp = (_tag(1, _VARINT) + _uvarint(sec) if sec else b"") + (
    _tag(2, _VARINT) + _uvarint(nsec) if nsec else b""
  )
  head = _tag(1, _LEN) + _uvarint(len(stamp)) + stamp
  out = bytearray()
  for body in bodies:
    out += _tag(2, _LEN) + _uvarint(len(head) + len(body)) + head + body
  return bytes(out)
