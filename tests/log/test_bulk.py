"""A flush's viewer messages built in bulk (issue 26), checked against
independent references: the bytes of the per-message encoders of the version
before (frozen digests), google.protobuf's own serialiser, the Foxglove SDK's
own encoders, pyarrow's IPC stream writer and mcap's reader."""

import hashlib
import os

import numpy as np
import pyarrow as pa
import pytest
from foxglove.messages import (
  Color,
  CubePrimitive,
  FrameTransform,
  FrameTransforms,
  Pose,
  Quaternion,
  SceneEntity,
  SceneUpdate,
  Timestamp,
  Vector3,
)
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.log import blocks
from twsbr_mj.log import encoding as enc
from twsbr_mj.log.batch import MessageBatch
from twsbr_mj.log.mcapfile import FileChannel, McapFile
from twsbr_mj.log.writer import McapLogger
from twsbr_mj.sim import record, scenarios
from twsbr_mj.sim import runner as sim

FRAMES = [("world", "chassis"), ("chassis", "wheel_l"), ("chassis", "wheel_r")]


def _inputs():
  """Synthetic rows with NaN, infinities, -0.0, subnormals, negative and
  10-byte varints, and timestamps of every varint length (whole seconds
  interleaved): the same arrays the digests below were computed from."""
  rng = np.random.default_rng(26)
  n = 257
  st = {}
  for f in enc.STATE.fields:
    st[f.name] = rng.normal(size=(n, 9)) if f.kind == "doubles" else rng.normal(size=n)
  st["theta"][:4] = [np.nan, np.inf, -np.inf, 0.0]
  st["psi"][:2] = [-0.0, 5e-324]
  ct = {}
  for f in enc.CONTROL.fields:
    if f.kind == "doubles":
      ct[f.name] = rng.normal(size=(n, f.count or 2))
    elif f.kind == "bool":
      ct[f.name] = rng.integers(0, 2, n).astype(bool)
    elif f.kind == "enum":
      ct[f.name] = rng.integers(0, 3, n)
    elif f.kind == "int32":
      ct[f.name] = rng.integers(-300, 70000, n).astype(np.int32)
    else:
      ct[f.name] = rng.normal(size=n)
  ns = np.concatenate(
    [[0, 1, 127, 128, 999_999_999, 1_000_000_000], rng.integers(0, 300 * 10**9, n - 6)]
  ).astype(np.int64)
  ns.sort()
  ns[::7] = (ns[::7] // 10**9) * 10**9
  tr = rng.normal(size=(n, 3, 3))
  rot = rng.normal(size=(n, 3, 4))
  tr[5] = 0.0
  return st, ct, ns, tr, rot


def _digest(messages) -> str:
  return hashlib.sha256(b"".join(len(m).to_bytes(4, "little") + m for m in messages)).hexdigest()


# SHA-256 of the messages of _inputs() as the per-message encoders of the
# previous version (one bytes object per row, then one SDK call each) wrote them
BEFORE = {
  "state": "cc88b6d803ad912b61582c6d4f2debd202b64e8b9cb78186167e93fdd4d695e4",
  "state_without_qpos": "f82fe8454787ccc19bfa684653e221654582582b39b9c1f39f752fc81d68b348",
  "control": "f35453f470ec656119918c52f5ac0c368cb6ea2f2b78e9c68c35049a31cf3951",
  "tf": "be6d8bc9f6f18df95526a6d26cbf6ba1f3912e4637dfbcb0805659fedde07f3b",
}


def test_bulk_batches_hold_the_bytes_of_the_previous_encoders():
  st, ct, ns, tr, rot = _inputs()
  no_qpos = {k: v for k, v in st.items() if k != "qpos"}
  got = {
    "state": enc.encode_batch(enc.STATE, st, ns),
    "state_without_qpos": enc.encode_batch(enc.STATE, no_qpos, ns),
    "control": enc.encode_batch(enc.CONTROL, ct, ns),
    "tf": enc.frame_transforms_batch(ns, FRAMES, tr, rot),
  }
  for key, batch in got.items():
    assert _digest(batch.payloads()) == BEFORE[key], key
    assert batch.log_ns.tolist() == ns.tolist()
  # the list API is the batch's payloads
  assert _digest(enc.encode(enc.CONTROL, ct)) == BEFORE["control"]
  assert _digest(enc.encode_frame_transforms(ns, FRAMES, tr, rot)) == BEFORE["tf"]


def _message_class(name: str):
  fds = descriptor_pb2.FileDescriptorSet.FromString(enc.file_descriptor_set())
  pool = descriptor_pool.DescriptorPool()
  pool.Add(fds.file[0])
  return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


@pytest.mark.parametrize("spec", [enc.STATE, enc.CONTROL], ids=lambda s: s.name)
def test_batches_equal_protobufs_own_serialiser(spec):
  """Every value non-zero (proto3 leaves zero scalars out, this encoder writes
  them): then google.protobuf's serialiser, which writes fields in number
  order, must give the very same bytes, row by row."""
  st, ct, ns, _, _ = _inputs()
  cols = st if spec is enc.STATE else ct
  cols = {
    k: np.where(np.asarray(v) == 0, 3, v) if np.asarray(v).dtype != bool else np.ones_like(v)
    for k, v in cols.items()
  }
  cols = {
    k: np.where(np.isfinite(v), v, 2.5) if np.asarray(v).dtype.kind == "f" else v for k, v in cols.items()
  }
  cls = _message_class(spec.name)
  ours = enc.encode_batch(spec, cols, ns).payloads()
  for i in (0, 1, 7, 100, len(ns) - 1):
    msg = cls()
    for f in spec.fields:
      v = cols[f.name][i]
      if f.kind == "doubles":
        getattr(msg, f.name).extend(v.tolist())
      else:
        setattr(msg, f.name, v.item())
    assert ours[i] == msg.SerializeToString(), (spec.name, i)


# the robot's frames, and frames whose transforms are as long but whose
# names are not (so their slots are not the same distance apart), and more
FRAME_SETS = [
  FRAMES,
  [("ab", "cdef"), ("abc", "def"), ("abcd", "ef"), ("ab", "cdef"), ("ab", "cdef")],
  [("w", "a"), ("w", "b"), ("world", "chassis"), ("w", "c")],
]


@pytest.mark.parametrize("frames", FRAME_SETS, ids=["robot", "same-length", "mixed"])
def test_frame_transforms_batch_equals_the_sdks_bytes(frames):
  """Non-zero stamps and values (the SDK leaves zero fields out): byte for
  byte the SDK's own FrameTransforms encoding, rows of two varint layouts;
  frames written in groups of the same layout or alone."""
  rng = np.random.default_rng(5)
  ns = np.array([1_000_000_007, 1_010_000_000 + 3, 3_600_123_456_789, 2_000_000_001])
  n, m = ns.size, len(frames)
  tr = rng.normal(size=(n, m, 3))
  ro = rng.normal(size=(n, m, 4))
  ours = enc.frame_transforms_batch(ns, frames, tr, ro).payloads()
  for i in range(n):
    stamp = Timestamp(int(ns[i] // 10**9), int(ns[i] % 10**9))
    sdk = FrameTransforms(
      transforms=[
        FrameTransform(
          timestamp=stamp,
          parent_frame_id=p,
          child_frame_id=c,
          translation=Vector3(x=tr[i, j, 0], y=tr[i, j, 1], z=tr[i, j, 2]),
          rotation=Quaternion(x=ro[i, j, 0], y=ro[i, j, 1], z=ro[i, j, 2], w=ro[i, j, 3]),
        )
        for j, (p, c) in enumerate(frames)
      ]
    ).encode()
    assert ours[i] == sdk, i


def test_scene_update_stamped_from_cached_bytes_equals_the_sdks():
  """/scene is the SDK's encoding of the entities once, stamped anew per
  flush from bytes: equal to the SDK's encoding with the stamp, at every
  varint length of sec and nsec (0 included)."""
  pose = Pose(position=Vector3(x=0.1, y=0.0, z=-0.3), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
  cube = CubePrimitive(pose=pose, size=Vector3(x=1.0, y=2.0, z=0.5), color=Color(r=1.0, g=0.5, b=0.0, a=1.0))

  def update(stamp=None):
    kw = {} if stamp is None else {"timestamp": stamp}
    return SceneUpdate(
      entities=[
        SceneEntity(frame_id=f, id=f, frame_locked=True, cubes=[cube] * k, **kw)
        for k, f in enumerate(("chassis", "wheel_l", "world"), 1)
      ]
    ).encode()

  bodies = enc.scene_entity_bodies(update())
  assert len(bodies) == 3
  for t in (0, 1, 999_999_999, 1_000_000_000, 1_002_000_000, 130 * 10**9 + 5, 3_600_000_000_000):
    sdk = update(Timestamp(t // 10**9, t % 10**9))
    assert enc.stamped_scene_update(bodies, t) == sdk, t


def _file(tmp_path, batches, **kw):
  """An MCAP file of McapFile holding ``batches`` [(channel key, batch)]."""
  path = tmp_path / "f.mcap"
  fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL)
  try:
    f = McapFile(fd, profile="twsbr", library="test", **kw)
    schema = ("twsbr.State", "protobuf", enc.file_descriptor_set())
    chans = {k: FileChannel(f"/{k}", "protobuf", schema, {"k": k}) for k, _ in batches}
    for i, (k, b) in enumerate(batches):
      f.write(chans[k], b)
      if i == 1:
        f.attach(log_time=5, create_time=6, name="a", media_type="x/y", data=[b"ab", memoryview(b"cd")])
        f.write_metadata("m", {"a": "b"})
    f.close()
  finally:
    os.close(fd)
  return path


@pytest.mark.parametrize("compression", ["lz4", "zstd", None])
def test_mcap_file_of_batches_reads_back_through_mcaps_reader(tmp_path, compression):
  """Batches of one layout and of several (records of different lengths),
  written in bulk, read back through mcap's reader with every CRC checked:
  the same payloads, stamps, per-channel sequences from 1, indexes and
  statistics."""
  st, ct, ns, tr, rot = _inputs()
  batches = [
    ("state", enc.encode_batch(enc.STATE, st, ns)),
    ("tf", enc.frame_transforms_batch(ns, FRAMES, tr, rot)),  # several layouts
    ("state", enc.encode_batch(enc.STATE, {k: v[:9] for k, v in st.items()}, ns[:9] + 1)),
    ("scene", MessageBatch.of([b"", b"xyz"], [3, 2])),
  ]
  path = _file(tmp_path, batches, compression=compression, chunk_size=50_000)
  with open(path, "rb") as fh:
    reader = make_reader(fh, validate_crcs=True)
    summary = reader.get_summary()
    got = _messages_by_topic(reader)
    atts = list(reader.iter_attachments())
    meta = list(reader.iter_metadata())
  want: dict[str, list] = {}
  for k, b in batches:
    rows = want.setdefault(f"/{k}", [])
    rows += [(len(rows) + i + 1, t, t, p) for i, (t, p) in enumerate(zip(b.log_ns.tolist(), b.payloads()))]
  for topic in want:  # the reader gives each chunk's messages in index (time) order
    assert sorted(got[topic], key=lambda r: r[0]) == want[topic], topic
  counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
  assert counts == {t: len(v) for t, v in want.items()}
  assert summary.statistics.message_count == sum(len(v) for v in want.values())
  assert summary.statistics.message_start_time == 0 and summary.statistics.message_end_time == int(ns.max())
  assert len(summary.chunk_indexes) >= 3 and all(
    c.compression == (compression or "") for c in summary.chunk_indexes
  )
  assert [(a.name, a.log_time, a.create_time, a.media_type, a.data) for a in atts] == [
    ("a", 5, 6, "x/y", b"abcd")
  ]
  assert [(m.name, m.metadata) for m in meta] == [("m", {"a": "b"})]


def _pyarrow_stream(rec, rate, a, b) -> bytes:
  """Rows a..b of ``rate`` through pyarrow's own arrays and stream writer."""
  schema = blocks.arrow_schema(rec.settings, rate).with_metadata({"first_row": str(a), "rate": rate})
  arrays = []
  for f in schema:
    data = rec.buffers[f.name][a:b]
    flat = pa.array(data.reshape(-1))
    arrays.append(
      pa.FixedSizeListArray.from_arrays(flat, data.shape[1]) if data.ndim == 2 else pa.array(data)
    )
  sink = pa.BufferOutputStream()
  with pa.ipc.new_stream(sink, schema) as w:
    w.write_batch(pa.RecordBatch.from_arrays(arrays, schema=schema))
  return sink.getvalue().to_pybytes()


@pytest.mark.parametrize("rate", [record.PHYSICS, record.CONTROL])
def test_arrow_block_parts_are_pyarrows_own_stream(robot, rate):
  """A block is written as its IPC messages, made from the record's buffers
  (a physics block's rows not copied at all, its message's metadata taken
  once per row count): the bytes of pyarrow's own stream writer, for the
  first block of a row count and the ones after it."""
  sc = scenarios.load("pulse").with_changes(duration=0.7)
  rec = sim.run(robot, LQRController(robot.params, Ts=0.1), sc)
  n = rec.n_phys if rate == record.PHYSICS else rec.n_ctrl
  third = n // 3
  for a, b in ((0, third), (third, 2 * third), (2 * third, n), (1, n)):
    want = _pyarrow_stream(rec, rate, a, b)
    assert blocks.encode(rec, rate, a, b) == want, (a, b)
    parts = blocks.encode_parts(rec, rate, a, b)
    assert b"".join(bytes(memoryview(p).cast("B")) for p in parts) == want
    first, got = blocks.decode(want)[1:]
    assert first == a and all(np.array_equal(got[k], rec.buffers[k][a:b]) for k in got)


def test_a_logs_messages_are_the_bulk_encoders_of_its_record(robot, tmp_path):
  """A log's /state, /tf and /control: the encoders' messages of the record's
  rows (every message, its stamp and its channel's sequence), which the tests
  above tie to protobuf's, the SDK's and the previous version's bytes."""
  path = tmp_path / "r.mcap"
  sc = scenarios.load("pulse").with_changes(duration=2.3)
  with McapLogger(path, robot=robot, tf_rate=50.0) as lg:
    rec = sim.run(robot, LQRController(robot.params, Ts=0.1), sc, observers=[lg])
  with open(path, "rb") as fh:
    got: dict[str, list] = {}
    for _, ch, m in make_reader(fh, validate_crcs=True).iter_messages(log_time_order=False):
      got.setdefault(ch.topic, []).append((m.sequence, m.log_time, m.data))
  ns = lambda t: np.rint(np.asarray(t) * 1e9).astype(np.int64)  # noqa: E731
  rows = np.arange(0, rec.n_phys, lg._decimation)
  state = enc.encode(enc.STATE, enc.viewer_columns(rec, record.PHYSICS, rows))
  assert got["/state"] == list(zip(range(1, rows.size + 1), ns(rec.buffers["t"][rows]).tolist(), state))
  ctrl = enc.encode(enc.CONTROL, enc.viewer_columns(rec, record.CONTROL, slice(0, rec.n_ctrl)))
  assert got["/control"] == list(
    zip(range(1, rec.n_ctrl + 1), ns(rec.buffers["tc"][: rec.n_ctrl]).tolist(), ctrl)
  )
  tf_rows = np.arange(0, rec.n_phys, lg._tf_decimation)
  tr, rot = lg.scene.transforms(rec.buffers["qpos"][tf_rows])
  tf = enc.encode_frame_transforms(ns(rec.buffers["t"][tf_rows]), lg.scene.frame_pairs, tr, rot)
  assert got["/tf"] == list(zip(range(1, tf_rows.size + 1), ns(rec.buffers["t"][tf_rows]).tolist(), tf))


def _messages_by_topic(reader) -> dict[str, list]:
  """topic -> [(sequence, log_time, publish_time, data)] of mcap's reader, in file order."""
  msgs: dict[str, list] = {}
  for _, ch, m in reader.iter_messages(log_time_order=False):
    msgs.setdefault(ch.topic, []).append((m.sequence, m.log_time, m.publish_time, m.data))
  return msgs


def _contents(path):
  """What mcap's reader sees in a file: messages per topic, channels with
  their schemas, statistics and per-chunk (start, end, uncompressed size,
  message index entries)."""
  with open(path, "rb") as fh:
    reader = make_reader(fh, validate_crcs=True)
    s = reader.get_summary()
    msgs = _messages_by_topic(reader)
  chans = {
    c.id: (
      c.topic,
      c.message_encoding,
      c.metadata,
      c.schema_id,
      s.schemas[c.schema_id].name,
      s.schemas[c.schema_id].data,
    )
    for c in s.channels.values()
  }
  chunks = [
    (c.message_start_time, c.message_end_time, c.uncompressed_size, sorted(c.message_index_offsets))
    for c in s.chunk_indexes
  ]
  return msgs, chans, s.statistics, chunks


def test_a_file_of_batches_holds_what_the_sdks_own_writer_writes(tmp_path):
  """The same messages, flushed the same way, through the Foxglove SDK's MCAP
  writer (one call per message) and through McapFile (one per batch): the
  same channels and schemas (ids in order of first use), messages, stamps,
  sequences, statistics, and chunks of the same spans and sizes (the records
  inside laid out alike)."""
  import foxglove
  from foxglove.mcap import MCAPCompression, MCAPWriteOptions

  st, ct, ns, tr, rot = _inputs()
  fds = enc.file_descriptor_set()
  tf_schema = FrameTransforms.get_schema()
  specs = {
    "/state": ("twsbr.State", "protobuf", fds),
    "/tf": (tf_schema.name, tf_schema.encoding, bytes(tf_schema.data)),
    "/control": ("twsbr.Control", "protobuf", fds),
  }
  half = slice(0, 130), slice(130, None)
  flushes = [
    [
      ("/state", enc.encode_batch(enc.STATE, {k: v[r] for k, v in st.items()}, ns[r])),
      ("/tf", enc.frame_transforms_batch(ns[r], FRAMES, tr[r], rot[r])),
      ("/control", enc.encode_batch(enc.CONTROL, {k: v[r] for k, v in ct.items()}, ns[r])),
    ]
    for r in half
  ]
  ctx = foxglove.Context()
  sdk = foxglove.open_mcap(
    tmp_path / "sdk.mcap",
    context=ctx,
    writer_options=MCAPWriteOptions(
      compression=MCAPCompression.Lz4, profile="twsbr", chunk_size=4 << 20, compression_threads=0
    ),
  )
  chans = {
    t: foxglove.Channel(
      t,
      schema=foxglove.Schema(name=n, encoding=e, data=d),
      message_encoding="protobuf",
      context=ctx,
      metadata={"units": t},
    )
    for t, (n, e, d) in specs.items()
  }
  fd = os.open(tmp_path / "ours.mcap", os.O_WRONLY | os.O_CREAT | os.O_EXCL)
  try:
    ours = McapFile(fd, profile="twsbr", library="test", compression="lz4")
    files = {t: FileChannel(t, "protobuf", spec, {"units": t}) for t, spec in specs.items()}
    for batches in flushes:
      for topic, b in batches:
        for data, t in zip(b.payloads(), b.log_ns.tolist()):
          chans[topic].base.log(data, t)
        ours.write(files[topic], b)
      sdk.flush()
      ours.flush()
    sdk.close()
    ours.close()
  finally:
    os.close(fd)
  a, b = _contents(tmp_path / "sdk.mcap"), _contents(tmp_path / "ours.mcap")
  assert a[0] == b[0] and sum(len(v) for v in a[0].values()) == 3 * len(ns)
  assert a[1] == b[1]
  assert a[2] == b[2]
  assert a[3] == b[3] and len(a[3]) == 2


def test_split_columns_written_as_blocks_hold_the_same_bytes():
  """The parts of a record column (x: theta..dphi, ...) written as one
  strided copy of their block: the previous encoders' bytes (digests above),
  for contiguous, strided and gathered blocks."""
  st, ct, ns, _, _ = _inputs()
  groups = [
    ("theta", "psi", "dtheta", "dpsi", "phi", "dphi"),
    ("x", "y"),
    ("v_l", "v_r"),
    ("theta_ref", "psi_ref", "phi_ref"),
  ]
  wide = {g: np.repeat(np.column_stack([st[k] for k in g]), 3, axis=0) for g in groups}
  picks = (lambda w: w[::3], lambda w: np.ascontiguousarray(w[::3]), lambda w: w[np.arange(0, w.shape[0], 3)])
  for pick in picks:
    blocks_ = {g: pick(w) for g, w in wide.items()}
    cols = dict(st)
    for g, b in blocks_.items():
      cols.update({k: b[:, j] for j, k in enumerate(g)})
    batch = enc.protobuf_batch(enc.STATE, cols, ns, blocks=blocks_)
    assert _digest(batch.payloads()) == BEFORE["state"]
  u = np.column_stack([ct["v_l"], ct["v_r"]])
  batch = enc.protobuf_batch(enc.CONTROL, ct, ns, blocks={("v_l", "v_r"): u})
  assert _digest(batch.payloads()) == BEFORE["control"]


@pytest.mark.parametrize("rate", [record.PHYSICS, record.CONTROL])
def test_viewer_batch_is_the_encoder_of_the_viewer_columns(robot, rate):
  """What the writer encodes (:func:`viewer_batch`: split columns as blocks,
  rows as a strided view or an index array): the bytes of protobuf_batch of
  viewer_columns, field by field."""
  sc = scenarios.load("pulse").with_changes(duration=0.7)
  rec = sim.run(robot, LQRController(robot.params, Ts=0.1), sc)
  n = rec.n_phys if rate == record.PHYSICS else rec.n_ctrl
  spec = enc.VIEWER_SPECS[rate]
  for rows in (slice(0, n), slice(1, n, 4), np.arange(3, n, 5), slice(n - 1, n)):
    ns = np.arange(len(range(n)[rows]) if isinstance(rows, slice) else rows.size, dtype=np.int64)
    want = enc.protobuf_batch(spec, enc.viewer_columns(rec, rate, rows), ns).payloads()
    assert list(enc.viewer_batch(rec, rate, rows, ns).payloads()) == list(want), rows


def test_schema_messages_are_pyarrows_for_every_first_row(robot):
  """A block's schema message, made once per number of digits of its first
  row and then reused with the digits written in: pyarrow's own, for first
  rows of 1 to 7 digits, each more than once."""
  sc = scenarios.load("pulse").with_changes(duration=0.3)
  rec = sim.run(robot, LQRController(robot.params, Ts=0.1), sc)
  for rate in record.RATES:
    schema = blocks.arrow_schema(rec.settings, rate)
    for start in (0, 7, 3, 10, 99, 42, 100, 2000, 4000, 99999, 123456, 1234567, 7654321, 0):
      want = schema.with_metadata({"first_row": str(start), "rate": rate}).serialize().to_pybytes()
      assert blocks._schema_message(schema, rate, start) == want, (rate, start)
