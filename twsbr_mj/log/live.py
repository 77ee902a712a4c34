"""Live streaming of a run to Foxglove over the Foxglove SDK's WebSocket server.

The server is the sink of the :class:`twsbr_mj.log.writer.McapLogger`'s
foxglove context (the logger writes its file itself, and hands a channel's
messages to the context, as payloads of the batches the file got, only while
a client is subscribed to it), so a client receives the very messages the
log file holds (the same schemas, bytes and timestamps; ``/state`` and
``/tf`` at 50 Hz, below); without a file the logger feeds only the server. ::

    with LiveServer(port=8765) as live:                    # refuses a taken port first
      logger = live.follow(McapLogger("run.mcap", robot=robot, **live.logger_options()))
      rec = sim.run(robot, ctrl, sc, observers=[logger, Pacer(1.0)])   # or McapLogger(None, ...)
      logger.close()

In Foxglove: *Open connection* -> *Foxglove WebSocket* -> ``ws://HOST:PORT``.

Who answers on PORT (:mod:`twsbr_mj.log.relay`): the SDK's server listens
on a free loopback port of its own, behind a relay on PORT that answers both
names of the protocol (``foxglove.websocket.v1``: Foxglove Studio 1.x,
Lichtblick before 1.22.1; ``foxglove.sdk.v1``: the SDK's own, which
foxglove-sdk 0.30 accepts alone) and refuses, in one line, a client that
offers neither. The stream is on sim time: the server advertises the
protocol's ``time`` capability and the relay precedes each message with a
*Time* message of its stamp (the SDK's ``broadcast_time`` overtakes the
messages logged before it), so a client's plots have the run's simulated
seconds on their x axis. :meth:`LiveServer.stop` ends the SDK's server, the
relay's connections, its port and its thread.

What streaming costs: nothing of the file's cadence changes (blocks,
``/scene`` and ``/limits`` every ``flush_every`` simulated seconds, as for a
file alone). With no client subscribed the server's sink is idle and the run
costs what logging costs. With a client the logger also sends the viewer
messages of the rows final so far every ``LIVE_STREAM_EVERY`` wall-clock
seconds (:meth:`LiveServer.follow`), so a paced run reaches the viewer within
that; an unpaced run flushes sooner than that anyway. A viewer that connects
during a run sees the robot from the next ``/scene`` on (one per flush).

What the stream carries (:meth:`LiveServer.logger_options`): every channel of
the log, the same messages (bytes, stamps), except ``/state`` and ``/tf``,
which are the log's messages at multiples of 1/``LIVE_RATES[...]`` seconds
(50 Hz each: a tenth of the default 500 Hz ``/state``, half of the 100 Hz
``/tf``; a plot or a 3D view a person watches needs no more, and the server
and a viewer decode under a fifth of the file's messages; the run's own cost
did not change measurably from 100 Hz, ``benchmarks/logging_cost.py``). Each
is a channel of its own (metadata ``stream``), left out of the file.

:class:`Pacer` holds the run to ``speed`` times real time (simulated seconds
per wall-clock second) so that a person can watch; without it the run goes as
fast as it can (messages a slow client cannot take are dropped by the server,
``backlog`` messages per client being kept).
"""

from __future__ import annotations

import errno
import socket
import threading
import time
from collections.abc import Mapping
from types import MappingProxyType

import foxglove
from foxglove.websocket import Capability, ServerListener

from twsbr_mj.core import validators
from twsbr_mj.core.choices import DEFAULT_LIVE_PORT
from twsbr_mj.core.errors import InputError
from twsbr_mj.log.relay import SUBPROTOCOLS, Relay
from twsbr_mj.log.writer import STREAM_KEY, TOPICS, check_stream_rates

DEFAULT_PORT = DEFAULT_LIVE_PORT
DEFAULT_HOST = "127.0.0.1"
UPSTREAM_HOST = "127.0.0.1"  # the SDK's own server: a free loopback port, behind the relay
DEFAULT_BACKLOG = 1 << 16  # messages per client (the SDK's default, 1024, is 2 s of /state)
# [s] at most, for the subscribed clients to subscribe to a late channel (/metrics)
# before its one message goes out: its advertisement reaches a client behind
# the messages queued for it, and a client may not want it at all (Foxglove
# subscribes to what its panels show). foxglove-sdk 0.30.3 advertises a channel
# to a client before it records it for that client: a subscription answering
# at once is dropped, silently (1 in 30 runs for a client process on this
# machine); one over a network, or a few ms later, is not
NEW_CHANNEL_WAIT = 1.0
# [s] wall clock: at most this long between two sends of viewer messages while
# a client is subscribed (the file's flushes, every simulated second, are not
# changed; a paced run's view stays within a quarter second of the run)
LIVE_STREAM_EVERY = 0.25
# [Hz] the stream's /state and /tf (the log keeps its own rates: 500 and 100 Hz)
LIVE_RATES = MappingProxyType({"state": 50.0, "tf": 50.0})

__all__ = [
  "LiveServer",
  "Pacer",
  "PortInUse",
  "DEFAULT_PORT",
  "LIVE_STREAM_EVERY",
  "LIVE_RATES",
  "SUBPROTOCOLS",
]


class PortInUse(InputError):
  """The WebSocket port is taken."""


class _Subscriptions(ServerListener):
  """Who subscribed to what (client id -> channel ids)."""

  def __init__(self):
    self.lock = threading.Condition()
    self.by_client: dict[int, set[int]] = {}

  def on_subscribe(self, client, channel) -> None:
    with self.lock:
      self.by_client.setdefault(client.id, set()).add(channel.id)
      self.lock.notify_all()

  def on_unsubscribe(self, client, channel) -> None:
    with self.lock:
      self.by_client.get(client.id, set()).discard(channel.id)
      self.lock.notify_all()

  def any(self) -> bool:
    """Whether any client is subscribed to any channel."""
    with self.lock:
      return any(self.by_client.values())

  def wait(self, predicate, timeout: float) -> bool:
    with self.lock:
      return self.lock.wait_for(lambda: predicate(self.by_client), timeout)


class LiveServer:
  """A Foxglove WebSocket server on ``logger``'s channels (the SDK's, behind
  the relay: :attr:`server`, :attr:`relay`).

  Args:
    port: TCP port of the relay, the one clients connect to (0: any free one,
      see :attr:`port`); a taken port raises :class:`PortInUse` (an
      InputError: one line, exit code 2 from the CLI).
    host: interface to listen on (default 127.0.0.1, this machine only).
    backlog: messages kept per client before the oldest are dropped.
    new_channel_wait: [s] at most, for the clients to subscribe to a channel
      opened during the run (/metrics) before its message goes out.
  """

  def __init__(
    self,
    *,
    port: int = DEFAULT_PORT,
    host: str = DEFAULT_HOST,
    backlog: int = DEFAULT_BACKLOG,
    new_channel_wait: float = NEW_CHANNEL_WAIT,
  ):
    port = validators.positive_int("port", port, minimum=0)
    if port > 65535:
      raise InputError(f"port must be at most 65535, got {port!r}")
    self._subs = _Subscriptions()
    self.new_channel_wait = validators.seconds("new_channel_wait", new_channel_wait)
    self.context = foxglove.Context()  # the run's channels: give it to the McapLogger
    self._streamed_topics: set[str] = set()
    self._stopped = False
    try:  # the user's port first: a taken one is refused before anything starts
      sock = socket.create_server((host, port), family=socket.AF_INET6 if ":" in host else socket.AF_INET)
    except OSError as e:
      if e.errno == errno.EADDRINUSE:
        raise PortInUse(
          f"port = {port}: already in use (another twsbr --live or server? choose another with --port)"
        ) from None
      raise InputError(f"cannot serve on {host}:{port}: {e.strerror or e}") from None
    try:
      self.server = foxglove.start_server(
        name="twsbr",
        host=UPSTREAM_HOST,
        port=0,
        context=self.context,
        server_listener=self._subs,
        capabilities=[Capability.Time],
        message_backlog_size=int(backlog),
        channel_filter=self._serves,
      )
    except BaseException as e:
      sock.close()
      if isinstance(e, RuntimeError):
        raise InputError(f"cannot start the Foxglove server on {UPSTREAM_HOST}: {e}") from None
      raise
    try:
      self.relay = Relay(sock, upstream_port=int(self.server.port))
    except BaseException:
      sock.close()
      self.server.stop()
      raise
    self.host = host
    self.port = self.relay.port  # the relay's: the one clients connect to

  def _serves(self, channel) -> bool:
    """The server's channel filter (per client, when it connects or a channel
    opens): on a topic with a stream-only channel (metadata STREAM_KEY), that
    one, not the file's."""
    return STREAM_KEY in channel.metadata or channel.topic not in self._streamed_topics

  def logger_options(self, *, rates: Mapping[str, float] | None = LIVE_RATES) -> dict:
    """The McapLogger options of a logger this server streams: its context,
    and the stream's own rates {"state" | "tf": Hz} (a channel not named, or
    None: the log's channel as it is)."""
    rates = check_stream_rates(rates)
    self._streamed_topics.update(TOPICS[k] for k in rates)  # the logger makes the stream's own
    return {"context": self.context, "stream_rates": rates}

  def follow(self, logger, *, stream_every: float = LIVE_STREAM_EVERY):
    """``logger`` (made with ``context=self.context``) lets the clients
    subscribe to its late channels before it logs on them, and while a client
    is subscribed sends its viewer messages at least every ``stream_every``
    wall-clock seconds [s]. Returns it."""
    if logger.context is not self.context:
      raise ValueError("the logger must be made with context=LiveServer.context")
    logger.on_new_channel = self._let_clients_subscribe
    logger.stream_every = validators.positive("stream_every", stream_every, unit="s")
    logger.has_viewers = self._subs.any
    return logger

  @property
  def url(self) -> str:
    return f"ws://{self.host}:{self.port}"

  def wait_for_subscribers(self, n_channels: int, *, clients: int = 1, timeout: float = 10.0) -> bool:
    """Wait until ``clients`` clients each subscribed to ``n_channels`` channels."""
    return self._subs.wait(lambda by: sum(len(c) >= n_channels for c in by.values()) >= clients, timeout)

  def _let_clients_subscribe(self, channel) -> None:
    """A channel opened during the run (/metrics): give every client that has
    subscriptions a moment to subscribe to it before its one message goes out."""
    cid = channel.id()  # a method on foxglove.Channel (an attribute on the listener's view)
    self._subs.wait(lambda by: all(cid in chans for chans in by.values() if chans), self.new_channel_wait)

  def stop(self) -> None:
    """Stop the SDK's server (it closes its connections: each client gets a
    close frame through the relay), then the relay (its port, its thread).
    Idempotent."""
    if not self._stopped:
      self._stopped = True
      try:
        self.server.stop()
      finally:
        self.relay.stop()

  def __enter__(self) -> LiveServer:
    return self

  def __exit__(self, *exc) -> None:
    self.stop()


class Pacer:
  """Observer holding the run to ``speed`` x real time (None: unpaced, a no-op).

  Each control period ends no earlier than ``t / speed`` wall-clock seconds
  after the start (simulated time t); a run slower than that is not held.
  """

  def __init__(self, speed: float | None):
    self.speed = None if speed is None else validators.positive("speed", speed)
    self._t0 = 0.0

  def start(self, rec) -> None:
    self._t0 = time.perf_counter()

  def period(self, rec, period) -> None:
    if self.speed is None:
      return
    t = period.rows.stop * rec.settings.dt
    ahead = self._t0 + t / self.speed - time.perf_counter()
    if ahead > 0:
      time.sleep(ahead)

  def finish(self, rec) -> None:
    pass
