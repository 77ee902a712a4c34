"""Read a log back into the arrays the runner produced.

:func:`read_episode` returns a :class:`twsbr_mj.sim.Episode` equal to the one
the run returned (bit for bit, when the log was written at the physics rate:
doubles are stored as their 8 bytes or as repr-precision JSON); the metrics
recomputed from it equal the in-run metrics. :func:`read_log` also gives the
metadata, attachments, channel list and the metrics stored by the writer.

Complete files are read with ``mcap.reader.make_reader`` and the protobuf
(``mcap_protobuf.decoder.DecoderFactory``) and JSON decoders; a file without
summary is read linearly by the same reader; a file without footer (a
``.part`` left by a killed run) is read record by record up to the last
complete chunk (:mod:`twsbr_mj.log.recover`). Such a log has no "episode"
record: its status is INTERRUPTED and it ends at its last complete row.

Input that is not an MCAP log raises :class:`LogError` with a one-line message.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from twsbr_mj.analytic import STATE_NAMES

MCAP_MAGIC = b"\x89MCAP0\r\n"
SCALAR_TOPICS = ("/state", "/control")


class LogError(ValueError):
  """A file is not a readable twsbr MCAP log; the message says why in one line."""


def _decoder_factories():
  from mcap.decoder import DecoderFactory
  from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

  class JsonDecoderFactory(DecoderFactory):
    """Decodes channels with message encoding "json" (any schema) to dicts."""

    def decoder_for(self, message_encoding: str, schema) -> Optional[Callable[[bytes], Any]]:
      if message_encoding != "json":
        return None
      return json.loads

  return [ProtobufDecoderFactory(), JsonDecoderFactory()]


@dataclasses.dataclass
class ChannelInfo:
  topic: str
  schema_name: str
  schema_encoding: str
  message_encoding: str
  metadata: dict[str, str]
  messages: int = 0
  first_time: int | None = None    # ns
  last_time: int | None = None


@dataclasses.dataclass
class LogData:
  """A log's contents.

  episode: the run's arrays (:class:`twsbr_mj.sim.Episode`).
  metadata: record name -> {key: value} (values decoded from JSON).
  attachments: name -> bytes.
  channels: topic -> :class:`ChannelInfo` (count of messages read).
  stored_metrics: the metrics the writer computed in the run (None if the
    run did not finish).
  complete: the file has a footer and the run finished.
  u_limit, lead: the settings the writer computed the metrics with.
  """

  path: Path
  episode: Any
  metadata: dict[str, dict[str, Any]]
  attachments: dict[str, bytes]
  channels: dict[str, ChannelInfo]
  stored_metrics: dict | None
  complete: bool
  u_limit: float | None
  lead: float = 0.0
  profile: str = ""


def _check_magic(path: Path) -> None:
  if not path.exists():
    raise FileNotFoundError(f"{str(path)!r} does not exist")
  if path.is_dir():
    raise LogError(f"{str(path)!r} is a directory, not an MCAP file")
  with open(path, "rb") as f:
    head = f.read(len(MCAP_MAGIC))
  if head != MCAP_MAGIC:
    raise LogError(f"{str(path)!r} is not an MCAP file (bad magic bytes)")


def _decode_meta(records) -> dict[str, dict[str, Any]]:
  out = {}
  for name, m in records:
    vals = {}
    for k, v in m.items():
      try:
        vals[k] = json.loads(v)
      except (ValueError, TypeError):
        vals[k] = v
    out[name] = vals
  return out


def _decoder(factories, schema, channel, path: Path) -> Callable[[bytes], Any]:
  for fac in factories:
    dec = fac.decoder_for(channel.message_encoding, schema)
    if dec is not None:
      return dec
  raise LogError(f"{str(path)!r}: no decoder for channel {channel.topic!r} "
                 f"({channel.message_encoding})")


def _read_messages(path: Path, topics) -> tuple[dict, dict, list, dict, bool, str]:
  """-> (messages by topic [(log_time, decoded)], channels, metadata records, attachments,
  has_footer, profile)."""
  from mcap.exceptions import McapError
  from mcap.reader import make_reader

  factories = _decoder_factories()
  by_topic: dict[str, list] = {t: [] for t in topics}
  channels: dict[str, ChannelInfo] = {}

  def note(schema, channel, message):
    info = channels.get(channel.topic)
    if info is None:
      info = channels[channel.topic] = ChannelInfo(
          topic=channel.topic, schema_name=schema.name if schema else "",
          schema_encoding=schema.encoding if schema else "",
          message_encoding=channel.message_encoding, metadata=dict(channel.metadata))
    info.messages += 1
    lt = message.log_time
    info.first_time = lt if info.first_time is None else min(info.first_time, lt)
    info.last_time = lt if info.last_time is None else max(info.last_time, lt)

  with open(path, "rb") as f:
    reader = make_reader(f, decoder_factories=factories)
    try:
      reader.get_summary()
      profile = reader.get_header().profile
      footer = True
    except Exception:  # no footer: an unfinished (.part) file
      footer = False
    if footer:
      try:
        # every message is counted; only the scalar topics are decoded
        decoders: dict[int, Callable] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
          note(schema, channel, message)
          if channel.topic in by_topic:
            dec = decoders.get(channel.id)
            if dec is None:
              dec = decoders[channel.id] = _decoder(factories, schema, channel, path)
            by_topic[channel.topic].append((message.log_time, dec(message.data)))
        meta = [(m.name, m.metadata) for m in reader.iter_metadata()]
        att = {a.name: a.data for a in reader.iter_attachments()}
        return by_topic, channels, meta, att, True, profile
      except (McapError, ValueError, EOFError, KeyError) as e:
        raise LogError(f"{str(path)!r} is a damaged MCAP file: {e}") from None

  # no footer: read every complete record in file order
  from mcap import records as R
  from twsbr_mj.log.recover import iter_complete_records
  schemas: dict[int, Any] = {}
  chans: dict[int, Any] = {}
  decoders: dict[int, Callable] = {}
  meta, att, profile = [], {}, ""
  for rec in iter_complete_records(path):
    if isinstance(rec, R.Header):
      profile = rec.profile
    elif isinstance(rec, R.Schema):
      schemas[rec.id] = rec
    elif isinstance(rec, R.Channel):
      chans[rec.id] = rec
    elif isinstance(rec, R.Metadata):
      meta.append((rec.name, rec.metadata))
    elif isinstance(rec, R.Attachment):
      att[rec.name] = rec.data
    elif isinstance(rec, R.Message):
      ch = chans.get(rec.channel_id)
      if ch is None:
        continue
      schema = schemas.get(ch.schema_id)
      note(schema, ch, rec)
      if ch.topic not in by_topic:
        continue
      dec = decoders.get(rec.channel_id)
      if dec is None:
        dec = decoders[rec.channel_id] = _decoder(factories, schema, ch, path)
      by_topic[ch.topic].append((rec.log_time, dec(rec.data)))
  return by_topic, channels, meta, att, False, profile


def _columns(rows: list, names: tuple[str, ...], repeated: tuple[str, ...] = ()) -> dict:
  """Decoded messages (protobuf objects or JSON dicts) -> {name: list of values}."""
  out = {n: [] for n in names + repeated}
  if not rows:
    return out
  if isinstance(rows[0], dict):
    for msg in rows:
      for n in names:
        v = msg.get(n)
        out[n].append(np.nan if v is None else v)
      for n in repeated:
        out[n].append(msg.get(n, []))
  else:
    for msg in rows:
      for n in names:
        out[n].append(getattr(msg, n))
      for n in repeated:
        out[n].append(list(getattr(msg, n)))
  return out


def _index(times: np.ndarray, step: float, what: str, path: Path) -> np.ndarray:
  k = np.rint(times / (step * 1e9)).astype(np.int64)
  if times.size and np.max(np.abs(k * step * 1e9 - times)) > 0.5:
    raise LogError(f"{str(path)!r}: {what} timestamps are not multiples of {step!r} s")
  return k


def read_log(path: str | os.PathLike) -> LogData:
  """Everything in a twsbr log; see :class:`LogData`."""
  from twsbr_mj.sim import Episode, EpisodeStatus

  path = Path(path)
  _check_magic(path)
  by_topic, channels, meta_records, att, footer, profile = _read_messages(path, SCALAR_TOPICS)
  md = _decode_meta(meta_records)
  if "log" not in md:
    raise LogError(f"{str(path)!r} is an MCAP file but not a twsbr log (no 'log' metadata)")
  log = md["log"]
  dt, Ts = float(log["dt"]), float(log["Ts"])
  run = md.get("run", {"dt": dt, "Ts": Ts})
  ep_rec = md.get("episode")

  # physics-rate rows, keyed by physics index
  def rows(topic):
    items = by_topic[topic]
    items.sort(key=lambda it: it[0])
    times = np.array([t for t, _ in items], dtype=np.int64)
    return _index(times, dt, topic, path), [m for _, m in items]

  si, smsgs = rows("/state")
  if si.size == 0:
    raise LogError(f"{str(path)!r} holds no /state messages")
  if np.any(np.diff(si) == 0):
    raise LogError(f"{str(path)!r}: /state has two messages for one physics step")
  sc = _columns(smsgs, STATE_NAMES + ("x", "y", "v_l", "v_r", "theta_ref", "psi_ref", "phi_ref"),
                ("qpos",))
  if ep_rec is not None:
    end_index = int(round(float(ep_rec["end_time"]) / dt))
    status = EpisodeStatus(ep_rec["status"])
    message = ep_rec.get("message", "")
  else:
    end_index = int(si.max())
    status = EpisodeStatus.INTERRUPTED
    message = "log incomplete: the run did not finish (recovered up to its last complete chunk)"
  keep = si <= end_index   # a fall inside a control period: the runner cuts the block there
  si = si[keep]

  def col(*names):
    return np.column_stack([np.asarray(sc[n], dtype=float)[keep] for n in names])

  x = col(*STATE_NAMES)
  pos = col("x", "y")
  u = col("v_l", "v_r")
  r = col("theta_ref", "psi_ref", "phi_ref")
  qlist = [q for q, k in zip(sc["qpos"], keep) if k]
  qpos = np.asarray(qlist, dtype=float) if qlist and len(qlist[0]) else None
  if ep_rec is not None and si.size > 1:
    u[-1] = u[-2]  # as the runner: the last row repeats the held input

  items = by_topic["/control"]
  items.sort(key=lambda it: it[0])
  ki = _index(np.array([t for t, _ in items], dtype=np.int64), Ts, "/control", path)
  cm = [m for _, m in items]
  if ep_rec is not None:
    kc = int(ep_rec["n_ctrl"])
    ki, cm = ki[:kc], cm[:kc]
  cc = _columns(cm, ("v_l", "v_r", "v_l_applied", "v_r_applied", "saturated", "status",
                     "compute_time", "solve_time", "iterations"), ("state", "reference"))
  kc = ki.size

  def arr(name, dtype=float):
    return np.asarray(cc[name], dtype=dtype).reshape(kc)

  ep = Episode(
      status=status, message=message,
      end_time=float(ep_rec["end_time"]) if ep_rec is not None else float(dt * si[-1]),
      dt=float(run.get("dt", dt)), Ts=float(run.get("Ts", Ts)),
      t=dt * si.astype(float), x=x, u=u, r=r, pos=pos, qpos=qpos,
      tc=Ts * ki.astype(float), xc=np.asarray(cc["state"], dtype=float).reshape(kc, 6),
      rc=np.asarray(cc["reference"], dtype=float).reshape(kc, 3),
      u_cmd=np.column_stack([arr("v_l"), arr("v_r")]).reshape(kc, 2),
      u_applied=np.column_stack([arr("v_l_applied"), arr("v_r_applied")]).reshape(kc, 2),
      ctrl_status=arr("status", np.int8), compute_time=arr("compute_time"),
      solve_time=arr("solve_time"), iterations=arr("iterations", np.int32),
      saturated=arr("saturated", bool), meta=dict(run))
  return LogData(path=path, episode=ep, metadata=md, attachments=att, channels=channels,
                 stored_metrics=md.get("metrics"), complete=footer and ep_rec is not None,
                 u_limit=log.get("u_limit"), lead=float(log.get("lead", 0.0)), profile=profile)


def read_episode(path: str | os.PathLike):
  """The :class:`twsbr_mj.sim.Episode` stored in a log (complete, recovered or .part)."""
  return read_log(path).episode
