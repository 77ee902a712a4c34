"""End to end in a real Foxglove app: Foxglove Studio 1.48 (npm
@foxglove/studio-base 1.48.0, the last open-source build, pinned in
tests/viewer/package-lock.json), headless in Debian's Chromium, driven by
tests/viewer/drive.mjs (Playwright).

Logs written here by the CLI (`twsbr run --log` with the MPC, `twsbr bench
paper`) are opened through the app's own open-file flow, the layout is
imported through its Layouts -> Import layout, and the app must show: no
problem in its Problems list; data points in every series of every plot (the
app's own "Download plot data as CSV"); the robot in the 3D panel (chassis
pixels, by the chassis colour from the compiled MJCF, at two times with
different poses). A `twsbr run --sensing nxt --log` log is opened with the
sensing layout (true vs estimated states): the same checks, without a 3D
panel. A live run (`twsbr run --live`) is watched through the app's Foxglove
WebSocket data source, connected straight to the run (Studio 1.48 offers only
the subprotocol foxglove.websocket.v1): read while it serves, then ended with
Ctrl-C (SIGINT); its plots must be on sim time (the CSV's x values are the
/state stamps of the log the run wrote, one point per message, the x axis
sim time from the app's start time). The logs of the previous format
(tests/data, with the three defects the app refused) must make the same checks
fail. Screenshots and CSVs: out/viewer/ (or $TWSBR_VIEWER_OUT).

The app preloads a file in blocks and shows no sign of it: the plots of a file
case are exported again until every series holds the points its channel has
(counted here with mcap and google.protobuf, written beside the log as
NAME.expect.json before the driver opens it), for at most LOAD_TIMEOUT_S
($TWSBR_VIEWER_LOAD_S); a case still short then fails with "still loading
after N s: /control 0 of 160 (...)".

Needs Node, Debian's chromium and `npm ci` in tests/viewer (`.ci/run` does
it); skipped otherwise (`make test` says so).
"""

import colorsys
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
VIEWER = ROOT / "tests" / "viewer"
OUT = Path(os.environ.get("TWSBR_VIEWER_OUT") or ROOT / "out" / "viewer")
CHROMIUM = os.environ.get("TWSBR_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
APP = VIEWER / "node_modules" / "@foxglove" / "studio-base" / "assets" / "index.js"
MPC_TIMES = (0.5, 11.0)  # [s] yaw 0 and 0.5 rad on 'pulse' (the 3D poses differ)
PAPER_LOG = "case2_mpc_u_psi_mujoco.mcap"  # the MPC with input and pitch limits
PAPER_TIMES = (0.5, 3.8)  # [s] on case 2 the yaw has turned by ~0.5 rad at 3.8 s
LAYOUTS = {
  "main": "foxglove_layout.json",
  "limits": "foxglove_layout_limits.json",  # the main one with the controller's bounds
  "sensing": "foxglove_layout_sensing.json",
}
# the topics the main layout's panels show (the app subscribes to those only;
# /control and /metrics are listed, with no count)
LIVE_TOPICS = ["/state", "/tf", "/scene", "/limits"]
# [s] how long the driver exports a file case's plots again while a series is
# short of its channel's points (the app preloads in blocks; a loaded 2-core
# machine needs 2-20 s for a 16 s run); then the case reports what was short
LOAD_TIMEOUT_S = float(os.environ.get("TWSBR_VIEWER_LOAD_S") or 180)


def _missing() -> str:
  if shutil.which("node") is None:
    return "node not found"
  if not Path(CHROMIUM).exists():
    return f"chromium not found ({CHROMIUM})"
  if not APP.exists():
    return "tests/viewer/node_modules missing (run `npm ci` in tests/viewer)"
  return ""


pytestmark = [
  pytest.mark.viewer,
  pytest.mark.skipif(bool(_missing()), reason=f"viewer test skipped: {_missing()}"),
]


def _twsbr(*args) -> list[str]:
  return [sys.executable, "-m", "twsbr_mj.cli", *args]


@pytest.fixture(scope="module")
def viewer():
  """Writes the logs (while the app loads: the driver waits for each file),
  runs the driver once for every case; its JSON report."""
  if OUT.exists():
    shutil.rmtree(OUT)
  files = OUT / "files"
  files.mkdir(parents=True)
  for name in ("log_v1_tilt.mcap", "log_v1_tilt_json.mcap"):
    shutil.copy(ROOT / "tests" / "data" / name, files / name)
  for key, name in LAYOUTS.items():
    shutil.copy(ROOT / "twsbr_mj" / "log" / name, files / f"layout_{key}.json")
  jobs = [
    subprocess.Popen(
      _twsbr("run", "--controller", "mpc", "--scenario", "pulse", "--log", str(files / "mpc.mcap")),
      stdout=subprocess.PIPE,
      stderr=subprocess.STDOUT,
      text=True,
    ),
    subprocess.Popen(
      _twsbr("run", "--sensing", "nxt", "--scenario", "pulse", "--log", str(files / "sensing.mcap")),
      stdout=subprocess.PIPE,
      stderr=subprocess.STDOUT,
      text=True,
    ),
    subprocess.Popen(
      _twsbr("bench", "paper", "--plants", "mujoco", "--no-figures", "--out", str(OUT / "paper")),
      stdout=subprocess.PIPE,
      stderr=subprocess.STDOUT,
      text=True,
    ),
  ]
  outputs = []
  # what each plot must hold once the app has loaded the file (see _expected_points);
  # the driver opens a file case only once its expectation file is there
  expect = {
    "mpc": ("mpc.mcap", "main"),
    "sensing": ("sensing.mcap", "sensing"),
    "paper": ("paper.mcap", "limits"),
  }

  def finish_jobs():
    for j, name in zip(jobs, ("mpc", "sensing", None)):
      outputs.append((j.wait(timeout=600), j.stdout.read()))
      if name and outputs[-1][0] == 0:
        _write_expectation(files, *expect[name])
    if (OUT / "paper" / PAPER_LOG).exists():  # in place at once, when complete
      shutil.copy(OUT / "paper" / PAPER_LOG, files / "paper.part")
      os.replace(files / "paper.part", files / "paper.mcap")
      _write_expectation(files, *expect["paper"])

  waiter = threading.Thread(target=finish_jobs, daemon=True)
  waiter.start()
  cases = [
    {"name": "v1", "file": "log_v1_tilt.mcap", "times": [], "plots": False},
    {"name": "v1json", "file": "log_v1_tilt_json.mcap", "times": []},
    {"name": "mpc", "file": "mpc.mcap", "expect": "mpc.expect.json", "times": list(MPC_TIMES)},
    {
      "name": "paper",
      "file": "paper.mcap",
      "expect": "paper.expect.json",
      "times": list(PAPER_TIMES),
      "layout": "layout_limits.json",
    },
    # paced to a tenth of real time (160 s: the driver needs 20-75 s, on a
    # busy machine): it reads the run while it serves, then ends it with Ctrl-C
    {
      "name": "live",
      "spawn": _twsbr(
        "run",
        "--controller",
        "mpc",
        "--scenario",
        "pulse",
        "--live",
        "--port",
        "0",
        "--speed",
        "0.1",
        "--log",
        str(files / "live.mcap"),
      ),
      "topics": LIVE_TOPICS,
      "interrupt": True,
      "times": [None, None],
      "between": 2.0,
    },
    {
      "name": "sensing",
      "file": "sensing.mcap",
      "expect": "sensing.expect.json",
      "layout": "layout_sensing.json",
    },
  ]
  cfg = {
    "files": str(files),
    "layout": "layout_main.json",
    "out": str(OUT),
    "chromium": CHROMIUM,
    "cases": cases,
    "loadTimeout": LOAD_TIMEOUT_S,
  }
  (OUT / "config.json").write_text(json.dumps(cfg, indent=1))
  t0 = time.perf_counter()
  res = subprocess.run(
    ["node", str(VIEWER / "drive.mjs"), str(OUT / "config.json")],
    capture_output=True,
    text=True,
    timeout=900,
    cwd=VIEWER,
  )
  driver_s = time.perf_counter() - t0
  (OUT / "driver.log").write_text(res.stderr)
  waiter.join(timeout=600)
  for code, out in outputs:
    assert code == 0, out
  assert res.returncode == 0, res.stderr[-3000:]
  report = json.loads(res.stdout)
  (OUT / "report.json").write_text(json.dumps(report, indent=1))
  print(
    f"viewer: {report['app']} in Chromium {report['chromium']}, {report['seconds']:.0f} s "
    f"(driver process {driver_s:.0f} s)"
  )
  assert not [e for e in report["errors"] if not e.startswith("pageerror")], report["errors"]
  return {c["name"]: c for c in report["cases"]}, files


def _layout(key: str = "main") -> dict:
  return json.loads((ROOT / "twsbr_mj" / "log" / LAYOUTS[key]).read_text())


def _csv_points(path) -> dict[str, dict]:
  """series label -> {"values", "times" [s], "breaks"} of the app's CSV export."""
  out: dict[str, dict] = {}
  with open(path, newline="") as f:
    for row in csv.DictReader(f):
      series = out.setdefault(row["topic"], {"values": [], "times": [], "breaks": 0})
      if row["elapsed time"] in ("NaN", ""):
        # the app's break at the seam of two preloaded blocks: no data point,
        # in place of the message at the seam (measured: a 16 s sensing log's
        # /control, 159 points + 1 break for its 160 messages)
        series["breaks"] += 1
        continue
      # the app writes a NaN value as an empty field
      series["values"].append(float(row["value"] or "nan"))
      series["times"].append(float(row["receive time"]))
  return out


def _csv_series(path) -> dict[str, list[float]]:
  return {label: p["values"] for label, p in _csv_points(path).items()}


def _plotted(case) -> dict[str, dict[str, list[float]]]:
  """panel id -> series label -> the values the app plots."""
  return {pid: _csv_series(path) for pid, path in case["plots"].items()}


def _file_counts(path) -> dict[str, int]:
  """Messages per topic, from mcap's reader (not ours)."""
  from mcap.reader import make_reader

  with open(path, "rb") as f:
    s = make_reader(f).get_summary()
  return {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items()}


def _series_values(path, layout_key: str) -> dict[str, dict[str, tuple[str, list]]]:
  """panel id -> series label -> (topic, [(log time [ns], value) of each message]),
  decoded by mcap_protobuf (google.protobuf), not by this project's reader."""
  import re

  from mcap.reader import make_reader
  from mcap_protobuf.decoder import DecoderFactory

  wanted = {}
  for pid, cfg in _layout(layout_key)["configById"].items():
    if pid.startswith("Plot!"):
      for series in cfg["paths"]:
        m = re.fullmatch(r"(/\w+)\.(\w+)(?:\[(\d+)\])?", series["value"])
        assert m, f"{pid}: message path {series['value']!r} is not topic.field[index]"
        wanted.setdefault(m[1], []).append((pid, series["label"], m[2], m[3]))
  out: dict = {}
  with open(path, "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for _, channel, message, decoded in reader.iter_decoded_messages(topics=list(wanted)):
      for pid, label, field, index in wanted[channel.topic]:
        v = getattr(decoded, field)
        v = v[int(index)] if index is not None else v
        out.setdefault(pid, {}).setdefault(label, (channel.topic, []))[1].append((message.log_time, float(v)))
  for topic, series in wanted.items():  # a channel without messages: no points
    for pid, label, _, _ in series:
      out.setdefault(pid, {}).setdefault(label, (topic, []))
  return out


def _expected_points(path, layout_key: str) -> dict[str, dict[str, dict]]:
  """What each plot series holds once the app has loaded the whole file: one
  point per message whose value is finite (the app draws no NaN), the last of
  them at `last` [s] (log time)."""
  exp: dict = {}
  for pid, by_label in _series_values(path, layout_key).items():
    for label, (topic, values) in by_label.items():
      finite = [t for t, v in values if math.isfinite(v)]
      exp.setdefault(pid, {})[label] = {
        "topic": topic,
        "messages": len(values),
        "points": len(finite),
        "last": finite[-1] / 1e9 if finite else None,
      }
  return exp


def _write_expectation(files: Path, log: str, layout_key: str) -> None:
  """files/NAME.expect.json, in place at once (the driver waits for it)."""
  target = files / log.replace(".mcap", ".expect.json")
  part = target.with_suffix(".part")
  part.write_text(json.dumps(_expected_points(files / log, layout_key)))
  os.replace(part, target)


def _chassis_mask(png) -> np.ndarray:
  """Pixels of the chassis colour (hue of the MJCF's chassis rgba, shaded)."""
  from PIL import Image

  from twsbr_mj.log.scene import SceneModel
  from twsbr_mj.robot.mjmodel import RobotModel

  rgba = next(p.color for p in SceneModel(RobotModel()).primitives if p.name == "chassis")
  hue = colorsys.rgb_to_hsv(*rgba[:3])[0]
  img = np.asarray(Image.open(png).convert("RGB"), dtype=float) / 255.0
  mx, mn = img.max(axis=2), img.min(axis=2)
  sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-9), 0.0)
  r, g, b = img[..., 0], img[..., 1], img[..., 2]
  d = np.maximum(mx - mn, 1e-9)
  h = np.where(mx == r, ((g - b) / d) % 6, np.where(mx == g, (b - r) / d + 2, (r - g) / d + 4)) / 6
  dh = np.minimum(np.abs(h - hue), 1 - np.abs(h - hue))
  return (dh < 0.05) & (sat > 0.5) & (mx > 0.3)


def _check_file_case(case, path, *, layout="main"):
  assert case["problems"] == [], case["problems"]
  strict = case["strict"]
  assert strict["badJson"] == [] and strict["noUnits"] == [], strict
  assert strict["metadataValues"] > 50
  counts = _file_counts(path)
  shown = {t: int(v.replace(",", "")) for t, v in case["topics"].items()}
  assert shown == counts  # every channel, every message, as the app lists them
  loading = case.get("loading")
  if loading is not None:  # the driver's wait on the app's plots (file cases with an expectation)
    short = "; ".join(
      f"{s['topic']} {s['got']} of {s['want']} ({s['panel']} {s['label']!r})" for s in loading["short"]
    )
    assert not loading["short"], f"still loading after {loading['seconds']:.0f} s: {short}"
  expected = path.with_name(path.name.replace(".mcap", ".expect.json"))
  if expected.exists():  # the same, from the CSVs and mcap_protobuf (not the driver's count)
    for pid, by_label in json.loads(expected.read_text()).items():
      points = _csv_points(case["plots"][pid])
      for label, want in by_label.items():
        got = points.get(label, {"values": [], "times": [], "breaks": 0})
        assert len(got["values"]) + got["breaks"] >= want["points"], (
          f"{pid} {label!r}: {len(got['values'])} points + {got['breaks']} breaks "
          f"of {want['topic']}'s {want['points']}"
        )
        assert got["breaks"] <= 4, (pid, label, got["breaks"])  # a few seams, no holes
        if want["last"] is not None:  # the end of the run is plotted
          assert min(abs(t - want["last"]) for t in got["times"]) < 1e-6, (pid, label)
  plotted = _plotted(case)
  layout = _layout(layout)
  for pid, cfg in layout["configById"].items():
    if not pid.startswith("Plot!"):
      continue
    for series in cfg["paths"]:
      values = plotted[pid].get(series["label"], [])
      assert values, f"{pid}: {series['label']} ({series['value']}) has no data point"
      assert all(math.isfinite(v) for v in values), series["label"]
  if "3D!robot" not in layout["configById"]:
    assert case["shots"] == []
    return
  masks = [_chassis_mask(s["panel"]) for s in case["shots"]]
  assert len(masks) == 2
  for s, m in zip(case["shots"], masks):
    assert m.mean() > 0.005, f"no robot in {s['panel']} ({m.mean():.4f} of the pixels)"
  inter, union = (masks[0] & masks[1]).sum(), (masks[0] | masks[1]).sum()
  assert inter / union < 0.95, f"the two poses look the same (IoU {inter / union:.3f})"


def test_mpc_run_log_in_the_app(viewer):
  """The MPC without bounds in the main layout: every series has finite
  points (the layout has no series of a bound the controller lacks, which
  the app would show as an empty legend entry)."""
  cases, files = viewer
  from twsbr_mj.log.reader import read_record

  s = read_record(files / "mpc.mcap").settings
  assert s.u_limit is None and (s.controller.get("settings") or {}).get("psi_limit") is None
  _check_file_case(cases["mpc"], files / "mpc.mcap")


def test_bench_paper_log_in_the_app(viewer):
  cases, files = viewer
  from twsbr_mj.log.reader import read_record

  rec = read_record(files / "paper.mcap")  # the two times show two different yaws
  phi = np.interp(PAPER_TIMES, rec.t, rec.x[:, 4])
  assert abs(phi[1] - phi[0]) > 0.2, phi
  # input and pitch limits, in the layout with the controller's bounds: all finite
  _check_file_case(cases["paper"], files / "paper.mcap", layout="limits")
  labels = {p["label"] for cfg in _layout("limits")["configById"].values() for p in cfg.get("paths", [])}
  assert {"+u_limit", "-u_limit", "+psi_limit", "-psi_limit"} <= labels


def test_voltage_plot_shows_the_supply_inside_its_range(viewer):
  cfg = _layout()["configById"]["Plot!voltage"]
  from twsbr_mj.robot.params import RobotParams

  v = RobotParams().v_supply
  assert cfg["minYValue"] < -v and cfg["maxYValue"] > v
  cases, _ = viewer
  supply = _plotted(cases["paper"])["Plot!voltage"]["+v_supply"]
  assert set(supply) == {v}


def test_logs_with_the_old_defects_fail_the_same_checks(viewer):
  """The previous format (tests/data): the app drops /metrics (type arrays in
  its JSON schema), the JSON viewer channels give empty plots, and JSON.parse
  refuses the NaN tokens of the metadata; no units on /tf, /scene, /metrics."""
  cases, _ = viewer
  v1, v1json = cases["v1"], cases["v1json"]
  assert any("/metrics" in p and "Unsupported type" in p for p in v1["problems"]), v1["problems"]
  assert "/metrics" not in v1["topics"]
  assert any(b.startswith("metadata metrics.") for b in v1["strict"]["badJson"]), v1["strict"]
  assert {"/tf", "/scene", "/metrics"} <= set(v1["strict"]["noUnits"])
  assert any("/state" in p and "Unsupported type" in p for p in v1json["problems"])
  assert "/state" not in v1json["topics"]
  plotted = _plotted(v1json)
  assert not plotted["Plot!psi"].get("psi"), "JSON /state was plotted"
  for case in (v1, v1json):  # the checks the new logs pass refuse these
    with pytest.raises(AssertionError):
      _check_file_case(case, None)


def test_sensing_log_in_the_sensing_layout(viewer):
  """`twsbr run --sensing nxt --log` opened with foxglove_layout_sensing.json:
  true vs estimated pitch, pitch rate (and the gyro), wheel angle, the gyro
  offset estimate; every series has data."""
  cases, files = viewer
  layout = _layout("sensing")
  plots = {pid for pid in layout["configById"] if pid.startswith("Plot!")}
  assert plots and set(cases["sensing"]["plots"]) == plots
  _check_file_case(cases["sensing"], files / "sensing.mcap", layout="sensing")


def test_live_run_through_the_websocket_source(viewer):
  cases, files = viewer
  live = cases["live"]
  # read while the run served, then Ctrl-C: a clean end, the log kept
  assert live["servingWhenRead"] and live.get("interruptedByDriver"), live
  assert live["child"]["code"] == 130, live["child"]["stderr"]
  assert "Traceback" not in live["child"]["stderr"]
  assert live["problems"] == [], live["problems"]
  for topic in LIVE_TOPICS:
    assert int(live["topics"][topic].replace(",", "")) > 0, live["topics"]
  assert "/control" in live["topics"], live["topics"]
  plotted = _plotted(live)
  for pid in ("Plot!psi", "Plot!position", "Plot!phi", "Plot!voltage"):
    first = _layout()["configById"][pid]["paths"][0]["label"]
    assert len(plotted[pid].get(first, [])) > 10, (pid, first)
  masks = [_chassis_mask(s["panel"]) for s in live["shots"]]
  assert all(m.mean() > 0.005 for m in masks), [m.mean() for m in masks]
  from twsbr_mj.log.reader import read_record

  rec = read_record(files / "live.mcap")  # --live --log also wrote the log
  assert rec.status.value == "interrupted" and rec.end_time > 1.0
  # sim time: the app stamps each message with the server's latest Time, so
  # a plot's x values are the messages' own stamps: those of the log's /state
  # (read with mcap's reader) at the stream's 50 Hz, one point per message (no
  # staircase of batches, no wall-clock date), up to where the run was stopped
  from mcap.reader import make_reader

  with open(files / "live.mcap", "rb") as f:
    stamps = {m.log_time for _, _, m in make_reader(f).iter_messages(topics=["/state"])}
  for pid in ("Plot!psi", "Plot!position", "Plot!phi", "Plot!voltage"):
    first = _layout()["configById"][pid]["paths"][0]["label"]
    ns, elapsed = _csv_receive_ns(live["plots"][pid], first)
    assert len(ns) > 10, (pid, first)
    # the x axis (elapsed time) is the sim time from the app's start time: one
    # start for every point, a sim time no later than the first point (0, or
    # the instant the app joined the run: it takes its start from its first
    # update with topics, which may come after the first messages)
    starts = [t / 1e9 - e for e, t in zip(elapsed, ns)]
    assert max(starts) - min(starts) < 1e-3 and -1e-3 < starts[0] <= ns[0] / 1e9 + 1e-3, (pid, starts[:3])
    assert set(ns) <= stamps, (pid, sorted(set(ns) - stamps)[:5])
    assert all(t % 20_000_000 == 0 for t in ns), (pid, [t for t in ns if t % 20_000_000][:5])
    assert all(b > a for a, b in zip(ns, ns[1:])), (pid, "x values not increasing: a staircase")
    assert ns[-1] <= round(rec.end_time * 1e9), (pid, ns[-1], rec.end_time)


def _csv_receive_ns(path, label: str) -> tuple[list[int], list[float]]:
  """The "receive time" of each data point of series `label` in the app's CSV
  export, exactly [ns] (the app writes SEC.NSEC), and its "elapsed time" [s]
  (the plot's x value)."""
  out, elapsed = [], []
  with open(path, newline="") as f:
    for row in csv.DictReader(f):
      if row["topic"] == label and row["elapsed time"] not in ("NaN", ""):
        sec, _, nsec = row["receive time"].partition(".")
        out.append(int(sec) * 1_000_000_000 + int(nsec.ljust(9, "0")))
        elapsed.append(float(row["elapsed time"]))
  return out, elapsed
