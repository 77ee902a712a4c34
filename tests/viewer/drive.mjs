// Drives Foxglove Studio 1.48 (the last open-source build, @foxglove/studio-base)
// headless in Debian's Chromium and reports what the app shows, as JSON on stdout.
//
//   node drive.mjs CONFIG.json
//
// CONFIG: {"files": DIR served at /files, "layout": "NAME.json" (in DIR),
//          "out": DIR for screenshots and CSVs, "chromium": "/usr/bin/chromium",
//          "cases": [{"name": "mpc", "file": "NAME.mcap"} | {"name": "live", "ws": "ws://..."}
//                    | {"name": "live", "spawn": [argv of `twsbr run --live --port 0 ...`]}
//                    (its "live: ws://..." line on stderr gives the URL; "topics": the
//                    topics to wait for; "interrupt": true ends it with SIGINT once read,
//                    if it still runs),
//                    with "times": [s, s] (3D screenshots), "plots": true|false,
//                    "layout": "NAME.json" (default: the config's)]}
// Per case it reports: the Problems list (the app's own per-topic problems),
// the Topics list (name, schema, message count as the app shows them), for every
// plot panel of the imported layout the points per series (the app's own
// "Download plot data as CSV"), and the 3D panel's screenshots at the given times.
// The assertions are in tests/viewer/test_viewer.py. The driver waits on what the app
// shows (a layout's panel titles, the topic counts, the time field, the 3D
// panel's pixels settling), not on fixed delays, except where noted.
import { spawn } from "node:child_process";
import fs from "node:fs";
import path from "node:path";
import { McapIndexedReader } from "@mcap/core";
import { chromium } from "playwright-core";
import { startServer } from "./serve.mjs";

/** What a strict reader sees in an MCAP file (@mcap/core, JSON.parse): metadata
 * values and JSON attachments that are not standard JSON, channels without units. */
async function strictCheck(file) {
  const fh = await fs.promises.open(file);
  try {
    const size = BigInt((await fh.stat()).size);
    const readable = {
      size: async () => size,
      read: async (offset, length) => {
        const buf = Buffer.alloc(Number(length));
        await fh.read(buf, 0, Number(length), Number(offset));
        return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
      },
    };
    const reader = await McapIndexedReader.Initialize({ readable });
    const badJson = [], noUnits = [];
    let metadataValues = 0;
    for await (const m of reader.readMetadata()) {
      for (const [k, v] of m.metadata) {
        metadataValues += 1;
        try { JSON.parse(v); } catch (e) { badJson.push(`metadata ${m.name}.${k}: ${String(e.message).slice(0, 80)}`); }
      }
    }
    for await (const a of reader.readAttachments()) {
      if (a.mediaType !== "application/json") continue;
      try { JSON.parse(new TextDecoder().decode(a.data)); } catch (e) { badJson.push(`attachment ${a.name}`); }
    }
    for (const ch of reader.channelsById.values()) {
      const u = ch.metadata.get("units");
      let ok = false;
      try { ok = u !== undefined && Object.keys(JSON.parse(u)).length > 0; } catch { ok = false; }
      if (!ok) noUnits.push(ch.topic);
    }
    return { badJson, noUnits, metadataValues };
  } finally {
    await fh.close();
  }
}

/** The rows of one CSV line (RFC 4180 quoting). */
function csvRow(line) {
  const cells = [];
  let cell = "", quoted = false;
  for (let i = 0; i < line.length; i++) {
    const ch = line[i];
    if (quoted) {
      if (ch === '"' && line[i + 1] === '"') { cell += '"'; i++; }
      else if (ch === '"') quoted = false;
      else cell += ch;
    } else if (ch === '"') quoted = true;
    else if (ch === ",") { cells.push(cell); cell = ""; }
    else cell += ch;
  }
  cells.push(cell);
  return cells;
}

/** Per series label of one exported plot CSV: its data points, the breaks (rows
 * without an elapsed time: the seam of two preloaded blocks) and the latest time. */
function csvPoints(file) {
  const lines = fs.readFileSync(file, "utf8").split(/\r?\n/).filter((l) => l !== "");
  const head = csvRow(lines[0]);
  const [iElapsed, iReceive, iTopic] = ["elapsed time", "receive time", "topic"].map((h) => head.indexOf(h));
  const out = {};
  for (const line of lines.slice(1)) {
    const row = csvRow(line);
    const s = (out[row[iTopic]] ??= { points: 0, breaks: 0, last: -Infinity });
    if (row[iElapsed] === "" || row[iElapsed] === "NaN") { s.breaks += 1; continue; }
    s.points += 1;
    s.last = Math.max(s.last, Number(row[iReceive]));
  }
  return out;
}

/** The series that do not yet hold what the test expects: every message's
 * point (a break at a seam stands for one) up to the channel's last one. */
function shortSeries(expect, plots) {
  const short = [];
  for (const [panel, byLabel] of Object.entries(expect)) {
    const got = csvPoints(plots[panel]);
    for (const [label, want] of Object.entries(byLabel)) {
      const g = got[label] ?? { points: 0, breaks: 0, last: -Infinity };
      const ended = want.last === null || Math.abs(g.last - want.last) < 1e-6;
      if (g.points + g.breaks < want.points || !ended) {
        short.push({ panel, label, topic: want.topic, got: g.points, want: want.points });
      }
    }
  }
  return short;
}

const cfg = JSON.parse(fs.readFileSync(process.argv[2], "utf8"));
const out = cfg.out;
fs.mkdirSync(out, { recursive: true });
const log = (...a) => process.stderr.write(`[viewer ${((Date.now() - T0) / 1000).toFixed(1)} s] ${a.join(" ")}\n`);
const T0 = Date.now();

const server = await startServer(cfg.files);
const base = `http://127.0.0.1:${server.address().port}`;
const browser = await chromium.launch({
  executablePath: cfg.chromium ?? "/usr/bin/chromium", headless: true,
  args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", "--no-first-run"],
});
let page;
const procs = new Map();   // case report -> its live run (a child process)
const result = { app: "@foxglove/studio-base 1.48.0", chromium: browser.version(), cases: [], errors: [] };
try {
  const context = await browser.newContext({ viewport: { width: 1600, height: 1000 }, acceptDownloads: true });
  // The app's open-file flows (Open local file, Layouts -> Import layout) call
  // window.showOpenFilePicker; this one hands over the next queued file from /files.
  await context.addInitScript(() => {
    class Handle {
      constructor(file) { this.kind = "file"; this.name = file.name; this.file = file; }
      async getFile() { return this.file; }
      async queryPermission() { return "granted"; }
      async requestPermission() { return "granted"; }
      async isSameEntry(other) { return other === this; }
    }
    window.__twsbrPick = [];
    window.showOpenFilePicker = async () => {
      const url = window.__twsbrPick.shift();
      if (!url) throw new DOMException("no file queued", "AbortError");
      const blob = await (await fetch(url)).blob();
      return [new Handle(new File([blob], decodeURIComponent(url.split("/").pop())))];
    };
  });
  page = await context.newPage();
  page.on("pageerror", (e) => result.errors.push(`pageerror: ${String(e).slice(0, 300)}`));
  await page.goto(`${base}/`, { waitUntil: "commit" });
  await page.waitForFunction(() => window.__twsbrHostReady || window.__twsbrHostError, null, { timeout: 120000 });
  const hostError = await page.evaluate(() => window.__twsbrHostError);
  if (hostError) throw new Error(`host page: ${hostError}`);
  await page.getByText("Open local file").first().waitFor({ timeout: 120000 });
  log("app ready");

  // the left sidebar: a click on the open tab closes it
  const sidebar = async (key) => {
    const tab = page.locator(`[data-sidebar-key="${key}"]`);
    if ((await tab.getAttribute("aria-selected")) !== "true") await tab.click();
  };
  const panelOf = (id) => page.locator(`[data-testid="panel-mouseenter-container ${id}"]`);
  const pick = (name) => page.evaluate((u) => window.__twsbrPick.push(u), `/files/${encodeURIComponent(name)}`);
  let currentLayout = null;
  const layoutOf = (name) => JSON.parse(fs.readFileSync(path.join(cfg.files, name), "utf8"));
  // the 3D panel's pixels, until two screenshots in a row are the same (the
  // seek rendered; at most 4); live (tries 1): as it is, it keeps moving
  const settledShot = async (file, tries = 4) => {
    let last = null;
    for (let i = 0; i < tries; i++) {
      const buf = await panelOf("3D!robot").screenshot();
      if (last && buf.equals(last)) break;
      last = buf;
      await new Promise((res) => setTimeout(res, 300));
    }
    fs.writeFileSync(file, last);
  };

  // import a layout through the app's own dialog; the app keeps it for the next sources
  const importLayout = async (layoutName) => {
    const layout = layoutOf(layoutName);
    await pick(layoutName);
    await sidebar("layouts");
    await page.locator('[title="Import layout"]').click();
    // imported = shown: every panel title of that layout is on the page
    for (const p of Object.values(layout.configById)) {
      if (p.foxglovePanelTitle) await page.getByText(p.foxglovePanelTitle, { exact: true }).first().waitFor({ timeout: 30000 });
    }
    await sidebar("connection");
    // the 3D panel's first-use hint covers part of the view
    if (layout.configById["3D!robot"]) {
      await page.getByText("Open settings to configure topics and layers.").locator("..").locator("button").click({ timeout: 5000 }).catch(() => {});
    }
    currentLayout = layoutName;
    log("layout imported", layoutName);
  };

  for (const c of cfg.cases) {
    const r = { name: c.name, problems: null, topics: {}, plots: {}, shots: [] };
    result.cases.push(r);
    if (c.file) {   // the test writes the logs while the app loads: wait for this one
      const t = Date.now();   // (and for what its plots must hold, written once it is complete)
      for (const f of [c.file, c.expect].filter(Boolean)) {
        while (!fs.existsSync(path.join(cfg.files, f))) {
          if (Date.now() - t > 600000) throw new Error(`${f} never appeared`);
          await new Promise((res) => setTimeout(res, 200));
        }
      }
      log(c.name, "file ready");
      r.strict = await strictCheck(path.join(cfg.files, c.file));
    }
    // a file's layout before its data: a layout imported while a file loads changes the
    // subscriptions mid-stream, and the app's backfill of the new topics then reports
    // "Data went back in time" (MessageOrderTracker: no seek in between). A live
    // source keeps the order a user has: connect, then the layout (the app takes
    // its start time from its first update with topics, test_live_run_...)
    if (c.file && currentLayout !== null && currentLayout !== (c.layout ?? cfg.layout)) {
      await importLayout(c.layout ?? cfg.layout);
    }
    // --- open the data source through the app's own dialogs
    if (!(await page.getByText("Open local file").first().isVisible())) {
      await sidebar("connection");
      await page.locator('[title="New connection"]').click();
    }
    if (c.file) {
      await pick(c.file);
      await page.getByText("Open local file").first().click();
    } else {
      if (c.spawn) {   // start the live run now; its first stderr line names the URL
        const child = spawn(c.spawn[0], c.spawn.slice(1), { stdio: ["ignore", "pipe", "pipe"] });
        r.child = { stdout: "", stderr: "", code: null };
        child.stdout.on("data", (d) => { r.child.stdout += d; });
        child.stderr.on("data", (d) => { r.child.stderr += d; });
        r.exited = new Promise((resolve) => child.on("exit", (code, signal) => { r.child.code = code ?? signal; resolve(); }));
        procs.set(r, child);
        const t = Date.now();
        while (!/live: (ws:\S+)/.test(r.child.stderr)) {
          if (r.child.code !== null || Date.now() - t > 60000) throw new Error(`live run did not start: ${r.child.stderr}`);
          await new Promise((res) => setTimeout(res, 100));
        }
        c.ws = /live: (ws:\S+)/.exec(r.child.stderr)[1];
        log(c.name, "live run serving", c.ws);
      }
      // straight to `twsbr run --live` (Studio 1.48 offers only the subprotocol
      // foxglove.websocket.v1, which the run's relay answers)
      r.url = c.ws;
      await page.getByText("Open connection").first().click();
      // a click while the dialog is still opening can leave it on its first
      // entry (Remote file; seen once on a loaded machine): click again until
      // the WebSocket form shows
      const url = page.getByLabel("WebSocket URL");
      for (let i = 0; ; i++) {
        await page.getByText("Foxglove WebSocket", { exact: true }).first().click();
        try { await url.waitFor({ state: "visible", timeout: 5000 }); break; } catch (e) {
          if (i >= 3) throw e;
          log(c.name, "the WebSocket entry did not open its form; clicking it again");
        }
      }
      await url.fill(r.url);
      await page.getByRole("button", { name: "Open", exact: true }).click();
    }
    // loaded: the data source sidebar names the new source and lists its topics
    await sidebar("connection");
    await page.waitForFunction((name) => document.body.textContent.includes(name), c.file ?? r.url, { timeout: 60000 })
      .catch(async (e) => { log("body:", (await page.evaluate(() => document.body.innerText)).slice(0, 600).replace(/\n/g, " | ")); throw e; });
    log(c.name, "opened");
    const layoutName = c.layout ?? cfg.layout;
    const layout = layoutOf(layoutName);
    if (currentLayout !== layoutName) await importLayout(layoutName);   // the first source: no layout yet
    // loaded: a file once indexed shows its topic counts; a live source, counts
    // of the messages received so far on every topic asked for (in the Topics
    // tab: the app may have shown its Problems tab for the previous source)
    await page.getByRole("tab", { name: "Topics" }).click({ timeout: 5000 }).catch(() => {});
    const want = c.ws ? (c.topics ?? []) : null;
    await page.waitForFunction((want) => {
      const counts = Object.fromEntries([...document.querySelectorAll('[data-topic-stat="count"]')]
        .map((el) => [el.getAttribute("data-topic"), el.textContent.replace(/\D/g, "")]));
      if (want === null) return Object.values(counts).some((v) => v !== "");
      return want.every((t) => Number(counts[t] || 0) > 0);
    }, want, { timeout: 60000 });
    log(c.name, "data shown");
    const readTopicsAndProblems = async () => {
      r.topics = Object.fromEntries(await page.locator("[data-topic-stat=count]").evaluateAll(
        (els) => els.map((e) => [e.getAttribute("data-topic"), e.textContent.trim()])));
      await page.getByRole("tab", { name: "Problems" }).click();
      await page.waitForFunction(() => document.body.innerText.includes("No problems found")
        || document.querySelector(".MuiListItemText-primary") !== null, null, { timeout: 10000 }).catch(() => {});
      const none = await page.getByText("No problems found").isVisible();
      r.problems = none ? [] : await page.locator(".MuiListItemText-primary").allTextContents();
      await page.screenshot({ path: path.join(out, `${c.name}_problems.png`) });   // what was read
      await page.getByRole("tab", { name: "Topics" }).click();
      if (r.child) r.servingWhenRead = r.child.code === null;   // the live run still going
      log(c.name, "problems:", JSON.stringify(r.problems));
    };
    // live: read while the run serves (once it has ended the app reports the
    // closed connection as a problem, "Connection failed")
    if (c.ws) await readTopicsAndProblems();
    // --- the 3D panel at the asked times (seek with the app's time field)
    const times = layout.configById["3D!robot"] ? (c.times ?? [null]) : [];
    for (const [i, t] of times.entries()) {
      if (t === null && i > 0) await page.waitForTimeout(1000 * (c.between ?? 1.5));  // live: time passes
      let shown = "";
      if (t !== null) {
        const input = page.getByTestId("PlaybackTime-text").locator("input");
        await input.click();
        await input.fill(t.toFixed(3));
        await page.keyboard.press("Enter");
        await page.mouse.move(5, 995);
        await page.waitForFunction((v) => document.querySelector('[data-testid="PlaybackTime-text"] input')?.value.trim() === v,
          t.toFixed(3), { timeout: 10000 }).catch(() => {});
        shown = (await input.inputValue({ timeout: 2000 }).catch(() => "")).trim();
      } else {
        await page.mouse.move(5, 995);
      }
      const file = path.join(out, `${c.name}_3d_${t === null ? i : t}.png`);
      await settledShot(file, t === null ? 1 : 4);
      const shot = { time: t, shown, panel: file };
      if (i === times.length - 1) {   // the whole app once per case (the README's pictures)
        shot.app = path.join(out, `${c.name}_app_${t === null ? i : t}.png`);
        await page.screenshot({ path: shot.app });
      }
      r.shots.push(shot);
    }
    if (!layout.configById["3D!robot"]) await page.screenshot({ path: path.join(out, `${c.name}_app.png`) });
    log(c.name, "screenshots taken");
    if (!c.ws) await readTopicsAndProblems();

    // --- every plot's data, as the app exports it (its own CSV download)
    if (c.plots !== false) {
      // The plots read the blocks the app preloads, which it does not show.
      // A file case with an expectation (c.expect: per panel and series, the
      // points its channel holds, counted by the test with mcap) is exported
      // again until every series holds them, or until cfg.loadTimeout [s]; then
      // r.loading.short names what was still short. A file case without one
      // is exported until two rounds are equal (at most 10); a live source's
      // once, as it is.
      const ids = Object.keys(layout.configById).filter((id) => id.startsWith("Plot!"));
      const expect = c.expect ? JSON.parse(fs.readFileSync(path.join(cfg.files, c.expect), "utf8")) : null;
      const exportAll = async () => {
        const sizes = [];
        for (const id of ids) {
          const panel = panelOf(id);
          await panel.hover();
          const [download] = await Promise.all([
            page.waitForEvent("download", { timeout: 20000 }),
            panel.locator('[title="Download plot data as CSV"]').click(),
          ]);
          const file = path.join(out, `${c.name}_${id.replace("!", "_")}.csv`);
          await download.saveAs(file);
          r.plots[id] = file;
          sizes.push(fs.statSync(file).size);
        }
        return sizes.join(",");
      };
      const t0 = Date.now();
      if (expect) {
        for (let round = 1; ; round++) {
          r.exportRounds = round;
          await exportAll();
          const short = shortSeries(expect, r.plots);
          r.loading = { seconds: (Date.now() - t0) / 1000, short };
          if (short.length === 0) break;
          if (Date.now() - t0 > 1000 * (cfg.loadTimeout ?? 180)) {
            log(c.name, `still loading after ${r.loading.seconds.toFixed(0)} s:`,
                short.map((s) => `${s.topic} ${s.got} of ${s.want}`).join(", "));
            break;
          }
          await page.waitForTimeout(1000);
        }
      } else {
        if (!c.ws) await page.waitForTimeout(1000);
        let last = null;
        for (let round = 0; round < (c.ws ? 1 : 10); round++) {
          r.exportRounds = round + 1;
          const key = await exportAll();
          if (key === last) break;
          last = key;
          if (!c.ws) await page.waitForTimeout(1000);
        }
      }
      log(c.name, "plots exported,", r.exportRounds, "round(s)", `${((Date.now() - t0) / 1000).toFixed(1)} s`);
    }
    if (r.exited) {
      if (c.interrupt && r.child.code === null) {
        r.interruptedByDriver = true;
        procs.get(r).kill("SIGINT");   // Ctrl-C: the run ends cleanly and keeps its log
      }
      let timer;   // cleared: a pending timer would keep this process alive
      await Promise.race([r.exited, new Promise((res) => { timer = setTimeout(res, 1000 * (c.exitWait ?? 60)); })]);
      clearTimeout(timer);
      delete r.exited;
      procs.delete(r);
      log(c.name, "live run exited", r.child.code);
    }
  }
} catch (e) {
  result.errors.push(String(e && e.stack || e).slice(0, 2000));
  if (page) await page.screenshot({ path: path.join(out, "error.png") }).catch(() => {});
} finally {
  await browser.close();
  server.close();
  for (const child of procs.values()) child.kill("SIGINT");
}
result.seconds = (Date.now() - T0) / 1000;
// exit once the report is out (nothing else is pending; a stray handle must not hold the test)
process.stdout.write(JSON.stringify(result, null, 1) + "\n", () => process.exit(0));
