// Drives Foxglove Studio 1.48 (the last open-source build, @foxglove/studio-base)
// headless in Debian's Chromium and reports what the app shows, as JSON on stdout.
//
//   node drive.mjs CONFIG.json
//
// CONFIG: {"files": DIR served at /files, "layout": "NAME.json" (in DIR),
//          "out": DIR for screenshots and CSVs, "chromium": "/usr/bin/chromium",
//          "cases": [{"name": "mpc", "file": "NAME.mcap"} | {"name": "live", "ws": "ws://..."}
//                    | {"name": "live", "spawn": [argv of `twsbr run --live --port 0 ...`]}
//                    (its "live: ws://..." line on stderr gives the URL),
//                    with "times": [s, s] (3D screenshots), "plots": true|false]}
// Per case it reports: the Problems list (the app's own per-topic problems),
// the Topics list (name, schema, message count as the app shows them), for every
// plot panel of the imported layout the points per series (the app's own
// "Download plot data as CSV"), and the 3D panel's screenshots at the given times.
// The assertions are in tests/test_viewer.py.
import { spawn } from "node:child_process";
import fs from "node:fs";
import path from "node:path";
import { McapIndexedReader } from "@mcap/core";
import { chromium } from "playwright-core";
import { startServer } from "./serve.mjs";
import { startRelay } from "./subprotocol.mjs";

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
const relays = [];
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
  let layoutImported = false;

  for (const c of cfg.cases) {
    const r = { name: c.name, problems: null, topics: {}, plots: {}, shots: [] };
    result.cases.push(r);
    if (c.file) {   // the test writes the logs while the app loads: wait for this one
      const t = Date.now();
      while (!fs.existsSync(path.join(cfg.files, c.file))) {
        if (Date.now() - t > 600000) throw new Error(`${c.file} never appeared`);
        await new Promise((res) => setTimeout(res, 200));
      }
      log(c.name, "file ready");
      r.strict = await strictCheck(path.join(cfg.files, c.file));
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
        r.exited = new Promise((resolve) => child.on("exit", (code) => { r.child.code = code; resolve(); }));
        const t = Date.now();
        while (!/live: (ws:\S+)/.test(r.child.stderr)) {
          if (r.child.code !== null || Date.now() - t > 60000) throw new Error(`live run did not start: ${r.child.stderr}`);
          await new Promise((res) => setTimeout(res, 100));
        }
        c.ws = /live: (ws:\S+)/.exec(r.child.stderr)[1];
        log(c.name, "live run serving", c.ws);
      }
      const relay = await startRelay(c.ws);   // see subprotocol.mjs
      relays.push(relay);
      r.relay = `ws://127.0.0.1:${relay.address().port}`;
      await page.getByText("Open connection").first().click();
      await page.getByText("Foxglove WebSocket", { exact: true }).first().click();
      const url = page.getByLabel("WebSocket URL");
      await url.fill(r.relay);
      await page.getByRole("button", { name: "Open", exact: true }).click();
    }
    // loaded: the data source sidebar names the new source and lists its topics
    await sidebar("connection");
    await page.waitForFunction((name) => document.body.textContent.includes(name), c.file ?? r.relay, { timeout: 60000 })
      .catch(async (e) => { log("body:", (await page.evaluate(() => document.body.innerText)).slice(0, 600).replace(/\n/g, " | ")); throw e; });
    log(c.name, "opened");
    if (!layoutImported) {   // once: the app keeps the layout for the next sources
      await pick(cfg.layout);
      await sidebar("layouts");
      await page.locator('[title="Import layout"]').click();
      await page.getByText("motor voltages [V]").first().waitFor({ timeout: 30000 });
      await sidebar("connection");
      // the 3D panel's first-use hint covers part of the view
      await page.getByText("Open settings to configure topics and layers.").locator("..").locator("button").click().catch(() => {});
      layoutImported = true;
      log("layout imported");
    }
    if (c.ws) {   // live: let messages arrive for the duration asked
      await page.waitForTimeout(1000 * (c.wait ?? 3));
    } else {
      // the topic counts appear once the file is indexed
      await page.waitForFunction(() => [...document.querySelectorAll('[data-topic-stat="count"]')]
        .some((el) => /\d/.test(el.textContent)), null, { timeout: 60000 });
      await page.waitForTimeout(500);
    }
    // --- the 3D panel at the asked times (seek with the app's time field)
    const times = c.times ?? [null];
    for (const [i, t] of times.entries()) {
      if (t === null && i > 0) await page.waitForTimeout(1000 * (c.between ?? 1.5));
      if (t !== null) {
        await page.getByTestId("PlaybackTime-text").locator("input").click();
        await page.getByTestId("PlaybackTime-text").locator("input").fill(t.toFixed(3));
        await page.keyboard.press("Enter");
      }
      await page.mouse.move(5, 995);
      await page.waitForTimeout(1500);
      const shown = (await page.getByTestId("PlaybackTime-text").locator("input")
        .inputValue({ timeout: 2000 }).catch(() => "")).trim();
      const file = path.join(out, `${c.name}_3d_${t === null ? i : t}.png`);
      await panelOf("3D!robot").screenshot({ path: file });
      const whole = path.join(out, `${c.name}_app_${t === null ? i : t}.png`);
      await page.screenshot({ path: whole });
      r.shots.push({ time: t, shown, panel: file, app: whole });
    }
    log(c.name, "screenshots taken");
    r.topics = Object.fromEntries(await page.locator("[data-topic-stat=count]").evaluateAll(
      (els) => els.map((e) => [e.getAttribute("data-topic"), e.textContent.trim()])));
    await page.getByRole("tab", { name: "Problems" }).click();
    await page.waitForTimeout(500);
    const none = await page.getByText("No problems found").isVisible();
    r.problems = none ? [] : await page.locator(".MuiListItemText-primary").allTextContents();
    await page.getByRole("tab", { name: "Topics" }).click();
    log(c.name, "problems:", JSON.stringify(r.problems));

    // --- every plot's data, as the app exports it (its own CSV download)
    if (c.plots !== false) {
      await page.waitForTimeout(1500);  // the plots read the preloaded blocks
      const ids = Object.keys(JSON.parse(fs.readFileSync(path.join(cfg.files, cfg.layout), "utf8")).configById)
        .filter((id) => id.startsWith("Plot!"));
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
      }
      log(c.name, "plots exported");
    }
    if (r.exited) {
      await Promise.race([r.exited, new Promise((res) => setTimeout(res, 1000 * (c.exitWait ?? 60)))]);
      delete r.exited;
      log(c.name, "live run exited", r.child.code);
    }
  }
} catch (e) {
  result.errors.push(String(e && e.stack || e).slice(0, 2000));
  if (page) await page.screenshot({ path: path.join(out, "error.png") }).catch(() => {});
} finally {
  await browser.close();
  server.close();
  for (const relay of relays) relay.close();
}
result.seconds = (Date.now() - T0) / 1000;
process.stdout.write(JSON.stringify(result, null, 1) + "\n");
