"""Live streaming (twsbr_mj.log.live, `twsbr run --live`): a WebSocket client
written here from the Foxglove WebSocket protocol (foxglove.sdk.v1 / foxglove.websocket.v1, with
the `websockets` library, not the SDK) subscribes to every channel and must
receive exactly the messages the log file holds (read with mcap's reader),
except /state and /tf, of which the stream carries the messages stamped at
multiples of 1/LIVE_RATES[...] (20 ms); whichever of the two subprotocol names
it offers (Foxglove Studio 1.x offers only foxglove.websocket.v1), and on sim
time (the protocol's Time messages: each message is preceded by its stamp)."""

import asyncio
import json
import re
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.log.live import LIVE_RATES, LiveServer, Pacer, PortInUse
from twsbr_mj.log.writer import McapLogger
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

websockets = pytest.importorskip("websockets")
# [s] the server waits this long at most for the test's client (a thread of this
# process, behind on its queue) to subscribe to /metrics; it returns once it has
CLIENT_WAIT = 30.0


BOTH = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class Client(threading.Thread):
  """Subscribes to every channel the server advertises; keeps
  topic -> [(log_time, payload)], the server's Time messages [ns] and, per
  topic, the time [ns] each message came under (the latest Time before it:
  what a client with the time capability stamps it with; None before any);
  stops after `until` arrives (or on close). `subprotocols`: what it offers."""

  def __init__(self, url: str, until: str = "/metrics", timeout: float = 60.0, subprotocols=BOTH):
    super().__init__(daemon=True)
    self.url, self.until, self.timeout, self.offer = url, until, timeout, list(subprotocols)
    self.channels: dict[int, dict] = {}
    self.messages: dict[str, list[tuple[int, bytes]]] = {}
    self.times: list[int] = []
    self.under: dict[str, list[int | None]] = {}
    self.server_info: dict = {}
    self.subprotocol = None
    self.subscribed = threading.Event()
    self.done = threading.Event()
    self.error = None

  def run(self):
    try:
      asyncio.run(self._main())
    except Exception as e:  # reported by the test
      self.error = e
    finally:
      self.done.set()

  async def _main(self):
    async with websockets.connect(self.url, subprotocols=self.offer, max_size=None) as ws:
      self.subprotocol = ws.subprotocol
      sub_topic: dict[int, str] = {}
      deadline = time.monotonic() + self.timeout
      while time.monotonic() < deadline:
        try:
          frame = await asyncio.wait_for(ws.recv(), timeout=deadline - time.monotonic())
        except (TimeoutError, websockets.ConnectionClosed):
          return
        if isinstance(frame, str):
          msg = json.loads(frame)
          if msg["op"] == "serverInfo":
            self.server_info = msg
          if msg["op"] == "advertise":
            if sub_topic:  # a late channel (/metrics): foxglove-sdk 0.30 sends its
              # advertisement before it can take subscriptions to it and drops one
              # that comes at once, silently; a client over a network is never that
              # fast, one on this machine can be (1 in 30 runs with no wait)
              await asyncio.sleep(0.05)
            subs = []
            for ch in msg["channels"]:
              self.channels[ch["id"]] = ch
              sid = len(sub_topic) + 1
              sub_topic[sid] = ch["topic"]
              subs.append({"id": sid, "channelId": ch["id"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            if len(sub_topic) >= 5:
              self.subscribed.set()
          continue
        (op,) = struct.unpack_from("<B", frame, 0)
        if op == 2:  # time
          self.times.append(struct.unpack_from("<Q", frame, 1)[0])
        if op != 1:  # 1 = message data
          continue
        sid, log_time = struct.unpack_from("<IQ", frame, 1)
        topic = sub_topic[sid]
        self.messages.setdefault(topic, []).append((log_time, bytes(frame[13:])))
        self.under.setdefault(topic, []).append(self.times[-1] if self.times else None)
        if topic == self.until:
          return


STREAM_PERIOD_NS = 20_000_000  # the stream's /state and /tf: 50 Hz


def _streamed(messages: dict) -> dict:
  """What the stream carries of a file's messages {topic: [(stamp, bytes)]}:
  on /state and /tf those stamped at multiples of 20 ms, the rest as they are."""
  assert dict(LIVE_RATES) == {"state": 50.0, "tf": 50.0}
  return {
    topic: [(t, m) for t, m in msgs if t % STREAM_PERIOD_NS == 0] if topic in ("/state", "/tf") else msgs
    for topic, msgs in messages.items()
  }


def _file_messages(path):
  out = {}
  with open(path, "rb") as f:
    for schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
      out.setdefault(channel.topic, []).append((msg.log_time, bytes(msg.data)))
  return out


@pytest.mark.parametrize(
  "offer, chosen",
  [
    (["foxglove.websocket.v1"], "foxglove.websocket.v1"),  # Foxglove Studio 1.x, Lichtblick < 1.22.1
    (["foxglove.sdk.v1"], "foxglove.sdk.v1"),  # the SDK's clients
    (BOTH, "foxglove.sdk.v1"),  # Lichtblick >= 1.22.1: the newer name
  ],
)
def test_a_client_receives_exactly_what_the_log_holds(robot, tmp_path, offer, chosen):
  path = tmp_path / "live.mcap"
  with LiveServer(port=0, new_channel_wait=CLIENT_WAIT) as live:
    logger = live.follow(McapLogger(path, robot=robot, **live.logger_options()))  # as the CLI
    client = Client(live.url, subprotocols=offer)
    client.start()
    assert client.subscribed.wait(20) and live.wait_for_subscribers(5, timeout=20)
    ctrl = LQRController(robot.params, Ts=0.1)
    sim.run(robot, ctrl, scenarios.load("pulse").with_changes(duration=2.0), observers=[logger])  # unpaced
    logger.close()
    assert client.done.wait(30), "the client never saw /metrics"
  assert client.error is None, client.error
  assert client.subprotocol == chosen
  assert client.server_info["capabilities"] == ["time"], client.server_info
  got, want = client.messages, _file_messages(path)
  assert set(want) == {"/tf", "/scene", "/state", "/control", "/limits", "/metrics"}
  assert set(got) == set(want)
  want = _streamed(want)
  assert len(want["/state"]) == len(want["/tf"]) == 2.0 * 50 + 1
  for topic in want:
    assert len(got[topic]) == len(want[topic]), topic
    assert got[topic] == want[topic], topic  # same stamps, same bytes, same order
  names = {ch["topic"]: (ch["schemaName"], ch["encoding"]) for ch in client.channels.values()}
  assert len(names) == len(client.channels) == 6  # one /state, one /tf: the stream's
  assert names["/state"] == ("twsbr.State", "protobuf")
  assert names["/metrics"] == ("twsbr.Metrics", "protobuf")


def test_without_a_file_the_stream_is_the_same(robot, tmp_path):
  """McapLogger(None): the viewer channels only, no file, no record blocks."""
  sc = scenarios.load("tilt").with_changes(duration=0.5)
  logged = McapLogger(tmp_path / "ref.mcap", robot=robot)
  sim.run(robot, LQRController(robot.params, Ts=0.1), sc, observers=[logged])
  logged.close()
  with LiveServer(port=0, new_channel_wait=CLIENT_WAIT) as live:
    logger = live.follow(McapLogger(None, robot=robot, **live.logger_options()))
    client = Client(live.url)
    client.start()
    assert client.subscribed.wait(20) and live.wait_for_subscribers(5, timeout=20)
    sim.run(robot, LQRController(robot.params, Ts=0.1), sc, observers=[logger])
    assert logger.close() is None
    assert client.done.wait(30)
  want = _file_messages(tmp_path / "ref.mcap")
  want = _streamed(want)
  for topic in ("/state", "/tf", "/limits"):  # deterministic runs: the same bytes
    assert client.messages[topic] == want[topic], topic
  # /control holds the controller's measured compute times: the same stamps
  assert [t for t, _ in client.messages["/control"]] == [t for t, _ in want["/control"]]
  assert len(client.messages["/metrics"]) == 1
  assert list(tmp_path.iterdir()) == [tmp_path / "ref.mcap"]


def test_stream_rates_are_checked(robot):
  from twsbr_mj.core.errors import InputError

  for bad, word in (
    ({"control": 10.0}, "stream_rates channel"),
    ({"tf": 0.0}, "stream_rates['tf']"),
    ({"state": "fast"}, "stream_rates['state']"),
    ([50.0], "stream_rates"),
  ):
    with pytest.raises(InputError, match=re.escape(word)):
      McapLogger(None, robot=robot, stream_rates=bad)
    with LiveServer(port=0) as live, pytest.raises(InputError, match=re.escape(word)):
      live.logger_options(rates=bad)


def test_a_taken_port_is_one_clear_error(robot):
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    s.listen()
    port = s.getsockname()[1]
    with pytest.raises(PortInUse, match=f"port = {port}: already in use"):
      LiveServer(port=port)
    res = subprocess.run(
      [sys.executable, "-m", "twsbr_mj.cli", "run", "--scenario", "tilt", "--live", "--port", str(port)],
      capture_output=True,
      text=True,
      timeout=120,
    )
  assert res.returncode == 2, res.stderr
  lines = res.stderr.strip().splitlines()
  assert len(lines) == 1 and f"port = {port}: already in use" in lines[0], res.stderr
  assert "Traceback" not in res.stderr


def test_pacing_holds_the_run_to_the_speed(robot):
  """speed 4 on 0.5 s of simulated time: at least 0.125 s of wall time (a lower
  bound the pacer guarantees; unpaced, 0.5 s simulate in well under that)."""
  sc = scenarios.load("tilt").with_changes(duration=0.5)
  ctrl = LQRController(robot.params, Ts=0.1)
  t0 = time.perf_counter()
  sim.run(robot, ctrl, sc, observers=[Pacer(4.0)])
  assert time.perf_counter() - t0 >= 0.5 / 4.0
  from twsbr_mj.core.errors import InputError

  for bad in (0, -1, float("nan"), "fast"):
    with pytest.raises(InputError, match="speed"):
      Pacer(bad)


def test_cli_streams_and_logs(tmp_path):
  """`twsbr run --live --port 0 --speed 20 --log FILE`: serves, paces, writes
  the log; the default port of the CLI is the server's."""
  from twsbr_mj.cli import options as cli_args
  from twsbr_mj.log import live

  assert cli_args.DEFAULT_LIVE_PORT == live.DEFAULT_PORT
  t0 = time.perf_counter()
  res = subprocess.run(
    [
      sys.executable,
      "-m",
      "twsbr_mj.cli",
      "run",
      "--scenario",
      "tilt",
      "--live",
      "--port",
      "0",
      "--speed",
      "20",
      "--log",
      str(tmp_path / "r.mcap"),
    ],
    capture_output=True,
    text=True,
    timeout=300,
  )
  wall = time.perf_counter() - t0
  assert res.returncode == 0, res.stderr
  assert res.stderr.startswith("live: ws://127.0.0.1:"), res.stderr
  assert (tmp_path / "r.mcap").exists() and "log: " in res.stdout
  from twsbr_mj.log.reader import read_log

  rec = read_log(tmp_path / "r.mcap").record
  assert wall >= rec.end_time / 20  # paced: at least t_end / speed of wall time
  bad = subprocess.run(
    [sys.executable, "-m", "twsbr_mj.cli", "run", "--speed", "2"], capture_output=True, text=True, timeout=120
  )
  assert bad.returncode == 2 and "go with --live" in bad.stderr


def test_ctrl_c_ends_a_live_run_cleanly(tmp_path):
  import signal

  proc = subprocess.Popen(
    [
      sys.executable,
      "-m",
      "twsbr_mj.cli",
      "run",
      "--scenario",
      "pulse",
      "--live",
      "--realtime",
      "--port",
      "0",
      "--log",
      str(tmp_path / "r.mcap"),
    ],
    stdout=subprocess.PIPE,
    stderr=subprocess.PIPE,
    text=True,
  )
  first = proc.stderr.readline()
  assert first.startswith("live: ws://"), first
  time.sleep(1.0)
  proc.send_signal(signal.SIGINT)
  out, err = proc.communicate(timeout=60)
  assert proc.returncode == 130, err
  assert "Traceback" not in err and "interrupted by SIGINT" in err
  from twsbr_mj.log.reader import read_log

  data = read_log(tmp_path / "r.mcap")
  assert data.record.status.value == "interrupted" and data.record.end_time < 16.0


def test_streaming_leaves_the_file_as_a_file_alone(robot, tmp_path):
  """The stream's sends between flushes (forced here at every period) and its
  own /state channel change neither the file's messages nor its blocks: per
  topic the same stamps and bytes as a log written without a server
  (/control: the same stamps, its compute times are measured); the client
  gets what its file holds (/state and /tf: at 50 Hz)."""
  sc = scenarios.load("pulse").with_changes(duration=2.0)
  alone = McapLogger(tmp_path / "alone.mcap", robot=robot)
  sim.run(robot, LQRController(robot.params, Ts=0.1), sc, observers=[alone])
  alone.close()
  pushes = []
  with LiveServer(port=0, new_channel_wait=CLIENT_WAIT) as live:
    logger = live.follow(
      McapLogger(tmp_path / "live.mcap", robot=robot, **live.logger_options()), stream_every=1e-9
    )
    push = logger._push
    logger._push = lambda: (pushes.append(1), push())
    client = Client(live.url)
    client.start()
    assert client.subscribed.wait(20) and live.wait_for_subscribers(5, timeout=20)
    sim.run(robot, LQRController(robot.params, Ts=0.1), sc, observers=[logger])
    logger.close()
    assert client.done.wait(30)
  assert len(pushes) > 10  # the stream went out between the flushes (2 s: 2 flushes)
  want, streamed = _file_messages(tmp_path / "alone.mcap"), _file_messages(tmp_path / "live.mcap")
  assert set(want) == set(streamed)
  for topic in want:
    if topic == "/control":
      assert [t for t, _ in streamed[topic]] == [t for t, _ in want[topic]]
    elif topic != "/metrics":  # /metrics: compute-time figures
      assert streamed[topic] == want[topic], topic
  streamed = _streamed(streamed)
  for topic in streamed:
    assert client.messages[topic] == streamed[topic], topic
  from twsbr_mj.log.reader import read_log

  a, b = read_log(tmp_path / "alone.mcap").record, read_log(tmp_path / "live.mcap").record
  np.testing.assert_array_equal(a.x, b.x)
  assert [n for n in _attachment_names(tmp_path / "alone.mcap")] == [
    n for n in _attachment_names(tmp_path / "live.mcap")
  ]


def test_a_paced_run_reaches_the_viewer_before_the_first_flush(robot, tmp_path):
  """Paced at real time, the file's first flush is after 1 s of wall time (one
  simulated second); the client has /state messages before it (the sends
  every LIVE_STREAM_EVERY of wall time), all of rows already final."""
  sc = scenarios.load("tilt").with_changes(duration=1.5)
  seen_at_flush = []
  with LiveServer(port=0, new_channel_wait=CLIENT_WAIT) as live:
    logger = live.follow(McapLogger(None, robot=robot, **live.logger_options()))
    flush = logger._flush
    logger._flush = lambda: (seen_at_flush.append(len(client.messages.get("/state", []))), flush())
    client = Client(live.url)
    client.start()
    assert client.subscribed.wait(20) and live.wait_for_subscribers(5, timeout=20)
    sim.run(robot, LQRController(robot.params, Ts=0.1), sc, observers=[logger, Pacer(1.0)])
    logger.close()
    assert client.done.wait(30)
  assert seen_at_flush[0] > 0, seen_at_flush
  assert len(client.messages["/state"]) == round(1.5 * 50) + 1


def _attachment_names(path):
  with open(path, "rb") as f:
    return [a.name for a in make_reader(f).iter_attachments()]


def _handshake(port: int, protocol_lines: list[str], key: str | None = None) -> bytes:
  """A WebSocket opening handshake written by hand (RFC 6455 4.1); the server's answer."""
  import base64
  import os

  key = key or base64.b64encode(os.urandom(16)).decode()
  head = (
    "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
    f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
    + "".join(f"Sec-WebSocket-Protocol: {p}\r\n" for p in protocol_lines)
    + "\r\n"
  )
  with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
    s.sendall(head.encode())
    answer = b""
    while b"\r\n\r\n" not in answer:
      chunk = s.recv(4096)
      if not chunk:
        break
      answer += chunk
    if answer.startswith(b"HTTP/1.1 101"):
      s.close()
      return answer
    while chunk := s.recv(4096):  # a refusal: its body, then the server closes
      answer += chunk
  return answer


def _accept_key(key: str) -> str:
  """Sec-WebSocket-Accept for a key (RFC 6455 4.2.2)."""
  import base64
  import hashlib

  return base64.b64encode(
    hashlib.sha1((key + "258EAFA5-E914-47DA-95CA-C5AB0DC85B11").encode()).digest()
  ).decode()


def _accept(key_answer: bytes) -> tuple[str, dict[str, str]]:
  status, *lines = key_answer.split(b"\r\n\r\n", 1)[0].decode("latin-1").split("\r\n")
  return status, {k.strip().lower(): v.strip() for k, v in (line.split(":", 1) for line in lines)}


def test_each_subprotocol_is_answered_and_others_are_refused():
  """The handshake by hand: the answer names the offered subprotocol (the
  newer one when both are offered, in one header line or two) with a
  Sec-WebSocket-Accept made from the key (RFC 6455); an offer of neither,
  or none, is a 400 whose one line names both; the server serves on after."""
  import base64
  import os

  assert _accept_key("dGhlIHNhbXBsZSBub25jZQ==") == "s3pPLMBiTxaQ9kYGzzhZRbK+xOo="  # RFC 6455's example
  with LiveServer(port=0) as live:
    for lines, chosen in (
      (["foxglove.websocket.v1"], "foxglove.websocket.v1"),
      (["foxglove.sdk.v1"], "foxglove.sdk.v1"),
      (["foxglove.websocket.v1, foxglove.sdk.v1"], "foxglove.sdk.v1"),
      (["foxglove.websocket.v1", "foxglove.sdk.v1"], "foxglove.sdk.v1"),
    ):
      key = base64.b64encode(os.urandom(16)).decode()
      answer = _handshake(live.port, lines, key)
      status, headers = _accept(answer)
      assert status.startswith("HTTP/1.1 101"), answer
      assert headers["sec-websocket-protocol"] == chosen, (lines, headers)
      assert headers["sec-websocket-accept"] == _accept_key(key)
      assert "sec-websocket-extensions" not in headers  # no compression through the relay
    for lines, named in ((["foo.v1"], "'foo.v1'"), ([], "'none'")):
      answer = _handshake(live.port, lines)
      head, body = answer.split(b"\r\n\r\n", 1)
      assert head.startswith(b"HTTP/1.1 400"), answer
      text = body.decode()
      assert text.count("\n") == 1 and "foxglove.sdk.v1 or foxglove.websocket.v1" in text, text
      assert f"got {named}" in text, text
    with pytest.raises(websockets.InvalidStatus, match="400"):
      asyncio.run(_connect_once(live.url, ["foxglove.websocket.v2"]))
    assert live.relay.refused == 3
    ws_answer = asyncio.run(_connect_once(live.url, ["foxglove.websocket.v1"]))
    assert ws_answer == "foxglove.websocket.v1"  # websockets checks the accept key itself


async def _connect_once(url, offer):
  async with websockets.connect(url, subprotocols=offer) as ws:
    info = json.loads(await ws.recv())
    assert info["op"] == "serverInfo"
    return ws.subprotocol


def test_the_stream_is_on_sim_time(robot, tmp_path):
  """The server advertises the time capability; each message comes under a
  Time message: never before its own stamp (sim time [ns], not the wall
  clock), the time never goes backwards, and each /state message is
  preceded by a Time of exactly its stamp (a paced run: one batch per 0.25 s
  of wall time, as a person watches it); /tf, /control and /limits too, but a
  batch split by the relay's quiet gap (a run stalled that long on a loaded
  machine: a /tf message at 2.0 s under 2.02 s, seen once at load 19) may put
  a few of them later: at least 95 % of all messages exact."""
  sc = scenarios.load("pulse").with_changes(duration=3.0)
  with LiveServer(port=0, new_channel_wait=CLIENT_WAIT) as live:
    logger = live.follow(McapLogger(None, robot=robot, **live.logger_options()))
    client = Client(live.url, subprotocols=["foxglove.websocket.v1"])
    client.start()
    assert client.subscribed.wait(20) and live.wait_for_subscribers(5, timeout=20)
    sim.run(robot, LQRController(robot.params, Ts=0.1), sc, observers=[logger, Pacer(6.0)])
    logger.close()
    assert client.done.wait(30)
  assert client.error is None, client.error
  assert client.server_info["capabilities"] == ["time"]
  times = client.times
  assert times and times[0] == 0  # the run's start, at once after serverInfo
  assert all(b > a for a, b in zip(times, times[1:])), "time went backwards or repeated"
  assert times[-1] == 3_000_000_000  # the run's end (/metrics), in sim time
  n_exact = n_all = 0
  for topic, msgs in client.messages.items():
    for (stamp, _), under in zip(msgs, client.under[topic]):
      assert under is not None and under >= stamp, (topic, stamp, under)
      assert under - stamp <= 1_000_000_000, (topic, stamp, under)  # within a flush
      n_all += 1
      n_exact += under == stamp
    if topic == "/state":  # the first of each batch: never behind the time sent
      assert [u for u in client.under[topic]] == [t for t, _ in msgs], topic
  assert len(client.messages["/state"]) == 3 * 50 + 1
  # /tf, /control, /limits: under their own stamps but where the relay's quiet
  # gap split a batch (the run's thread stalled that long between two channels)
  assert n_exact >= 0.95 * n_all, (n_exact, n_all)
  # every Time sent is the stamp of a message that follows it
  stamps = {t for msgs in client.messages.values() for t, _ in msgs}
  assert set(times) <= stamps


def _frame(payload: bytes) -> bytes:
  """An unmasked binary WebSocket frame (RFC 6455 5.2), written here."""
  n = len(payload)
  if n < 126:
    return bytes([0x82, n]) + payload
  if n < 1 << 16:
    return bytes([0x82, 126]) + struct.pack(">H", n) + payload
  return bytes([0x82, 127]) + struct.pack(">Q", n) + payload


def _unframe(data: bytes) -> list[tuple[int, bytes]]:
  out, pos = [], 0
  while pos < len(data):
    op, n = data[pos] & 0x0F, data[pos + 1] & 0x7F
    pos += 2
    if n == 126:
      (n,) = struct.unpack_from(">H", data, pos)
      pos += 2
    elif n == 127:
      (n,) = struct.unpack_from(">Q", data, pos)
      pos += 8
    out.append((op, data[pos : pos + n]))
    pos += n
  return out


def test_the_retimer_orders_a_batch_and_writes_its_times():
  """Frames of one batch (channel by channel, as the logger sends them, one
  long enough for a 16-bit and one for a 64-bit length) fed in pieces of
  every size: out come the JSON frame at once, then on flush the messages by
  stamp with a Time before each new stamp; an earlier stamp in a later batch
  goes out under the time already sent; the SDK's own Time is dropped; with
  a start, the clock starts there, after the first JSON message."""
  from twsbr_mj.log.relay import Retimer

  def message(sub: int, t: int, size: int = 3) -> bytes:
    return _frame(struct.pack("<BIQ", 1, sub, t) + bytes(size))

  text = bytes([0x81, 2]) + b"{}"
  batch = [
    message(1, 20),
    message(1, 40, size=300),
    message(2, 20),
    message(2, 40, size=70_000),
    _frame(struct.pack("<BQ", 2, 999)),  # the SDK's own time
    message(3, 0),
  ]
  wire = text + b"".join(batch)
  for piece in (1, 2, 7, 13, 64, len(wire)):
    r = Retimer(start=None)
    out = b"".join(r.feed(wire[i : i + piece]) for i in range(0, len(wire), piece))
    assert _unframe(out) == [(1, b"{}")], piece  # the JSON at once, the messages held
    assert r.held == 5
    frames = _unframe(r.flush())
    got = [(p[0], struct.unpack_from("<Q", p, 1 if p[0] == 2 else 5)[0]) for _, p in frames]
    assert got == [(2, 0), (1, 0), (2, 20), (1, 20), (1, 20), (2, 40), (1, 40), (1, 40)], piece
    subs = [struct.unpack_from("<I", p, 1)[0] for _, p in frames if p[0] == 1]
    assert subs == [3, 1, 2, 1, 2]  # by stamp, then as they came
    assert len(frames[-1][1]) == 13 + 70_000
    assert r.clock == 40
    late = _unframe(r.feed(message(1, 30)) + r.flush())
    assert [p[0] for _, p in late] == [1]  # no Time: 30 < 40 already sent
    assert r.clock == 40
  # a clock that starts at the run's start: a Time of it right after the first
  # JSON message (serverInfo), none before; a message at it then needs none
  r = Retimer(start=0)
  out = _unframe(r.feed(text + message(1, 0) + text) + r.feed(message(1, 20)) + r.flush())
  assert [(op, p[:1]) for op, p in out] == [(1, b"{"), (2, b"\x02"), (2, b"\x01"), (1, b"{")] + [
    (2, b"\x02"),
    (2, b"\x01"),
  ]
  assert [struct.unpack_from("<Q", out[i][1], 1)[0] for i in (1, 4)] == [0, 20] and r.clock == 20


def test_stopping_leaves_no_thread_and_no_port(robot):
  """With a client connected: stop() closes the client's connection (a
  WebSocket close from the server), ends the relay's thread and frees both
  ports (neither listens; the user's serves again at once; a closed
  connection's TIME_WAIT stays, as TCP has it)."""
  before = set(threading.enumerate())
  live = LiveServer(port=0)
  port, upstream = live.port, live.server.port

  async def hold():
    async with websockets.connect(live.url, subprotocols=["foxglove.websocket.v1"]) as ws:
      await ws.recv()  # serverInfo
      held.set()
      try:
        while True:
          await ws.recv()
      except websockets.ConnectionClosed as e:
        closed.append(e.rcvd)

  held, closed = threading.Event(), []
  t = threading.Thread(target=lambda: asyncio.run(hold()))
  t.start()
  assert held.wait(20)
  assert any(th.name.startswith("twsbr-live-relay") for th in threading.enumerate())
  t0 = time.perf_counter()
  live.stop()
  stop_s = time.perf_counter() - t0
  t.join(20)
  assert not t.is_alive() and closed and closed[0] is not None, closed  # a close frame came
  assert stop_s < 5.0, stop_s
  assert not [th for th in threading.enumerate() if th.name.startswith("twsbr-live-relay")]
  assert set(threading.enumerate()) - before == set()
  for p in (port, upstream):  # no listener left on either
    with pytest.raises(ConnectionRefusedError):
      socket.create_connection(("127.0.0.1", p), timeout=5).close()
  live.stop()  # a second stop does nothing
  with LiveServer(port=port) as again:  # the user's port serves again at once
    assert again.port == port
    assert asyncio.run(_connect_once(again.url, ["foxglove.sdk.v1"])) == "foxglove.sdk.v1"
