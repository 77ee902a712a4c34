"""Message schemas of the log and fast, lossless encoders for them.

The viewer channels ``/state`` and ``/control`` are derived from the run
record's declaration (:data:`twsbr_mj.sim.record.COLUMNS`); ``/limits`` is
declared here, ``/metrics`` follows the run's metrics. All are protobuf: a
double holds NaN and infinities exactly, JSON cannot, and Foxglove Studio
1.48's JSON-schema parser reads no nullable type (``["number", "null"]``).
``/tf`` uses Foxglove's well-known ``foxglove.FrameTransforms`` protobuf
schema.

Protobuf rows are encoded for a whole block at once with NumPy (doubles are
written as their 8 IEEE bytes, so values round-trip exactly); the writer only
makes one SDK call per message. A per-message Python encoder (the SDK's typed
messages) costs 7-14 us per message, more than a physics step: see
docs/logging.md for the measured figures.

Nothing here imports the MCAP or Foxglove libraries.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import struct
from collections.abc import Mapping, Sequence

import numpy as np
from google.protobuf import descriptor_pb2

from twsbr_mj.controllers.base import ControlStatus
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


def viewer_columns(rec, rate: str, rows) -> dict[str, np.ndarray]:
  """The viewer message columns (field name -> (n,) or (n, k) array) of
  ``rows`` (an index array or slice) of the record ``rec``: the writer's one
  mapping from the record to the viewer channels."""
  cols: dict[str, np.ndarray] = {}
  for c in record.columns_at(rate):
    buf = rec.buffers.get(c.name)
    if buf is None or c.viewer == "time":
      continue
    if c.viewer == "split" and c.parts:
      block = buf[rows]
      for j, p in enumerate(c.parts):
        cols[p.name] = block[:, j]
    else:
      cols[c.field_name] = buf[rows]
  for d in record.DERIVED:
    if d.rate == rate:
      cols[d.name] = record.derived_values(d.name, rec, rows)
  return cols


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
# the values written into fixed columns of an (n, width) uint8 array.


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


def varint(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Protobuf varints of (n,) integers: bytes (n, w) uint8 and lengths (n,).

  Negative values become 10-byte two's complement, as protobuf's int32/int64.
  """
  v = np.asarray(values).astype(np.int64).view(np.uint64)
  n = v.shape[0]
  out = np.empty((n, 10), np.uint8)
  length = np.ones(n, np.int64)
  for j in range(10):
    low = (v & np.uint64(0x7F)).astype(np.uint8)
    v = v >> np.uint64(7)
    more = v != 0
    out[:, j] = low | (more.astype(np.uint8) << 7)
    length += more
    if not more.any():
      return out[:, : j + 1], length
  return out, length


def _fixed(k: int, parts: Sequence) -> np.ndarray:
  """Rows of one layout: parts are bytes (the same in every row), (k,) or (k, m)
  float arrays (little-endian doubles) or (k, w) uint8 arrays. -> (k, width) uint8."""
  template = bytearray()
  columns = []
  for p in parts:
    if isinstance(p, (bytes, bytearray)):
      template += p
      continue
    a = np.asarray(p)
    if a.dtype == np.uint8:
      block = a
    else:
      block = np.ascontiguousarray(a, dtype="<f8").reshape(k, -1).view(np.uint8)
    columns.append((len(template), block))
    template += bytes(block.shape[1])
  buf = np.empty((k, len(template)), np.uint8)
  buf[:] = np.frombuffer(bytes(template), np.uint8)
  for offset, block in columns:
    buf[:, offset : offset + block.shape[1]] = block
  return buf


@functools.lru_cache(maxsize=64)
def _splitter(n: int, w: int) -> struct.Struct:
  return struct.Struct(f"{w}s" * n)


def _rows(buf: np.ndarray) -> Sequence[bytes]:
  """The rows of an (n, w) uint8 array as n bytes objects. One struct unpack
  makes them in C (10x a Python loop of slices); the formats are cached per
  shape, and a flush has one or two shapes."""
  n, w = buf.shape
  return _splitter(n, w).unpack(buf.tobytes()) if n else ()


def _by_lengths(lengths: np.ndarray) -> list[tuple[np.ndarray, tuple[int, ...]]]:
  """Rows grouped by their varint lengths: [(row indices, lengths)]; lengths (n, v)."""
  n, nv = lengths.shape
  if nv == 0:
    return [(np.arange(n), ())]
  key = lengths @ (11 ** np.arange(nv))  # varints are 1..10 bytes long
  first = key[0]
  if np.all(key == first):
    return [(np.arange(n), tuple(lengths[0].tolist()))]
  out = []
  for value in np.unique(key):
    idx = np.flatnonzero(key == value)
    out.append((idx, tuple(lengths[idx[0]].tolist())))
  return out


def _scatter(n: int, groups: list[tuple[np.ndarray, list[bytes]]]) -> list[bytes]:
  if len(groups) == 1:
    return groups[0][1]
  out: list[bytes] = [b""] * n
  for idx, msgs in groups:
    for i, m in zip(idx.tolist(), msgs):
      out[i] = m
  return out


def encode_protobuf(spec: MessageSpec, columns: Mapping[str, np.ndarray]) -> list[bytes]:
  """Encode n rows of ``spec``; one array per field present, (n,) or (n, count).

  Fields missing from ``columns`` (or a "doubles" field with 0 columns) are
  left out of the message.
  """
  n = None
  fields = []  # (field, column)
  for f in spec.fields:
    if f.name not in columns:
      continue
    col = np.asarray(columns[f.name])
    if n is None:
      n = col.shape[0]
    elif col.shape[0] != n:
      raise ValueError(f"column {f.name!r} has {col.shape[0]} rows, expected {n}")
    if f.kind == "doubles":
      k = col.shape[1] if col.ndim == 2 else 0
      if f.count and k != f.count:
        raise ValueError(f"column {f.name!r} must have shape (n, {f.count}), got {col.shape}")
      if k == 0:
        continue
    elif col.ndim != 1:
      raise ValueError(f"column {f.name!r} must have shape (n,), got {col.shape}")
    fields.append((f, col))
  if n is None:
    raise ValueError(f"no columns given for {spec.name}")
  varints = [varint(col.astype(np.int64)) for f, col in fields if f.kind in ("bool", "int32", "enum")]
  lengths = np.stack([ln for _, ln in varints], 1) if varints else np.zeros((n, 0), np.int64)
  groups = []
  for idx, widths in _by_lengths(lengths):
    k = idx.size
    whole = k == n
    parts: list = []
    v = 0
    for f, col in fields:
      rows = col if whole else col[idx]
      if f.kind == "double":
        parts += [_tag(f.number, _I64), rows]
      elif f.kind == "doubles":
        parts += [_tag(f.number, _LEN) + _uvarint(8 * col.shape[1]), rows]
      else:
        buf = varints[v][0]
        parts += [_tag(f.number, _VARINT), (buf if whole else buf[idx])[:, : widths[v]]]
        v += 1
    groups.append((idx, _rows(_fixed(k, parts))))
  return _scatter(n, groups)


@functools.lru_cache(maxsize=64)
def _tf_layout(frames: tuple[tuple[str, str], ...], ls: int, ln: int):
  """The byte layout of one FrameTransforms message whose timestamp varints
  are ``ls`` and ``ln`` bytes long: (template (w,) uint8, positions), the
  positions of its slots by kind (:func:`_tf_positions`), a slot being
  (offset, kind, frame j, component i) with kind "sec"/"nsec" (a varint of
  the group's length) or "tr"/"rot" (one little-endian double). Built once
  per layout; encoding then only copies columns into it."""
  stamp_size = 2 + ls + ln
  template = bytearray()
  slots = []

  def slot(kind, j, i, width):
    slots.append((len(template), kind, j, i))
    template.extend(bytes(width))

  for j, (parent, child) in enumerate(frames):
    p, c = parent.encode(), child.encode()
    size = 2 + stamp_size + 2 + len(p) + 2 + len(c) + 2 + 27 + 2 + 36
    template.extend(_tag(1, _LEN) + _uvarint(size))  # FrameTransforms.transforms[j]
    template.extend(_tag(1, _LEN) + _uvarint(stamp_size))  # .timestamp
    template.extend(_tag(1, _VARINT))
    slot("sec", j, 0, ls)
    template.extend(_tag(2, _VARINT))
    slot("nsec", j, 0, ln)
    template.extend(_tag(2, _LEN) + _uvarint(len(p)) + p + _tag(3, _LEN) + _uvarint(len(c)) + c)
    template.extend(_tag(4, _LEN) + _uvarint(27))  # .translation (3 doubles)
    for i in range(3):
      template.extend(_tag(i + 1, _I64))
      slot("tr", j, i, 8)
    template.extend(_tag(5, _LEN) + _uvarint(36))  # .rotation (4 doubles)
    for i in range(4):
      template.extend(_tag(i + 1, _I64))
      slot("rot", j, i, 8)
  return np.frombuffer(bytes(template), np.uint8), _tf_positions(slots, ls, ln)


def _tf_positions(slots, ls: int, ln: int) -> dict[str, np.ndarray]:
  """Byte positions in a message of each kind's slots, in slot order:
  "sec" (m ls,), "nsec" (m ln,) and "values" (56 m,): the doubles in the
  order frame j, translation x y z, rotation x y z w, which is the order of
  ``concatenate([tr, rot], axis=2)`` (n, m, 7) flattened per row. One fancy
  assignment per kind then fills every message of a group."""
  width = {"sec": ls, "nsec": ln, "tr": 8, "rot": 8}
  pos = {"sec": [], "nsec": [], "values": []}
  for off, kind, _, _ in slots:
    pos["values" if kind in ("tr", "rot") else kind].extend(range(off, off + width[kind]))
  return {k: np.asarray(v, dtype=np.intp) for k, v in pos.items()}


def encode_frame_transforms(
  log_ns: np.ndarray, frames: Sequence[tuple[str, str]], translations: np.ndarray, rotations: np.ndarray
) -> Sequence[bytes]:
  """foxglove.FrameTransforms messages, one per row.

  Args:
    log_ns: (n,) timestamps [ns] (stamped on every transform).
    frames: (parent, child) frame ids, m of them.
    translations: (n, m, 3) [m].
    rotations: (n, m, 4) quaternions in Foxglove's order x, y, z, w.
  """
  log_ns = np.asarray(log_ns, dtype=np.int64)
  n = log_ns.shape[0]
  frames = tuple((str(a), str(b)) for a, b in frames)
  m = len(frames)
  # (n, 56 m) bytes: per row the doubles of every frame, in the layout's order
  values = (
    np.ascontiguousarray(
      np.concatenate(
        [
          np.asarray(translations, dtype="<f8").reshape(n, m, 3),
          np.asarray(rotations, dtype="<f8").reshape(n, m, 4),
        ],
        axis=2,
      )
    )
    .view(np.uint8)
    .reshape(n, -1)
  )
  sec, sec_len = varint(log_ns // 1_000_000_000)
  nsec, nsec_len = varint(log_ns % 1_000_000_000)
  groups = []
  for idx, (ls, ln) in _by_lengths(np.stack([sec_len, nsec_len], 1)):
    whole = idx.size == n
    template, pos = _tf_layout(frames, ls, ln)
    buf = np.empty((idx.size, template.size), np.uint8)
    buf[:] = template
    rows = slice(None) if whole else idx
    buf[:, pos["values"]] = values[rows]
    buf[:, pos["sec"]] = np.tile(sec[rows, :ls], (1, m))  # the same stamp on every frame
    buf[:, pos["nsec"]] = np.tile(nsec[rows, :ln], (1, m))
    groups.append((idx, _rows(buf)))
  return _scatter(n, groups)


def encode(spec: MessageSpec, columns: Mapping[str, np.ndarray], encoding: str = "protobuf") -> list[bytes]:
  """n messages of ``spec`` (protobuf, the one encoding of the viewer channels)."""
  if encoding == "protobuf":
    return encode_protobuf(spec, columns)
  raise ValueError(f"scalar encoding must be 'protobuf', got {encoding!r}")
