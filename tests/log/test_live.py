"""Live streaming (twsbr_mj.log.live, `twsbr run --live`): a WebSocket client
written here from the Foxglove WebSocket protocol (foxglove.sdk.v1 / foxglove.websocket.v1, with
the `websockets` library, not the SDK) subscribes to every channel and must
receive exactly the messages the log file holds (read with mcap's reader),
except /state and /tf, of which the stream carries the messages stamped at
multiples of 1/LIVE_RATES[...] (20 ms)."""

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


class Client(threading.Thread):
  """Subscribes to every channel the server advertises; keeps
  topic -> [(log_time, payload)] and stops after `until` arrives (or on close)."""

  def __init__(self, url: str, until: str = "/metrics", timeout: float = 60.0):
    super().__init__(daemon=True)
    self.url, self.until, self.timeout = url, until, timeout
    self.channels: dict[int, dict] = {}
    self.messages: dict[str, list[tuple[int, bytes]]] = {}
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
    async with websockets.connect(
      self.url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], max_size=None
    ) as ws:
      sub_topic: dict[int, str] = {}
      deadline = time.monotonic() + self.timeout
      while time.monotonic() < deadline:
        try:
          frame = await asyncio.wait_for(ws.recv(), timeout=deadline - time.monotonic())
        except (TimeoutError, websockets.ConnectionClosed):
          return
        if isinstance(frame, str):
          msg = json.loads(frame)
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
        if op != 1:  # 1 = message data
          continue
        sid, log_time = struct.unpack_from("<IQ", frame, 1)
        topic = sub_topic[sid]
        self.messages.setdefault(topic, []).append((log_time, bytes(frame[13:])))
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


def test_a_client_receives_exactly_what_the_log_holds(robot, tmp_path):
  path = tmp_path / "live.mcap"
  with LiveServer(port=0, new_channel_wait=CLIENT_WAIT) as live:
    logger = live.follow(McapLogger(path, robot=robot, **live.logger_options()))  # as the CLI
    client = Client(live.url)
    client.start()
    assert client.subscribed.wait(20) and live.wait_for_subscribers(5, timeout=20)
    ctrl = LQRController(robot.params, Ts=0.1)
    sim.run(robot, ctrl, scenarios.load("pulse").with_changes(duration=2.0), observers=[logger])  # unpaced
    logger.close()
    assert client.done.wait(30), "the client never saw /metrics"
  assert client.error is None, client.error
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
