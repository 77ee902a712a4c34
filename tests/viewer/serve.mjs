// A static HTTP server for the host page, the app bundle and the logs
// (with HTTP Range, which the app's remote-file reader needs).
import fs from "node:fs";
import http from "node:http";
import path from "node:path";
import { fileURLToPath } from "node:url";

const here = path.dirname(fileURLToPath(import.meta.url));
const TYPES = {
  ".html": "text/html", ".js": "text/javascript", ".mjs": "text/javascript", ".wasm": "application/wasm",
  ".json": "application/json", ".png": "image/png", ".ttf": "font/ttf", ".css": "text/css",
  ".mcap": "application/octet-stream",
};

/** Serve: / -> host.html, /host.js, /studio/* (the bundle), /react/*, /react-dom/*, /files/* (filesDir). */
export function startServer(filesDir) {
  const roots = {
    studio: path.join(here, "node_modules/@foxglove/studio-base/assets"),
    react: path.join(here, "node_modules/react"),
    "react-dom": path.join(here, "node_modules/react-dom"),
    files: filesDir,
  };
  const server = http.createServer((req, res) => {
    const url = new URL(req.url, "http://localhost");
    const parts = decodeURIComponent(url.pathname).split("/").filter(Boolean);
    let file;
    if (parts.length === 0) file = path.join(here, "host.html");
    else if (parts.length === 1 && parts[0] === "host.js") file = path.join(here, "host.js");
    else if (roots[parts[0]]) file = path.join(roots[parts[0]], ...parts.slice(1));
    if (!file || file.includes("..") || !fs.existsSync(file) || !fs.statSync(file).isFile()) {
      res.writeHead(404).end();
      return;
    }
    const size = fs.statSync(file).size;
    const headers = { "Content-Type": TYPES[path.extname(file)] ?? "application/octet-stream",
                      "Accept-Ranges": "bytes", "Access-Control-Allow-Origin": "*" };
    const range = /^bytes=(\d*)-(\d*)$/.exec(req.headers.range ?? "");
    if (range) {
      const start = range[1] === "" ? Math.max(0, size - Number(range[2])) : Number(range[1]);
      const end = range[1] === "" || range[2] === "" ? size - 1 : Math.min(size - 1, Number(range[2]));
      res.writeHead(206, { ...headers, "Content-Range": `bytes ${start}-${end}/${size}`,
                           "Content-Length": end - start + 1 });
      fs.createReadStream(file, { start, end }).pipe(res);
    } else {
      res.writeHead(200, { ...headers, "Content-Length": size });
      fs.createReadStream(file).pipe(res);
    }
  });
  return new Promise((resolve) => server.listen(0, "127.0.0.1", () => resolve(server)));
}
