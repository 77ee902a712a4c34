"""MCAP logging of a run: the only module that writes a log.

:class:`McapLogger` is an observer of :func:`twsbr_mj.sim.runner.run`::

    with McapLogger("run.mcap", robot=robot) as logger:
      rec = sim.run(robot, ctrl, sc, observers=[logger])

What a log holds (timestamps = simulation time, log_time = publish_time):

* the exact run record: attachments ``record/physics/<row>`` and
  ``record/control/<row>``, one Arrow block per rate per flush
  (:mod:`twsbr_mj.log.blocks`), read back by :mod:`twsbr_mj.log.reader`;
* the run's settings, provenance, parameters, final metrics and status as
  metadata records, and ``robot.xml``, ``config.json`` and the Foxglove layout
  as attachments;
* viewer channels derived from the record, for Foxglove:

======================  ==========================  ==================================
topic                   schema (encoding)           rate
======================  ==========================  ==================================
/state                  twsbr.State                 ``rate``: 500 Hz (default),
                                                    every physics step, "control"
                                                    or Hz
/control                twsbr.Control               control rate (every controller call)
/tf                     foxglove.FrameTransforms    ``tf_rate`` (default 100 Hz)
/scene                  foxglove.SceneUpdate        start, then with every flush
/limits                 twsbr.Limits                with /scene
/metrics                twsbr.Metrics               once, at the end
======================  ==========================  ==================================

Every channel is protobuf (a double keeps NaN and infinities; JSON cannot,
and Foxglove Studio 1.48 reads no nullable JSON-schema type), and every
channel has a ``units`` metadata entry. Metadata values are standard JSON
text (:mod:`twsbr_mj.log.metajson`). ``/state`` and ``/control`` fields come
from the record's declaration
(:data:`twsbr_mj.sim.record.COLUMNS`). The 3D view does not need every physics
step, so ``/tf`` is logged at ``tf_rate``.

How a flush is written (docs/logging.md, "What logging costs"): the viewer
messages of the rows that became final are encoded per channel in one
vectorised pass, as one :class:`~twsbr_mj.log.batch.MessageBatch` of MCAP
records, and the file takes each batch in one call
(:class:`~twsbr_mj.log.mcapfile.McapFile`: the Foxglove SDK's writer takes
one message per call and has no batch call); the exact blocks are Arrow
streams written from the record's own buffers. The channels also exist in a
foxglove context (:attr:`McapLogger.context`) for a live stream: a channel
there gets the same payloads, sliced from the same batches, and only while a
sink (a subscribed client) wants it.

Crash safety: the file is written as ``NAME.mcap.part`` (locked while written,
:mod:`twsbr_mj.log.lifecycle`; both names checked by
:mod:`twsbr_mj.core.outputs`: regular files only) and renamed to ``NAME.mcap``
by :meth:`close` once the run has finished. A file that cannot be written (a
full disk) does not stop the run: :attr:`McapLogger.write_error` says why and
the ``.part`` is kept. Rows are buffered for at most ``flush_every`` simulated
seconds, then written and flushed to the OS: a ``kill -9`` loses at most that
much (``twsbr recover`` restores the rest). A run that raises leaves the
``.part``, closed as valid MCAP. Signals are not the logger's business: the
caller stops the run (:mod:`twsbr_mj.sim.interrupt`).

Streaming (:mod:`twsbr_mj.log.live`): the file's cadence does not change with
a live server. Blocks, ``/scene`` and ``/limits`` follow ``flush_every`` as for
a file alone; with :attr:`McapLogger.stream_every` set and a viewer
subscribed (:attr:`McapLogger.has_viewers`), the viewer messages of the rows
final so far are also sent between flushes, at most every ``stream_every``
wall-clock seconds (a paced run then reaches the viewer within that; an
unpaced one is flushed sooner anyway). Those are the very messages the file
holds, with the same stamps; only their interleaving across channels in the
file follows the pushes. With ``stream_rates`` the stream's ``/state`` and
``/tf`` are channels of their own (metadata ``stream``, left out of the file;
the live server leaves out the file's): every message of the file's channel
at a multiple of 1/rate seconds, the same bytes and stamps.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import logging
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import foxglove
import mcap.writer as _mcap_writer
import numpy as np
from foxglove.messages import (
  Color,
  CubePrimitive,
  CylinderPrimitive,
  FrameTransforms,
  Pose,
  Quaternion,
  SceneEntity,
  SceneUpdate,
  SpherePrimitive,
  Vector3,
)

from twsbr_mj.core import outputs, validators
from twsbr_mj.log import blocks, metajson
from twsbr_mj.log import encoding as enc
from twsbr_mj.log.batch import MessageBatch
from twsbr_mj.log.layout import LAYOUT_FILE, build_layout, render
from twsbr_mj.log.lifecycle import PART_SUFFIX, LogWriteError, PartFile, part_path
from twsbr_mj.log.mcapfile import FileChannel, McapFile
from twsbr_mj.log.provenance import provenance
from twsbr_mj.log.scene import SceneModel, qpos_from_state
from twsbr_mj.sim import record

PROFILE = "twsbr"
TOPICS = {
  "tf": "/tf",
  "scene": "/scene",
  "state": "/state",
  "control": "/control",
  "limits": "/limits",
  "metrics": "/metrics",
}
ENCODINGS = ("protobuf",)
COMPRESSIONS = ("lz4", "zstd", None)
# the Header record's writer field
LIBRARY = f"twsbr-mj (twsbr_mj.log.mcapfile, {_mcap_writer.LIBRARY_IDENTIFIER})"
DEFAULT_TF_RATE = 100.0  # Hz
# the /state viewer channel's default rate: the exact record holds every physics
# step; Foxglove plots each signal at 2 ms (20x the control rate), which needs
# no more (benchmarks/logging_cost.py)
DEFAULT_VIEWER_RATE = 500.0  # Hz
# channel metadata key of a channel for the live stream only (not in the file):
# the stream's own /state and /tf at ``stream_rates`` (twsbr_mj.log.live)
STREAM_KEY = "stream"
# the viewer channels a stream may carry at a rate of its own (a subset of the file's)
STREAMED = ("state", "tf")

__all__ = [
  "McapLogger",
  "LogWriteError",
  "part_path",
  "PART_SUFFIX",
  "PROFILE",
  "TOPICS",
  "check_stream_rates",
]


def _ns(t: np.ndarray | float) -> np.ndarray:
  return np.rint(np.asarray(t, dtype=float) * 1e9).astype(np.int64)


def _each(log, messages, times) -> None:
  """log(message, time) for each pair, iterated in C (map into a zero-length
  deque): one SDK call per message (the SDK has no batch call) and no Python
  bytecode between them."""
  collections.deque(map(log, messages, times), maxlen=0)


def _strings(d: Mapping[str, Any]) -> dict[str, str]:
  """A metadata record's map: every value as exact, standard JSON text."""
  return {str(k): metajson.dumps(v) for k, v in d.items()}


def _nearest_decimation(hz: float, dt: float) -> int:
  """Physics steps between rows for about ``hz`` (at most the physics rate)."""
  return max(1, round(1.0 / (min(hz, 1.0 / dt) * dt)))


def check_stream_rates(rates: Mapping[str, float] | None) -> dict[str, float]:
  """The checked ``stream_rates`` option ({key in STREAMED: Hz}; None: {})."""
  if rates is None:
    return {}
  if not isinstance(rates, Mapping):
    raise validators.InputError(f"stream_rates must be a mapping {{channel: Hz}}, got {rates!r}")
  out = {}
  for key, hz in rates.items():
    key = validators.choice("stream_rates channel", key, STREAMED)
    out[key] = validators.positive(f"stream_rates[{key!r}]", hz, unit="Hz")
  return out


def _decimation(rate, dt: float, Ts: float) -> int:
  """Physics steps between logged viewer rows for ``rate``."""
  if rate == "viewer":
    return _nearest_decimation(DEFAULT_VIEWER_RATE, dt)
  if rate == "physics":
    return 1
  if rate == "control":
    return max(1, round(Ts / dt))
  hz = validators.positive("log rate", rate, unit="Hz")
  m = round(1.0 / (hz * dt))
  if m < 1 or abs(m * hz * dt - 1.0) > 1e-9:
    raise validators.InputError(
      f"log rate = {rate!r} Hz does not divide the physics rate {1 / dt:g} Hz (dt = {dt!r} s)"
    )
  return int(m)


@contextlib.contextmanager
def _same_topic_allowed():
  """The SDK warns (Python logging) of a second channel on a topic; the
  stream's own /state and /tf are on purpose."""
  log = logging.getLogger("foxglove.context")
  quiet = lambda r: "already exists in this context" not in r.getMessage()  # noqa: E731
  log.addFilter(quiet)
  try:
    yield
  finally:
    log.removeFilter(quiet)


class _NoFile:
  """The MCAP writer of a logger without a file (it only feeds its context's
  other sinks, e.g. the live WebSocket server of :mod:`twsbr_mj.log.live`)."""

  def write_metadata(self, *args, **kwargs) -> None:
    pass

  def attach(self, *args, **kwargs) -> None:
    pass

  def write(self, *args, **kwargs) -> None:
    pass

  def flush(self) -> None:
    pass

  def close(self) -> None:
    pass


class _Guarded:
  """The file's writer (:class:`~twsbr_mj.log.mcapfile.McapFile`), whose
  first failure (a full disk, a file size limit: an OSError; a RuntimeError
  from a writer library) is kept as one
  :class:`LogWriteError` line instead of ending the run: the writer is then
  closed and every later call does nothing (the channels, and a live stream
  on them, go on). The run's metrics are still computed and
  shown; the ``.part`` holds every chunk written before the failure, for
  ``twsbr recover``."""

  def __init__(self, writer, *, option: str, part: Path, fd: int | None):
    self._writer, self.option, self.part, self.fd = writer, option, part, fd
    self.error: LogWriteError | None = None

  def _call(self, method: str, /, *args, **kwargs) -> None:
    if self.error is not None:
      return
    try:
      getattr(self._writer, method)(*args, **kwargs)
    except (RuntimeError, OSError) as e:
      self._failed(e)

  def _failed(self, e: BaseException) -> None:
    reason = _os_reason(self.fd) or (e.strerror if isinstance(e, OSError) else None) or str(e)
    self.error = LogWriteError(
      f"cannot write {self.option} {outputs.quote(self.part)}: {reason}; what was written before is "
      f"kept there: twsbr recover {self.part}"
    )
    with contextlib.suppress(RuntimeError, OSError):
      self._writer.close()

  def write_metadata(self, *args, **kwargs) -> None:
    self._call("write_metadata", *args, **kwargs)

  def attach(self, *args, **kwargs) -> None:
    self._call("attach", *args, **kwargs)

  def write(self, *args, **kwargs) -> None:
    self._call("write", *args, **kwargs)

  def flush(self) -> None:
    self._call("flush")

  def close(self) -> None:
    self._call("close")


def _os_reason(fd: int | None) -> str | None:
  """The OS's reason a write to ``fd`` fails (a writer library's message may
  not give it): one byte written past the end and truncated away again; None
  if that byte could be written."""
  if fd is None:
    return None
  try:
    size = os.fstat(fd).st_size
    os.pwrite(fd, b"\0", size)
  except OSError as e:
    return e.strerror
  with contextlib.suppress(OSError):
    os.ftruncate(fd, size)
  return None


class McapLogger:
  """Writes one run to an MCAP file that Foxglove opens (3D robot, plots).

  Its channels also live in its own foxglove context (:attr:`context`): a
  sink on that context (the live server, :mod:`twsbr_mj.log.live`) receives
  the very messages the file holds.

  Args:
    path: final file name, normally NAME.mcap (written as NAME.mcap.part);
      None: no file, the viewer channels only (for live streaming).
    robot: the :class:`twsbr_mj.robot.mjmodel.RobotModel` being simulated.
    rate: rows of the ``/state`` viewer channel: "viewer" (default:
      DEFAULT_VIEWER_RATE, 500 Hz, as the nearest whole number of physics
      steps), "physics" (every physics step), "control" or Hz dividing the
      physics rate. The exact record is always stored whole, every step.
    tf_rate: [Hz] rate of the ``/tf`` frames of the 3D view (at most the
      physics rate; the nearest whole number of physics steps).
    scalar_encoding: "protobuf", the only one (the JSON encoding of earlier
      versions could not hold NaN and Foxglove 1.48 could not read it).
    flush_every: simulated seconds between flushes (and scene re-logs).
    seed: recorded in the metadata (the runs are deterministic; None if unused).
    extra: more metadata (str -> JSON-able), recorded as the "extra" record.
    compression: chunk compression: "lz4" (default), "zstd" or None.
    force: replace an existing regular NAME.mcap (refused otherwise, at
      once); anything there that is not a regular file is always refused.
    option: how ``path`` is named in messages (the CLI: "--log").
    context: the foxglove.Context for the channels (default: a new one, so
      runs in one process never mix); the live server passes its own.
    stream_rates: with a live server on ``context``: {"state" | "tf": Hz},
      the rates of the stream's own ``/state`` and ``/tf`` channels (the
      file's messages at multiples of their period, every one if the rate is
      at least the file's); a channel not named (or None): the stream carries
      the file's channel itself.
  """

  def __init__(
    self,
    path: str | os.PathLike | None,
    *,
    robot,
    rate: str | float = "viewer",
    tf_rate: float = DEFAULT_TF_RATE,
    scalar_encoding: str = "protobuf",
    flush_every: float = 1.0,
    seed: int | None = None,
    extra: Mapping[str, Any] | None = None,
    compression: str | None = "lz4",
    force: bool = False,
    context=None,
    stream_rates: Mapping[str, float] | None = None,
    option: str = "log",
  ):
    if path is not None and (not isinstance(path, (str, os.PathLike)) or not os.fspath(path)):
      raise LogWriteError(f"{option} must be a file name, got {path!r}")
    if scalar_encoding == "json":
      raise validators.InputError(
        "scalar_encoding = 'json' is no longer offered (JSON has no NaN "
        "and Foxglove 1.48 cannot read nullable JSON schemas): use "
        "'protobuf'"
      )
    self.encoding = validators.choice("scalar_encoding", scalar_encoding, ENCODINGS)
    self.flush_every = validators.seconds("flush_every", flush_every)
    self.tf_rate = validators.positive("tf_rate", tf_rate, unit="Hz")
    if compression not in COMPRESSIONS:
      raise validators.InputError(f"compression must be 'lz4', 'zstd' or None, got {compression!r}")
    self.robot = robot
    self.rate = rate
    self.seed = seed
    self.extra = dict(extra or {})
    self.dt = float(robot.timestep)
    _decimation(rate, self.dt, self.dt)  # a bad rate fails before any file exists
    self.stream_rates = check_stream_rates(stream_rates)
    self.scene = SceneModel(robot)
    self._frames = self.scene.frame_pairs
    self._rec: record.RunRecord | None = None
    self._closed = self._finished = False
    self._late_message: tuple | None = None  # (channel, bytes, stamp) the stream sends at close()
    self._done = {record.PHYSICS: 0, record.CONTROL: 0}  # rows written (blocks)
    self._sent = {record.PHYSICS: 0, record.CONTROL: 0}  # rows sent as viewer messages
    self._final = {record.PHYSICS: 0, record.CONTROL: 0}  # rows final so far
    self._last_flush_t = 0.0
    self._scene_due = False  # the next viewer rows start a chunk: /scene first
    self._scene_parts = None  # (the scene's entities, /limits) encoded: at the first /scene
    # streaming (set by twsbr_mj.log.live.LiveServer.follow): viewer messages
    # between flushes, at most every stream_every wall-clock seconds, while
    # has_viewers() (someone subscribed); None: with the flushes only
    self.stream_every: float | None = None
    self.has_viewers = None
    self._last_push = 0.0
    self.metrics: dict | None = None
    # called with each channel opened after the start (/metrics), before its
    # message goes out (at close(), after the run): a live server lets its
    # clients subscribe (twsbr_mj.log.live)
    self.on_new_channel = None
    self.written: Path | None = None

    self._ctx = context if context is not None else foxglove.Context()
    if path is None:
      self._file = None
      self.path = self.part = None
      self._writer = _NoFile()
      self._open_channels()
      return
    self._file = PartFile(path, force=force, option=option)
    self.path, self.part = self._file.path, self._file.part
    try:
      assert self._file.fd is not None
      mcap = McapFile(self._file.fd, profile=PROFILE, library=LIBRARY, compression=compression)
    except OSError as e:  # name the file
      self._file.release()
      raise LogWriteError(f"cannot write {option} {outputs.quote(self.part)}: {e.strerror or e}") from None
    self._writer = _Guarded(mcap, option=option, part=self.part, fd=self._file.fd)
    self._open_channels()

  @property
  def write_error(self) -> LogWriteError | None:
    """Why the file could not be written (a full disk, a file size limit, the
    final name taken by something else), or None. The run is not stopped by
    it: :meth:`close` then leaves NAME.mcap.part (every chunk written before
    the failure, for ``twsbr recover``) and returns its name."""
    return self._writer.error if isinstance(self._writer, _Guarded) else None

  @property
  def context(self):
    """The foxglove.Context of this run's channels."""
    return self._ctx

  # --- setup ------------------------------------------------------------------
  def _open_channels(self) -> None:
    """The viewer channels, each twice: in the file (:attr:`_file_ch`, key ->
    :class:`~twsbr_mj.log.mcapfile.FileChannel`) and in the foxglove context
    for a live stream (:attr:`_ch`, key -> foxglove.Channel; the stream's own
    /state and /tf as "stream_state", "stream_tf"). Same topics, schemas and
    metadata; the context's channels are created in the order the SDK's file
    writer used to see them."""
    ctx = self._ctx
    fds = enc.file_descriptor_set()
    self._ch: dict[str, Any] = {}
    self._file_ch: dict[str, FileChannel] = {}
    tf_meta = {"units": metajson.dumps(enc.TF_UNITS), "description": "world -> chassis -> wheel_l / wheel_r"}
    scene_meta = {
      "units": metajson.dumps(enc.SCENE_UNITS),
      "description": "robot and floor primitives, frame-locked",
    }
    tf_schema, scene_schema = FrameTransforms.get_schema(), SceneUpdate.get_schema()
    schemas = {
      "tf": (tf_schema.name, tf_schema.encoding, bytes(tf_schema.data)),
      "scene": (scene_schema.name, scene_schema.encoding, bytes(scene_schema.data)),
    }
    metas = {"tf": tf_meta, "scene": scene_meta}
    for key, spec in (("state", enc.STATE), ("control", enc.CONTROL), ("limits", enc.LIMITS)):
      schemas[key] = (spec.name, "protobuf", fds)
      metas[key] = {"units": enc.channel_units(spec), "description": spec.doc}

    def channel(key: str, metadata: dict):
      name, encoding, data = schemas[key]
      with _same_topic_allowed():  # the stream's own /state and /tf: a second one
        return foxglove.Channel(
          TOPICS[key],
          schema=foxglove.Schema(name=name, encoding=encoding, data=data),
          message_encoding="protobuf",
          context=ctx,
          metadata=metadata,
        )

    # the stream's own /state and /tf (the live server leaves out the file's);
    # decimations known at start()
    self._stream_every: dict[str, int] = {}
    for key, hz in self.stream_rates.items():
      meta = {**metas[key], STREAM_KEY: f"the log's {TOPICS[key]} at multiples of 1/{hz:g} s"}
      self._ch[f"stream_{key}"] = channel(key, meta)
    for key in ("tf", "scene", "state", "control", "limits"):
      self._ch[key] = channel(key, metas[key])
      self._file_ch[key] = FileChannel(TOPICS[key], "protobuf", schemas[key], metas[key])
    # channel.base: the SDK's raw entry points (log(bytes, log_time), has_sinks())
    self._sdk = {k: c.base for k, c in self._ch.items()}

  def _send(self, key: str, batch: MessageBatch, rows: np.ndarray | None = None) -> None:
    """``batch`` of channel ``key``: to the file whole, in one call; to the
    context's channel only if a sink wants it (a live client), as its
    payloads. ``rows``: the batch's physics rows, for the stream's own channel
    of ``key`` (the messages at multiples of its period)."""
    if not len(batch):
      return
    self._writer.write(self._file_ch[key], batch)
    sdk = self._sdk[key]
    if sdk.has_sinks():
      _each(sdk.log, batch.payloads(), batch.log_ns.tolist())
    own = self._sdk.get(f"stream_{key}")
    if own is not None and rows is not None and own.has_sinks():
      sel = np.flatnonzero(rows % self._stream_every[key] == 0)
      _each(own.log, batch.payloads(sel), batch.log_ns[sel].tolist())

  def log_options(self) -> dict:
    return {
      "rate": self.rate,
      "decimation": self._decimation,
      "tf_decimation": self._tf_decimation,
      "scalar_encoding": self.encoding,
      "flush_every": self.flush_every,
      "seed": self.seed,
      "record_media_type": blocks.MEDIA_TYPE,
    }

  def config(self) -> dict:
    """Everything needed to reproduce the run (the config.json attachment)."""
    s = self._rec.settings
    return {
      "params": dataclasses.asdict(self.robot.params),
      "options": dataclasses.asdict(self.robot.options),
      "settings": s.as_dict(),
      "log": self.log_options(),
      "seed": self.seed,
    }

  def _write_static_records(self) -> None:
    w = self._writer
    cfg = self.config()
    w.write_metadata("twsbr", _strings(provenance()))
    w.write_metadata("settings", _strings(cfg["settings"]))
    w.write_metadata("params", _strings(cfg["params"]))
    w.write_metadata("options", _strings(cfg["options"]))
    w.write_metadata("log", _strings(cfg["log"]))
    if self.extra:
      w.write_metadata("extra", _strings(self.extra))
    now = time.time_ns()
    for name, media, data in (
      ("robot.xml", "application/xml", self.robot.xml.encode()),
      ("config.json", "application/json", (metajson.dumps(cfg, indent=2) + "\n").encode()),
      (LAYOUT_FILE, "application/json", render(build_layout(v_supply=self._rec.settings.v_supply)).encode()),
    ):
      w.attach(log_time=0, create_time=now, name=name, media_type=media, data=data)

  # --- the Observer protocol -----------------------------------------------------
  def start(self, rec: record.RunRecord) -> None:
    if self._rec is not None:
      raise RuntimeError("McapLogger records one run; create a new logger for the next one")
    if abs(rec.settings.dt - self.dt) > 1e-15:
      raise ValueError(f"the run's dt {rec.settings.dt!r} differs from the robot's {self.dt!r}")
    self._rec = rec
    s = rec.settings
    self._decimation = _decimation(self.rate, s.dt, s.Ts)
    self._schemas = {rate: blocks.arrow_schema(s, rate) for rate in record.RATES}
    self._tf_decimation = _nearest_decimation(self.tf_rate, s.dt)
    file_every = {"state": self._decimation, "tf": self._tf_decimation}
    for key, hz in self.stream_rates.items():  # a multiple of the file's decimation
      m = file_every[key]
      self._stream_every[key] = max(1, round(_nearest_decimation(hz, s.dt) / m)) * m
    self._write_static_records()
    self._log_scene(0)

  def period(self, rec: record.RunRecord, period: record.Period) -> None:
    self._final[record.PHYSICS] = period.rows.stop
    self._final[record.CONTROL] = rec.n_ctrl
    t_end = period.rows.stop * rec.settings.dt
    if t_end - self._last_flush_t + rec.settings.Ts > self.flush_every + 1e-9:
      self._flush()
      self._last_flush_t = t_end
    elif self.stream_every is not None:
      now = time.perf_counter()
      if now - self._last_push >= self.stream_every and self.has_viewers():
        self._push()

  def finish(self, rec: record.RunRecord) -> None:
    self._final[record.PHYSICS] = rec.n_phys
    self._final[record.CONTROL] = rec.n_ctrl
    self._flush()
    m = self.metrics = rec.metrics()
    t_end = int(_ns(rec.end_time))
    spec = enc.metrics_spec(m)
    data = enc.file_descriptor_set((spec,), file=enc.METRICS_FILE)
    meta = {"units": enc.channel_units(spec), "description": spec.doc}
    ch = foxglove.Channel(
      TOPICS["metrics"],
      schema=foxglove.Schema(name=spec.name, encoding="protobuf", data=data),
      message_encoding="protobuf",
      context=self._ctx,
      metadata=meta,
    )
    message = enc.encode_metrics(spec, m)
    self._writer.write(
      FileChannel(TOPICS["metrics"], "protobuf", (spec.name, "protobuf", data), meta),
      MessageBatch.of([message], [t_end]),
    )
    if self.on_new_channel is None:
      ch.base.log(message, t_end)
    else:  # a live server's clients subscribe to the new channel first: in close(), not in the run
      self._late_message = (ch, message, t_end)
    self._writer.write_metadata("metrics", _strings(m))
    self._writer.write_metadata(
      "episode",
      _strings(
        {
          "status": rec.status.value,
          "message": rec.message,
          "end_time": rec.end_time,
          "n_phys": rec.n_phys,
          "n_ctrl": rec.n_ctrl,
        }
      ),
    )
    self._finished = True

  # --- writing ---------------------------------------------------------------------
  def _log_scene(self, t_ns: int) -> None:
    """/scene and /limits at t_ns [ns]: the same primitives and limits every
    time (encoded once per run, by the SDK), stamped anew."""
    if self._scene_parts is None:
      entities = [
        SceneEntity(frame_id=frame, id=frame, frame_locked=True, **lists)
        for frame, lists in self._scene_lists().items()
      ]
      self._scene_parts = (
        enc.scene_entity_bodies(SceneUpdate(entities=entities).encode()),
        self._limits_message(),
      )
    bodies, limits = self._scene_parts
    t = [int(t_ns)]
    self._send("scene", MessageBatch.of([enc.stamped_scene_update(bodies, int(t_ns))], t))
    self._send("limits", MessageBatch.of([limits], t))

  def _scene_lists(self) -> dict[str, dict[str, list]]:
    """frame -> {"cubes" | "cylinders" | "spheres": primitives} of the robot's scene."""
    by_frame: dict[str, dict[str, list]] = {}
    for p in self.scene.primitives:
      pose = Pose(
        position=Vector3(x=p.position[0], y=p.position[1], z=p.position[2]),
        orientation=Quaternion(
          x=p.orientation[0], y=p.orientation[1], z=p.orientation[2], w=p.orientation[3]
        ),
      )
      size = Vector3(x=p.size[0], y=p.size[1], z=p.size[2])
      color = Color(r=p.color[0], g=p.color[1], b=p.color[2], a=p.color[3])
      lists = by_frame.setdefault(p.frame, {"cubes": [], "cylinders": [], "spheres": []})
      if p.kind == "cube":
        lists["cubes"].append(CubePrimitive(pose=pose, size=size, color=color))
      elif p.kind == "cylinder":
        lists["cylinders"].append(
          CylinderPrimitive(pose=pose, size=size, bottom_scale=1.0, top_scale=1.0, color=color)
        )
      else:
        lists["spheres"].append(SpherePrimitive(pose=pose, size=size, color=color))
    return by_frame

  def _limits_message(self) -> bytes:
    """The /limits message of this run's settings (the same at every flush)."""
    s = self._rec.settings
    c = np.nan if s.u_limit is None else float(s.u_limit)
    p = (s.controller.get("settings") or {}).get("psi_limit")
    p = np.nan if not isinstance(p, (int, float)) or isinstance(p, bool) else float(p)
    return enc.encode(
      enc.LIMITS,
      {
        "supply_max": np.array([s.v_supply]),
        "supply_min": np.array([-s.v_supply]),
        "controller_max": np.array([c]),
        "controller_min": np.array([-c]),
        "psi_max": np.array([p]),
        "psi_min": np.array([-p]),
        "fall_max": np.array([s.psi_limit]),
        "fall_min": np.array([-s.psi_limit]),
      },
      self.encoding,
    )[0]

  def _push(self) -> None:
    """Send the viewer messages of the rows that became final since the last
    push (no blocks, no flush to the OS): the stream between two flushes."""
    self._last_push = time.perf_counter()
    self._push_physics(self._rec)
    self._push_control(self._rec)

  def _push_physics(self, rec: record.RunRecord) -> None:
    a, b = self._sent[record.PHYSICS], self._final[record.PHYSICS]
    if b > a:
      self._write_physics_viewer(rec, a, b)
      self._sent[record.PHYSICS] = b

  def _push_control(self, rec: record.RunRecord) -> None:
    a, b = self._sent[record.CONTROL], self._final[record.CONTROL]
    if b > a:
      self._send("control", enc.viewer_batch(rec, record.CONTROL, slice(a, b), _ns(rec.buffers["tc"][a:b])))
      self._sent[record.CONTROL] = b

  def _flush(self) -> None:
    """Write the rows that became final since the last flush: viewer messages
    (those not pushed yet), then the exact blocks (an attachment also closes
    the current chunk), then flush to the OS."""
    rec = self._rec
    if rec is None:
      return
    now = time.time_ns()
    self._push_physics(rec)
    a, b = self._done[record.PHYSICS], self._final[record.PHYSICS]
    if b > a:
      self._attach_block(rec, record.PHYSICS, a, b, a * rec.settings.dt, now)
      self._done[record.PHYSICS] = b
      self._scene_due = True  # the next chunk starts with the scene (seeking shows the robot)
    self._push_control(rec)
    a, b = self._done[record.CONTROL], self._final[record.CONTROL]
    if b > a:
      self._attach_block(rec, record.CONTROL, a, b, a * rec.settings.Ts, now)
      self._done[record.CONTROL] = b
    self._writer.flush()
    self._last_push = time.perf_counter()

  def _attach_block(self, rec, rate: str, a: int, b: int, t: float, now: int) -> None:
    """Rows a..b of ``rate`` as an exact Arrow block attachment (none without a
    file, or once the file could not be written)."""
    if self._file is None or self.write_error is not None:
      return
    self._writer.attach(
      log_time=int(_ns(t)),
      create_time=now,
      name=blocks.block_name(rate, a),
      media_type=blocks.MEDIA_TYPE,
      data=blocks.encode_parts(rec, rate, a, b, schema=self._schemas[rate]),
    )

  def _write_physics_viewer(self, rec: record.RunRecord, a: int, b: int) -> None:
    m = self._decimation
    rows = np.arange(-(-a // m) * m, b, m)
    t_all = rec.buffers["t"]
    if rows.size:
      sel = slice(int(rows[0]), b, m)  # every m-th row as a strided view of the record (no gather)
      ns = _ns(t_all[sel])
      if self._scene_due and ns[0] > 0:  # each flushed chunk starts with the scene
        self._log_scene(int(ns[0]))
        self._scene_due = False
      self._send("state", enc.viewer_batch(rec, record.PHYSICS, sel, ns), rows)
    q = self._tf_decimation
    tf_rows = np.arange(-(-a // q) * q, b, q)
    if tf_rows.size:
      qpos = rec.buffers.get("qpos")
      qp = (
        qpos[int(tf_rows[0]) : b : q]
        if qpos is not None
        else qpos_from_state(self.robot, rec.buffers["x"][tf_rows], rec.buffers["pos"][tf_rows])
      )
      tr, rot = self.scene.transforms(qp)
      ns = _ns(t_all[int(tf_rows[0]) : b : q])
      self._send("tf", enc.frame_transforms_batch(ns, self._frames, tr, rot), tf_rows)

  def close(self) -> Path:
    """Finish the file. After :meth:`finish` it is renamed to its final name;
    otherwise (the run raised, or the file could not be written:
    :attr:`write_error`) it stays NAME.mcap.part, holding every row that was
    final (a valid MCAP unless the writing failed). Returns the path written.
    Safe to call twice; a failure to write is kept in :attr:`write_error`,
    never raised."""
    if self._closed:
      return self.written
    self._closed = True
    try:
      try:
        self._flush()
        self._send_late_message()
      finally:
        self._writer.close()
      if self._file is not None:
        self.written = self.part
        if self._finished and self.write_error is None:
          try:
            self.written = self._file.commit()
          except LogWriteError as e:  # the final name was taken meanwhile: the .part is kept
            assert isinstance(self._writer, _Guarded)
            self._writer.error = e
    finally:
      if self._file is not None:
        self._file.release()
    return self.written

  def _send_late_message(self) -> None:
    """The stream's /metrics message, once its clients had the time to
    subscribe to its channel (opened by :meth:`finish`: the run's loop does
    not wait for a viewer's round trip, ``on_new_channel``)."""
    late, self._late_message = self._late_message, None
    if late is not None and self.on_new_channel is not None:
      ch, message, t_end = late
      self.on_new_channel(ch)
      ch.base.log(message, t_end)

  def __enter__(self) -> McapLogger:
    return self

  def __exit__(self, *exc) -> None:
    self.close()
