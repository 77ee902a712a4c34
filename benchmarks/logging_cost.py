"""What MCAP logging costs: the same episode logged and unlogged, side by side.

Episode: LQR at Ts = 0.1 s (the ``twsbr run`` default) on the "pulse"
scenario (16 s of physics steps at the default timestep: 32 000 at 0.5 ms) on the MuJoCo
plant. Cases, run
interleaved (A, B, C, D, then D, C, B, A, ...) so that a busy machine slows
all of them alike:

* unlogged: ``sim.run`` alone;
* logged (the default): the exact record, every physics step, in Arrow
  blocks; the ``/state`` viewer channel at 500 Hz (protobuf), ``/tf`` at
  100 Hz, lz4 chunks;
* ``/state`` at every physics step too (one more SDK call per step);
* the same with zstd chunks (smaller files, slower);
* ``/state`` at the control rate (the record still whole);
* logged and streamed live (``twsbr run --live --log``, unpaced): the same
  logger feeding the Foxglove SDK's WebSocket server as well
  (:meth:`~twsbr_mj.log.live.LiveServer.follow`: the file's flushes every
  simulated second, viewer messages also sent every 0.25 s of wall time while
  a client is subscribed), with no client, and with one client (a
  ``websockets`` client in another process, subscribed to every channel, as
  Foxglove would be); the stream's ``/state`` and ``/tf`` at 50 Hz
  (``LIVE_RATES``);
* the same with one client at the stream rates of the previous version
  (``/state`` 100 Hz, ``/tf`` the log's 100 Hz), side by side.

"streamed" counts the messages the client got: "messages" less those of the
log's ``/state`` and ``/tf`` the stream leaves out.

A logged case's time is the whole cost a user pays: creating the
:class:`~twsbr_mj.log.writer.McapLogger` (file, lock), the run (metadata,
attachments, blocks, messages), and ``close()`` (last chunk, summary,
rename). Figures are medians; ratio = logged / unlogged. Target:
ratio <= 1.25 at the physics rate. "in logger" is the time the run's thread
spends in the logger (its construction, every observer call, ``close()``),
also per physics step ("in logger/step [us]"): the budget on a machine of
any speed (issue 26: <= 1.4 us at the default rates). Each logged file is
read back whole (``read_log``) and its time reported beside.

``python -m benchmarks.logging_cost [--smoke] [--timestep S --integrator NAME
--contact-timeconst S --contact-cone NAME]`` (issue 26's physics: ``--timestep
0.0005 --integrator implicitfast --contact-timeconst 0.001 --contact-cone
pyramidal``)
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import _harness
from twsbr_mj.controllers.base import DEFAULT_TS
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.core.choices import CONTACT_CONES
from twsbr_mj.core.tables import format_table
from twsbr_mj.log.reader import read_log
from twsbr_mj.log.writer import McapLogger
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

NAME = "logging_cost"
TARGET_RATIO = 1.25
# [us] the logger's own time per physics step at the default rates (issue 26,
# set at 0.5 ms physics steps of 5.7-6.5 us: the ratio target's share of them)
TARGET_LOGGER_US = 1.4
TS = DEFAULT_TS

CASES = {  # name -> McapLogger options (None: not logged); the first logged one is the default
  "unlogged": None,
  "record + /state 500 Hz (default)": {},
  "record + /state every physics step": {"rate": "physics"},
  "record + /state every step, zstd": {"rate": "physics", "compression": "zstd"},
  "record + /state at control rate": {"rate": "control"},
  "record + /state 500 Hz + live server (no client)": {"live": 0},
  "record + /state 500 Hz + live server, 1 client": {"live": 1},
  "previous stream rates (/state, /tf 100 Hz), 1 client": {"live": 1, "stream_rates": {"state": 100.0}},
}


_CLIENT = r"""
import asyncio, json, sys, websockets
async def main(url):
  async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
    n = got = 0
    async for frame in ws:
      if isinstance(frame, str):
        msg = json.loads(frame)
        if msg["op"] == "advertise":
          if n:   # a late channel (/metrics): the SDK's advertise race (tests/log/test_live.py);
            await asyncio.sleep(0.005)   # at once: 1 in 30 runs missed it; after 5 ms: 0 in 60
          subs = [{"id": n + k + 1, "channelId": ch["id"]} for k, ch in enumerate(msg["channels"])]
          n += len(subs)
          await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
          if n >= 5 > n - len(subs):   # once, when every start channel is asked for
            print("subscribed", flush=True)
      else:
        got += 1
  print(got, flush=True)
asyncio.run(main(sys.argv[1]))
"""


class _Client:
  """A Foxglove WebSocket client in another process (as Foxglove would be):
  subscribes to every channel and counts the messages it receives."""

  def __init__(self, url: str):
    import subprocess

    self.proc = subprocess.Popen([sys.executable, "-c", _CLIENT, url], stdout=subprocess.PIPE, text=True)

  def wait_subscribed(self) -> bool:
    return self.proc.stdout.readline().strip() == "subscribed"

  def close(self) -> int:
    """Messages received (the server closes the connection when it stops)."""
    out, _ = self.proc.communicate(timeout=30)
    return int((out.split() or ["0"])[-1])


class _InLogger:
  """The logger as the run's observer, with the wall time spent in its calls
  [s] added up (``seconds``): what logging and streaming cost the run's thread
  itself, apart from the simulation's own run-to-run spread."""

  def __init__(self, logger, seconds: list):
    self.logger, self.seconds = logger, seconds

  def _call(self, name, *args):
    t0 = time.perf_counter()
    getattr(self.logger, name)(*args)
    self.seconds[0] += time.perf_counter() - t0

  def start(self, rec):
    self._call("start", rec)

  def period(self, rec, period):
    self._call("period", rec, period)

  def finish(self, rec):
    self._call("finish", rec)


def _timed(fn) -> tuple[float, float]:
  """(wall, this thread's CPU) [s] of fn(), less the wall seconds fn() returns
  as not its own (the live client's start and end: the viewer's, not the run's)."""
  c0, w0 = time.thread_time(), time.perf_counter()
  excluded = fn() or 0.0
  return time.perf_counter() - w0 - excluded, time.thread_time() - c0


def _row(rows: list[dict], case_ends: str) -> dict:
  return next(r for r in rows if r["case"].endswith(case_ends))


def run(*, smoke: bool, physics: dict | None = None) -> dict:
  """``physics``: SimOptions fields other than the defaults (timestep,
  integrator, contact_timeconst, contact_cone), e.g. issue 26's 0.5 ms
  implicitfast steps."""
  robot = RobotModel(options=SimOptions(**(physics or {})))
  ctrl = LQRController(robot.params, Ts=TS)
  duration = 2.0 if smoke else scenarios.BUILTIN["pulse"].duration
  repeats = 2 if smoke else 13
  sc = scenarios.BUILTIN["pulse"].with_changes(duration=duration)
  tmp = Path(tempfile.mkdtemp(prefix="twsbr-logcost-"))
  counter = [0]
  inside = [0.0]  # [s] in the logger (construction, observer calls, close) of the last call
  sizes: dict[str, int] = {}
  files: dict[str, Path] = {}
  received: dict[str, int] = {}  # messages the live client got (last repeat)

  def case(name, opts):
    def once():
      inside[0] = 0.0
      if opts is None:
        sim.run(robot, ctrl, sc)
        return 0.0
      excluded = 0.0
      counter[0] += 1
      path = tmp / f"{counter[0]}.mcap"
      if "live" in opts:
        from twsbr_mj.log.live import LIVE_RATES, LiveServer

        with LiveServer(port=0) as live:
          more = {k: v for k, v in opts.items() if k not in ("live", "stream_rates")}
          more.update(live.logger_options(rates=opts.get("stream_rates", LIVE_RATES)))
          t0 = time.perf_counter()
          with live.follow(McapLogger(path, robot=robot, **more)) as logger:
            inside[0] += time.perf_counter() - t0
            t0 = time.perf_counter()
            client = _Client(live.url) if opts["live"] else None  # sees the channels
            if client is not None and not (
              client.wait_subscribed() and live.wait_for_subscribers(5, timeout=10)
            ):
              raise RuntimeError("the benchmark's WebSocket client did not subscribe")
            excluded = time.perf_counter() - t0
            sim.run(robot, ctrl, sc, observers=[_InLogger(logger, inside)])
            t0 = time.perf_counter()  # close(): the last chunk, the summary, the rename
          inside[0] += time.perf_counter() - t0
        if client is not None:
          received[name] = client.close()
        excluded += time.perf_counter() - t0
      else:
        t0 = time.perf_counter()
        with McapLogger(path, robot=robot, **opts) as logger:
          inside[0] += time.perf_counter() - t0
          sim.run(robot, ctrl, sc, observers=[_InLogger(logger, inside)])
          t0 = time.perf_counter()
        inside[0] += time.perf_counter() - t0
      sizes[name] = path.stat().st_size
      old = files.get(name)
      files[name] = path
      if old is not None:
        old.unlink()
      return excluded

    return lambda: (*_timed(once), inside[0])

  fns = {name: case(name, opts) for name, opts in CASES.items()}
  for f in fns.values():  # warm-up
    f()
  samples: dict[str, list] = {n: [] for n in fns}
  names = list(fns)
  for i in range(repeats):
    for n in names if i % 2 == 0 else names[::-1]:
      samples[n].append(fns[n]())

  n_steps = round(duration / robot.timestep)
  base_w = float(np.median([s[0] for s in samples["unlogged"]]))
  base_c = float(np.median([s[1] for s in samples["unlogged"]]))
  base_min = float(np.min([s[0] for s in samples["unlogged"]]))
  rows = []
  for name, opts in CASES.items():
    w = np.array([s[0] for s in samples[name]])
    c = np.array([s[1] for s in samples[name]])
    inside_s = float(np.median([s[2] for s in samples[name]]))
    row = {
      "case": name,
      "wall_ms": 1e3 * float(np.median(w)),
      "cpu_ms": 1e3 * float(np.median(c)),
      "ratio": float(np.median(w)) / base_w,
      "ratio_cpu": float(np.median(c)) / base_c,
      "ratio_min": float(np.min(w)) / base_min,
      # each repeat's ratio to the unlogged run of the same round, then the median:
      # the machine's drift over a round cancels (the figure the target is judged on)
      "ratio_paired": float(np.median(w / np.array([s[0] for s in samples["unlogged"]]))),
      # the unlogged run plus the time the run's thread spent in the logger
      "logger_ms": 1e3 * inside_s,
      "ratio_in_logger": 1.0 + inside_s / base_w,
      # the same time per physics step: the budget on a machine of any speed
      # (ratio_in_logger - 1 = logger_us_per_step / the unlogged run's us per step)
      "logger_us_per_step": 1e6 * inside_s / n_steps,
      "us_per_step": 1e6 * float(np.median(w)) / n_steps,
      "samples_wall_s": w.tolist(),
      "samples_cpu_s": c.tolist(),
    }
    if opts is not None:
      row["overhead_us_per_step"] = 1e6 * (float(np.median(w)) - base_w) / n_steps
      row["file_kib"] = sizes[name] / 1024
      t0 = time.perf_counter()
      data = read_log(files[name])
      row["read_ms"] = 1e3 * (time.perf_counter() - t0)
      row["messages"] = int(sum(ch.messages for ch in data.channels.values()))
      if name in received:
        row["streamed"] = received[name]
    rows.append(row)
  for f in files.values():
    f.unlink()
  os.rmdir(tmp)
  main_row = rows[1]
  table = format_table(
    rows,
    [
      ("case", "case", "s"),
      ("wall_ms", "wall [ms]", ".1f"),
      ("ratio", "ratio", ".2f"),
      ("cpu_ms", "CPU [ms]", ".1f"),
      ("ratio_cpu", "ratio (CPU)", ".2f"),
      ("ratio_min", "ratio (min)", ".2f"),
      ("ratio_paired", "ratio (paired)", ".2f"),
      ("logger_ms", "in logger [ms]", ".1f"),
      ("ratio_in_logger", "ratio (in logger)", ".3f"),
      ("logger_us_per_step", "in logger/step [us]", ".2f"),
      ("overhead_us_per_step", "logging/step [us]", ".2f"),
      ("messages", "messages", "d"),
      ("streamed", "streamed", "d"),
      ("file_kib", "file [KiB]", ".0f"),
      ("read_ms", "read back [ms]", ".0f"),
    ],
  )
  load = getattr(_harness, "loadavg", lambda: None)()
  unlogged_us = 1e6 * base_w / n_steps
  table += (
    f"\nLQR Ts = {TS} s, scenario pulse, {duration:g} s = {n_steps} physics steps of "
    f"{robot.timestep * 1e3:g} ms ({robot.options.integrator}), {unlogged_us:.2f} us each unlogged; "
    f"medians of {repeats} interleaved repeats; ratio = logged / unlogged "
    f"(wall; CPU = this thread's time; min = fastest repeat of each); "
    f"target <= {TARGET_RATIO} (the default: every physics step in the record): "
    f"{'met' if main_row['ratio'] <= TARGET_RATIO else 'NOT met'}; /state at every "
    f"step as well: {rows[2]['ratio']:.2f} (paired {rows[2]['ratio_paired']:.2f})"
    + f"; live, 1 client: {_row(rows, 'live server, 1 client')['ratio']:.2f} (at the "
    f"previous stream rates: {_row(rows, '100 Hz), 1 client')['ratio']:.2f}); no client: "
    f"{_row(rows, 'live server (no client)')['ratio']:.2f}; the unlogged run plus the "
    f"time in the logger: {main_row['ratio_in_logger']:.3f} logging, "
    f"{_row(rows, 'live server (no client)')['ratio_in_logger']:.3f} live with no client, "
    f"{_row(rows, 'live server, 1 client')['ratio_in_logger']:.3f} with 1 client; in the "
    f"logger per physics step: {main_row['logger_us_per_step']:.2f} us logging (target <= "
    f"{TARGET_LOGGER_US} us), {_row(rows, 'live server, 1 client')['logger_us_per_step']:.2f} us "
    f"with 1 client" + (f"; load {load}" if load else "")
  )
  return {
    "duration_s": duration,
    "steps": n_steps,
    "repeats": repeats,
    "rows": rows,
    "ratio": main_row["ratio"],
    "ratio_cpu": main_row["ratio_cpu"],
    "ratio_min": main_row["ratio_min"],
    "ratio_paired": main_row["ratio_paired"],
    "ratio_state_every_step": rows[2]["ratio"],
    "ratio_live": _row(rows, "live server (no client)")["ratio"],
    "ratio_live_client": _row(rows, "live server, 1 client")["ratio"],
    "ratio_paired_live_client": _row(rows, "live server, 1 client")["ratio_paired"],
    "ratio_previous_rates_live_client": _row(rows, "100 Hz), 1 client")["ratio"],
    # the run's own thread (CPU): what a busy machine's other jobs do not blur
    "ratio_cpu_live": _row(rows, "live server (no client)")["ratio_cpu"],
    "ratio_cpu_live_client": _row(rows, "live server, 1 client")["ratio_cpu"],
    "ratio_cpu_previous_rates_live_client": _row(rows, "100 Hz), 1 client")["ratio_cpu"],
    "ratio_in_logger": main_row["ratio_in_logger"],
    "logger_us_per_step": main_row["logger_us_per_step"],
    "logger_us_per_step_live_client": _row(rows, "live server, 1 client")["logger_us_per_step"],
    "unlogged_us_per_step": unlogged_us,
    "timestep_s": robot.timestep,
    "physics": {"timestep": robot.timestep, "integrator": robot.options.integrator, **(physics or {})},
    "ratio_in_logger_live": _row(rows, "live server (no client)")["ratio_in_logger"],
    "ratio_in_logger_live_client": _row(rows, "live server, 1 client")["ratio_in_logger"],
    "live_meets_target": bool(_row(rows, "live server, 1 client")["ratio"] <= TARGET_RATIO),
    "meets_target": bool(main_row["ratio"] <= TARGET_RATIO),
    "table": table,
  }


def main(argv=None) -> int:
  p = _harness.parser(NAME)
  p.add_argument("--timestep", type=float, help="physics step [s] (default: SimOptions')")
  p.add_argument("--integrator", help="MuJoCo integrator (default: SimOptions')")
  p.add_argument("--contact-timeconst", type=float, help="wheel-floor contact time constant [s]")
  p.add_argument(
    "--contact-cone", choices=CONTACT_CONES, help="wheel-floor friction cone (default: SimOptions')"
  )
  args = p.parse_args(argv)
  physics = {
    k: v
    for k, v in (
      ("timestep", args.timestep),
      ("integrator", args.integrator),
      ("contact_timeconst", args.contact_timeconst),
      ("contact_cone", args.contact_cone),
    )
    if v is not None
  }
  _harness.execute(
    NAME, lambda smoke: run(smoke=smoke, physics=physics), smoke=args.smoke, out=Path(args.out)
  )
  return 0


if __name__ == "__main__":
  sys.exit(main())
