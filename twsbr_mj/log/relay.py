"""The live stream's front door: a WebSocket relay that speaks both names of
the Foxglove WebSocket protocol and stamps the stream with sim time.

The Foxglove SDK's server (foxglove-sdk 0.30) accepts only the subprotocol
``foxglove.sdk.v1``; Foxglove Studio 1.x and Lichtblick before 1.22.1 offer
only ``foxglove.websocket.v1`` (the same messages under the older name), and
get ``400 Bad Request`` from it. The SDK's server therefore listens on an
internal loopback port, and this relay on the user's: per connection it reads
the client's opening handshake, refuses (``400``, one line naming both names)
a client that offers neither name, else passes the handshake to the SDK with
the offer replaced by ``foxglove.sdk.v1`` and answers the client with the
SDK's response, its ``Sec-WebSocket-Protocol`` set to the name the client
chose (``foxglove.sdk.v1`` when it offers both; ``Sec-WebSocket-Accept``
depends only on the client's key, so the SDK's answer stays valid). After the
handshake the client's frames go to the SDK unchanged.

Sim time (the protocol's ``time`` capability, which the SDK advertises): a
client with it stamps each message it receives with the server's latest
*Time* message, and clears what it holds when time goes backwards. The SDK's
own ``broadcast_time`` goes out on its control queue, ahead of messages
logged before it (measured with foxglove-sdk 0.30.3: 2556 of 2858 time
messages overtook them), and a logger sends a batch channel by channel, not
in time order. So the relay writes the time itself, from the messages'
stamps (their log time [ns], the sim time): the server's frames to the
client are read as they come; *Message Data* frames are held until the
SDK's side has been quiet for ``gap`` seconds (a batch is logged in well
under a millisecond), then sent in the order of their stamps, each new stamp
preceded by a *Time* message with it; a message stamped before the time
already sent (a batch split by the gap) goes out stamped with that time, so
time never goes backwards. Every other frame (JSON, a close) is sent after
the messages held before it; the SDK's own *Time* messages are dropped.

The relay runs an asyncio loop in a thread of its own; :meth:`Relay.stop`
closes the port, ends every connection and joins the thread.
"""

from __future__ import annotations

import asyncio
import socket
import struct
import threading

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")  # preferred first
SDK_SUBPROTOCOL = "foxglove.sdk.v1"  # the only one foxglove-sdk 0.30's server accepts
# [s] the SDK's side quiet this long: the batch of messages held is complete
# (a batch goes out in well under a millisecond; the viewer waits this much
# more; 10 ms split a batch once at load 19 on 2 cores)
DEFAULT_GAP = 0.05
MAX_HELD = 1 << 14  # messages held at most (a server that is never quiet)
MAX_HEAD = 1 << 16  # [bytes] an opening handshake's request or response head at most
HANDSHAKE_TIMEOUT = 10.0  # [s] for a client's request head, and for the SDK's answer
STOP_WAIT = 2.0  # [s] for the connections to end once the SDK's server has closed them
_READ = 1 << 16  # [bytes] per read

OP_MESSAGE_DATA, OP_TIME = 1, 2  # the protocol's binary opcodes (server to client)
_WS_BINARY, _WS_FIN = 0x2, 0x80

__all__ = ["Relay", "Retimer", "SUBPROTOCOLS", "refusal"]


def refusal(offered: str) -> bytes:
  """The HTTP answer to a client that offers neither subprotocol."""
  text = (
    f"twsbr live: this is a Foxglove WebSocket server; Sec-WebSocket-Protocol must offer "
    f"{' or '.join(SUBPROTOCOLS)}, got {offered or 'none'!r}\n"
  ).encode()
  return (
    b"HTTP/1.1 400 Bad Request\r\nContent-Type: text/plain; charset=utf-8\r\nConnection: close\r\n"
    + f"Content-Length: {len(text)}\r\n\r\n".encode()
    + text
  )


def _time_frame(t_ns: int) -> bytes:
  """A protocol *Time* message as an unmasked binary WebSocket frame (server to client)."""
  return struct.pack("<BBBQ", _WS_FIN | _WS_BINARY, 9, OP_TIME, t_ns)


class Retimer:
  """The server-to-client byte stream, re-timed: :meth:`feed` takes the bytes
  the SDK sent (any split) and returns what to send the client now, holding
  the *Message Data* frames; :meth:`flush` returns the held ones, in the
  order of their stamps, with *Time* messages (see the module's docstring).

  ``clock`` is the last time sent [ns] (None: none yet). ``start`` [ns]: the
  time sent right after the server's first JSON message (its *serverInfo*,
  before which a client takes no time), so that a client's clock starts
  there, the run's start, also for a client that joins late (None: at its
  first message's stamp)."""

  def __init__(self, start: int | None = 0) -> None:
    self._buf = bytearray()
    self._held: list[tuple[int, int, bytes]] = []  # (stamp [ns], arrival, frame)
    self.clock: int | None = None
    self._start = start

  @property
  def held(self) -> int:
    return len(self._held)

  def feed(self, data: bytes) -> bytes:
    self._buf += data
    out = bytearray()
    buf, pos, n = self._buf, 0, len(self._buf)
    while n - pos >= 2:
      b0, b1 = buf[pos], buf[pos + 1]
      length, head = b1 & 0x7F, 2
      if length == 126:
        if n - pos < 4:
          break
        (length,) = struct.unpack_from(">H", buf, pos + 2)
        head = 4
      elif length == 127:
        if n - pos < 10:
          break
        (length,) = struct.unpack_from(">Q", buf, pos + 2)
        head = 10
      if b1 & 0x80:  # masked (a server never masks): not ours to read
        head += 4
      end = pos + head + length
      if end > n:
        break
      opcode = b0 & 0x0F
      whole = b0 & _WS_FIN and not b0 & 0x70 and not b1 & 0x80
      if whole and opcode == _WS_BINARY and length >= 13 and buf[pos + head] == OP_MESSAGE_DATA:
        (stamp,) = struct.unpack_from("<Q", buf, pos + head + 5)
        self._held.append((stamp, len(self._held), bytes(buf[pos:end])))
      elif whole and opcode == _WS_BINARY and length == 9 and buf[pos + head] == OP_TIME:
        pass  # the SDK's own time: out of order with its messages, dropped
      else:  # JSON, a fragment, a control frame: after the messages held before it
        out += self.flush()
        out += buf[pos:end]
        if self._start is not None and whole and opcode == 0x1 and self.clock is None:
          self.clock, self._start = self._start, None
          out += _time_frame(self.clock)
      pos = end
    del buf[:pos]
    if len(self._held) >= MAX_HELD:
      out += self.flush()
    return bytes(out)

  def flush(self) -> bytes:
    if not self._held:
      return b""
    held, self._held = self._held, []
    held.sort()  # by stamp, then arrival
    out = bytearray()
    clock = self.clock
    for stamp, _, frame in held:
      if clock is None or stamp > clock:
        clock = stamp
        out += _time_frame(stamp)
      out += frame
    self.clock = clock
    return bytes(out)


def _head_lines(head: bytes) -> tuple[str, list[tuple[str, str]]]:
  text = head.decode("latin-1")
  first, *rest = text.split("\r\n")
  headers = []
  for line in rest:
    if ":" in line:
      name, value = line.split(":", 1)
      headers.append((name.strip(), value.strip()))
  return first, headers


def _render(first: str, headers: list[tuple[str, str]]) -> bytes:
  return ("\r\n".join([first, *(f"{k}: {v}" for k, v in headers)]) + "\r\n\r\n").encode("latin-1")


def _offered(headers: list[tuple[str, str]]) -> list[str]:
  return [
    token.strip()
    for name, value in headers
    if name.lower() == "sec-websocket-protocol"
    for token in value.split(",")
    if token.strip()
  ]


class Relay:
  """The relay on ``sock`` (a listening TCP socket, bound by the caller: a
  taken port is the caller's error) to the SDK's server on 127.0.0.1:``upstream_port``.

  Args:
    gap: [s] the SDK's side quiet this long ends a batch of held messages.
    start: [ns] the time each client's clock starts at (:class:`Retimer`;
      a run starts at sim time 0).
  """

  def __init__(
    self, sock: socket.socket, *, upstream_port: int, gap: float = DEFAULT_GAP, start: int | None = 0
  ):
    self.port = int(sock.getsockname()[1])
    self.start = start
    self.upstream_port = int(upstream_port)
    self.gap = float(gap)
    self.refused = 0  # handshakes refused (no subprotocol of ours offered)
    self.connections = 0  # connections relayed so far
    self._loop = asyncio.new_event_loop()
    self._tasks: set[asyncio.Task] = set()
    self._server: asyncio.AbstractServer | None = None
    started = threading.Event()
    self._error: BaseException | None = None

    def main() -> None:
      asyncio.set_event_loop(self._loop)
      try:
        self._server = self._loop.run_until_complete(asyncio.start_server(self._serve, sock=sock))
      except Exception as e:  # noqa: BLE001 - raised again by __init__, in the caller's thread
        self._error = e
        started.set()
        self._loop.close()
        return
      started.set()
      try:
        self._loop.run_forever()
      finally:
        self._loop.close()

    self._thread = threading.Thread(target=main, name=f"twsbr-live-relay:{self.port}", daemon=True)
    self._thread.start()
    started.wait()
    if self._error is not None:
      self._thread.join()
      raise self._error

  # --- per connection -------------------------------------------------------------
  async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    task = asyncio.current_task()
    assert task is not None
    self._tasks.add(task)
    try:
      await self._relay(reader, writer)
    except (OSError, asyncio.IncompleteReadError):  # a client gone mid-way: its connection only
      pass
    finally:
      writer.close()
      self._tasks.discard(task)

  async def _relay(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    up_writer = None
    try:
      try:
        head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HANDSHAKE_TIMEOUT)
      except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError, ConnectionError):
        return
      first, headers = _head_lines(head)
      offered = _offered(headers)
      chosen = next((p for p in SUBPROTOCOLS if p in offered), None)
      upgrade = any(k.lower() == "upgrade" and v.lower() == "websocket" for k, v in headers)
      if chosen is None or not upgrade:
        self.refused += 1
        writer.write(refusal(", ".join(offered)))
        await writer.drain()
        return
      # to the SDK: the same request, offering its name, without extensions (no
      # compression: the relay reads the SDK's frames)
      headers = [
        (k, v) for k, v in headers if k.lower() not in ("sec-websocket-protocol", "sec-websocket-extensions")
      ]
      headers.append(("Sec-WebSocket-Protocol", SDK_SUBPROTOCOL))
      try:
        up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream_port, limit=MAX_HEAD)
        up_writer.write(_render(first, headers))
        answer = await asyncio.wait_for(up_reader.readuntil(b"\r\n\r\n"), HANDSHAKE_TIMEOUT)
      except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError):
        writer.write(b"HTTP/1.1 503 Service Unavailable\r\nConnection: close\r\nContent-Length: 0\r\n\r\n")
        await writer.drain()
        return
      status, answer_headers = _head_lines(answer)
      if status.split(" ")[1:2] != ["101"]:
        writer.write(answer)
        await writer.drain()
        return
      answer_headers = [(k, v) for k, v in answer_headers if k.lower() != "sec-websocket-protocol"]
      answer_headers.append(("Sec-WebSocket-Protocol", chosen))
      writer.write(_render(status, answer_headers))
      self.connections += 1
      await asyncio.gather(
        self._pipe(reader, up_writer), self._downstream(up_reader, writer), return_exceptions=True
      )
    finally:
      if up_writer is not None:
        up_writer.close()

  async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """Client to SDK: the bytes as they are."""
    try:
      while data := await reader.read(_READ):
        writer.write(data)
        await writer.drain()
    finally:
      writer.close()

  async def _downstream(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """SDK to client, re-timed (:class:`Retimer`)."""
    retimer = Retimer(self.start)
    data = b""
    try:
      while not writer.is_closing():  # a client gone: nothing more to send it
        if data:
          out = retimer.feed(data)
          if out:
            writer.write(out)
            await writer.drain()
        if retimer.held:
          try:
            data = await asyncio.wait_for(reader.read(_READ), self.gap)
          except TimeoutError:  # quiet: the batch is complete
            writer.write(retimer.flush())
            await writer.drain()
            data = b""
            continue
        else:
          data = await reader.read(_READ)
        if not data:  # the SDK closed: what is held, then the end
          writer.write(retimer.flush())
          await writer.drain()
          return
    finally:
      writer.close()

  # --- lifetime --------------------------------------------------------------------
  async def _shutdown(self) -> None:
    if self._server is not None:
      self._server.close()
    tasks = list(self._tasks)
    if tasks:
      _, pending = await asyncio.wait(tasks, timeout=STOP_WAIT)
      for t in pending:
        t.cancel()
      if pending:
        await asyncio.wait(pending, timeout=STOP_WAIT)
    if self._server is not None:
      await self._server.wait_closed()

  def stop(self) -> None:
    """Close the port, end the connections (those still open after
    STOP_WAIT seconds are cut), end the thread. Idempotent."""
    if not self._thread.is_alive():
      return
    fut = asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop)
    try:
      fut.result(timeout=3 * STOP_WAIT)
    finally:
      self._loop.call_soon_threadsafe(self._loop.stop)
      self._thread.join()
