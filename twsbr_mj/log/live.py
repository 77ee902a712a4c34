"""Live streaming of a run to Foxglove over the Foxglove SDK's WebSocket server.

The server is a second sink on the :class:`twsbr_mj.log.writer.McapLogger`'s
foxglove context, so a client receives the very messages the log file holds
(the same channels, schemas, bytes and timestamps); without a file the logger
feeds only the server. ::

    with LiveServer(port=8765) as live:                    # refuses a taken port first
      logger = live.follow(McapLogger("run.mcap", robot=robot, context=live.context))
      rec = sim.run(robot, ctrl, sc, observers=[logger, Pacer(1.0)])   # or McapLogger(None, ...)
      logger.close()

In Foxglove: *Open connection* -> *Foxglove WebSocket* -> ``ws://HOST:PORT``.

:class:`Pacer` holds the run to ``speed`` times real time (simulated seconds
per wall-clock second) so that a person can watch; without it the run goes as
fast as it can (messages a slow client cannot take are dropped by the server,
``backlog`` messages per client being kept).
"""

from __future__ import annotations

import threading
import time

import foxglove
from foxglove.websocket import ServerListener

from twsbr_mj import validators
from twsbr_mj.errors import InputError

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
DEFAULT_BACKLOG = 1 << 16   # messages per client (the SDK's default, 1024, is 2 s of /state)
NEW_CHANNEL_WAIT = 1.0      # [s] at most, for the clients to subscribe to a late channel
# [s] simulated: the logger's flush interval when streaming (messages go out per
# flush; 0.25 s keeps the view within a quarter second of the run)
LIVE_FLUSH_EVERY = 0.25

__all__ = ["LiveServer", "Pacer", "PortInUse", "DEFAULT_PORT", "LIVE_FLUSH_EVERY"]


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

  def wait(self, predicate, timeout: float) -> bool:
    with self.lock:
      return self.lock.wait_for(lambda: predicate(self.by_client), timeout)


class LiveServer:
  """A Foxglove WebSocket server on ``logger``'s channels.

  Args:
    port: TCP port (0: any free one, see :attr:`port`); a taken port raises
      :class:`PortInUse` (an InputError: one line, exit code 2 from the CLI).
    host: interface to listen on (default 127.0.0.1, this machine only).
    backlog: messages kept per client before the oldest are dropped.
  """

  def __init__(self, *, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST,
               backlog: int = DEFAULT_BACKLOG):
    port = validators.positive_int("port", port, minimum=0)
    if port > 65535:
      raise InputError(f"port must be at most 65535, got {port!r}")
    self._subs = _Subscriptions()
    self.context = foxglove.Context()   # the run's channels: give it to the McapLogger
    try:
      self.server = foxglove.start_server(name="twsbr", host=host, port=port,
                                          context=self.context, server_listener=self._subs,
                                          message_backlog_size=int(backlog))
    except RuntimeError as e:
      if "in use" in str(e).lower():
        raise PortInUse(f"port = {port}: already in use (another twsbr --live or server? "
                        f"choose another with --port)") from None
      raise InputError(f"cannot serve on {host}:{port}: {e}") from None
    self.host = host
    self.port = int(self.server.port)
    self._stopped = False

  def follow(self, logger):
    """``logger`` (made with ``context=self.context``) lets the clients
    subscribe to its late channels before it logs on them. Returns it."""
    if logger.context is not self.context:
      raise ValueError("the logger must be made with context=LiveServer.context")
    logger.on_new_channel = self._let_clients_subscribe
    return logger

  @property
  def url(self) -> str:
    return f"ws://{self.host}:{self.port}"

  def wait_for_subscribers(self, n_channels: int, *, clients: int = 1,
                           timeout: float = 10.0) -> bool:
    """Wait until ``clients`` clients each subscribed to ``n_channels`` channels."""
    return self._subs.wait(lambda by: sum(len(c) >= n_channels for c in by.values()) >= clients,
                           timeout)

  def _let_clients_subscribe(self, channel) -> None:
    """A channel opened during the run (/metrics): give every client that has
    subscriptions a moment to subscribe to it before its one message goes out."""
    self._subs.wait(lambda by: all(channel.id in chans for chans in by.values() if chans),
                    NEW_CHANNEL_WAIT)

  def stop(self) -> None:
    if not self._stopped:
      self._stopped = True
      self.server.stop()

  def __enter__(self) -> "LiveServer":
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
