// Foxglove Studio 1.48's WebSocket client asks for the subprotocol
// "foxglove.websocket.v1" and refuses any other; the Foxglove SDK's server
// (foxglove-sdk 0.30) speaks its successor "foxglove.sdk.v1" only, with the
// same messages for what Studio 1.48 uses (serverInfo, advertise, subscribe,
// binary message data). This relay renames the subprotocol and passes every
// frame through unchanged, both ways. Test harness only (tests/viewer/test_viewer.py).
import { WebSocket, WebSocketServer } from "ws";

export function startRelay(upstreamUrl) {
  const wss = new WebSocketServer({
    host: "127.0.0.1", port: 0,
    handleProtocols: (protocols) => (protocols.has("foxglove.websocket.v1") ? "foxglove.websocket.v1" : false),
  });
  wss.on("connection", (client) => {
    const up = new WebSocket(upstreamUrl, ["foxglove.sdk.v1"]);
    const pending = [];
    up.on("open", () => { for (const [d, b] of pending.splice(0)) up.send(d, { binary: b }); });
    up.on("message", (data, isBinary) => client.send(data, { binary: isBinary }));
    client.on("message", (data, isBinary) => {
      if (up.readyState === WebSocket.OPEN) up.send(data, { binary: isBinary });
      else pending.push([data, isBinary]);
    });
    up.on("close", () => client.close());
    client.on("close", () => up.close());
    up.on("error", () => client.close());
    client.on("error", () => up.close());
  });
  return new Promise((resolve) => wss.on("listening", () => resolve(wss)));
}
