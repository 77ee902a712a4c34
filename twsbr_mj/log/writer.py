"""MCAP logging of a run: the only module that writes MCAP (foxglove-sdk, mcap).

:class:`McapLogger` is an observer of :func:`twsbr_mj.sim.run`::

    logger = McapLogger("run.mcap", robot=robot, controller=ctrl, scenario=sc)
    try:
      ep = sim.run(robot, ctrl, sc, observers=[logger], stop=logger.stop_requested)
    finally:
      logger.close()

Channels (timestamps = simulation time, log_time = publish_time):

======================  ==========================  ==================================
topic                   schema (encoding)           rate
======================  ==========================  ==================================
/tf                     foxglove.FrameTransforms    logging rate
/scene                  foxglove.SceneUpdate        start, then about every sim second
/state                  twsbr.State                 logging rate: x, position, applied
                                                    voltages, reference (and qpos)
/control                twsbr.Control               control rate (every controller call)
/limits                 twsbr.Limits                with /scene
/metrics                twsbr.Metrics (JSON)        once, at the end
======================  ==========================  ==================================

The scalar channels are protobuf by default (``scalar_encoding="json"`` gives
JSON with JSON schemas; its per-message encoding costs more than a physics
step, see README "Logging"). Every SDK call costs about 1 us, so a physics
step is two messages (/tf and /state), not one per signal group.
The logging rate is every physics step (default), ``"control"`` or a rate in
Hz that divides the physics rate; the logged rows are those with physics index
i % decimation == 0, so a run of duration T gives T * rate + 1 rows.

Crash safety: the file is written as ``NAME.mcap.part`` and renamed to
``NAME.mcap`` by :meth:`McapLogger.close` only once the run has finished.
Rows are buffered for at most ``flush_every`` simulated seconds, then written
and the chunk flushed to the OS: a ``kill -9`` loses at most that much
(``twsbr recover`` restores the rest). SIGINT and SIGTERM set a flag that the
runner polls through :meth:`stop_requested` (the run ends INTERRUPTED and the
file is completed); a second signal, or a run that does not poll the flag
within two control periods, raises (KeyboardInterrupt / SystemExit) and the
.part is still closed as valid MCAP by :meth:`McapLogger.close`.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.metadata
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

import foxglove
import numpy as np
from foxglove.channels import SceneUpdateChannel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (Color, CubePrimitive, CylinderPrimitive, FrameTransforms, Pose,
                               Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp,
                               Vector3)

from twsbr_mj import metrics as metrics_mod
from twsbr_mj.analytic import STATE_NAMES
from twsbr_mj.jsonio import dumps
from twsbr_mj.log import encoding as enc
from twsbr_mj.log.layout import LAYOUT_FILE, layout_text
from twsbr_mj.log.scene import SceneModel, qpos_from_state
from twsbr_mj.params import check_seconds

PART_SUFFIX = ".part"
PROFILE = "twsbr"
VERSION_PACKAGES = ("twsbr-mj", "mujoco", "numpy", "scipy", "osqp", "control", "mcap",
                    "mcap-protobuf-support", "foxglove-sdk", "protobuf", "matplotlib")
TOPICS = {"tf": "/tf", "scene": "/scene", "state": "/state", "control": "/control",
          "limits": "/limits", "metrics": "/metrics"}
SCALAR_SPECS = {"state": enc.STATE, "control": enc.CONTROL, "limits": enc.LIMITS}


class LogWriteError(ValueError):
  """The log cannot be written (bad path, a .part left by another run)."""


def part_path(path: str | os.PathLike) -> Path:
  """Where a log is written until it is complete: NAME.mcap -> NAME.mcap.part."""
  p = Path(path)
  return p.with_name(p.name + PART_SUFFIX)


def _ns(t: np.ndarray | float) -> np.ndarray:
  return np.rint(np.asarray(t, dtype=float) * 1e9).astype(np.int64)


# distribution -> module whose __version__ is read if it is already imported
# (importlib.metadata parses each METADATA file: ~2 ms per package)
_MODULES = {"mujoco": "mujoco", "numpy": "numpy", "scipy": "scipy", "osqp": "osqp",
            "control": "control", "mcap": "mcap", "mcap-protobuf-support": "mcap_protobuf",
            "protobuf": "google.protobuf", "matplotlib": "matplotlib"}


@functools.lru_cache(maxsize=1)
def _versions() -> tuple[tuple[str, str], ...]:
  out = []
  for pkg in VERSION_PACKAGES:
    mod = sys.modules.get(_MODULES.get(pkg, ""))
    version = getattr(mod, "__version__", None)
    if not isinstance(version, str):
      try:
        version = importlib.metadata.version(pkg)
      except importlib.metadata.PackageNotFoundError:
        version = "not installed"
    out.append((pkg, version))
  return tuple(out)


@functools.lru_cache(maxsize=1)
def git_describe() -> str:
  """``git describe --always --dirty`` of the source tree, or "" outside a checkout."""
  try:
    res = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], capture_output=True,
                         text=True, timeout=5, cwd=Path(__file__).resolve().parent)
    return res.stdout.strip() if res.returncode == 0 else ""
  except (OSError, subprocess.SubprocessError):
    return ""


def _strings(d: Mapping[str, Any]) -> dict[str, str]:
  """A metadata record's map: every value as exact JSON text."""
  return {str(k): enc.dumps_exact(v) for k, v in d.items()}


def _decimation(rate, dt: float, Ts: float) -> int:
  if rate == "physics":
    return 1
  if rate == "control":
    return max(1, round(Ts / dt))
  if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not np.isfinite(rate) or rate <= 0:
    raise ValueError(f"rate must be 'physics', 'control' or a positive number of Hz, got {rate!r}")
  m = round(1.0 / (rate * dt))
  if m < 1 or abs(m * rate * dt - 1.0) > 1e-9:
    raise ValueError(f"rate = {rate!r} Hz does not divide the physics rate {1 / dt:g} Hz "
                     f"(dt = {dt!r} s)")
  return int(m)


class McapLogger:
  """Writes one run to an MCAP file that Foxglove opens (3D robot, plots).

  Args:
    path: final file name, normally NAME.mcap (written as NAME.mcap.part).
    robot: the :class:`twsbr_mj.mjmodel.RobotModel` being simulated.
    controller: the controller (its ``settings()`` or ``name`` is recorded).
    scenario: the :class:`twsbr_mj.scenarios.Scenario`.
    rate: "physics" (default: every physics step), "control" or Hz.
    scalar_encoding: "protobuf" (default) or "json".
    flush_every: simulated seconds between flushes (and scene re-logs).
    seed: recorded in the metadata (the runs are deterministic; None if unused).
    u_limit: the limit for the metrics' fraction-at-limit (default: the
      controller's ``u_limit``).
    lead: [s] passed to :func:`twsbr_mj.metrics.metrics_of` (a previewing
      controller's windows; ``twsbr bench paper`` uses preview * Ts). The
      metrics stored in the log, and those ``twsbr report`` recomputes, use
      these two settings, so pass what the caller's own metrics use.
    extra: more metadata (str -> JSON-able), recorded as the "extra" record.
    handle_signals: install SIGINT/SIGTERM handlers (only in the main thread);
      the previous handlers come back in :meth:`close`.
    compression: chunk compression: "lz4" (default), "zstd" or None. zstd
      makes files ~25% smaller but compresses as messages are written and
      costs ~2 us per physics step more (benchmarks/logging_cost.py).
  """

  def __init__(self, path: str | os.PathLike, *, robot, controller, scenario,
               rate: str | float = "physics", scalar_encoding: str = "protobuf",
               flush_every: float = 1.0, seed: int | None = None, u_limit: float | None = None,
               lead: float = 0.0, extra: Mapping[str, Any] | None = None,
               handle_signals: bool = True, compression: str | None = "lz4"):
    if not isinstance(path, (str, os.PathLike)) or not str(path):
      raise ValueError(f"log path must be a file name, got {path!r}")
    if scalar_encoding not in ("protobuf", "json"):
      raise ValueError(f"scalar_encoding must be 'protobuf' or 'json', got {scalar_encoding!r}")
    check_seconds("flush_every", flush_every)
    comp = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, None: None}
    if compression not in comp:
      raise ValueError(f"compression must be 'lz4', 'zstd' or None, got {compression!r}")
    self.path = Path(path)
    self.part = part_path(self.path)
    if self.path.is_dir():
      raise LogWriteError(f"log path {str(self.path)!r} is a directory")
    if self.part.exists():
      raise LogWriteError(f"{str(self.part)!r} exists (left by an interrupted run?): recover it "
                          f"with 'twsbr recover {self.part}' or delete it")
    self.robot, self.controller, self.scenario = robot, controller, scenario
    self.dt = float(robot.timestep)
    self.Ts = float(controller.Ts)
    self.decimation = _decimation(rate, self.dt, self.Ts)
    self.rate = rate
    self.encoding = scalar_encoding
    self.flush_every = float(flush_every)
    self.seed = seed
    self.u_limit = u_limit if u_limit is not None else getattr(controller, "u_limit", None)
    if isinstance(lead, bool) or not isinstance(lead, (int, float)) or not np.isfinite(lead) or lead < 0:
      raise ValueError(f"lead must be a non-negative number of seconds, got {lead!r}")
    self.lead = float(lead)
    self.scene = SceneModel(robot)
    self._frames = self.scene.frame_pairs
    self._closed = False
    self._finished = False
    self._started = False
    self._pending: list[tuple] = []       # physics rows (idx, x, pos, qpos, r, u) per period
    self._pending_ctrl: list[tuple] = []
    self._held = None                     # the last state row: its input comes with the next period
    self._last_u = np.zeros(2)
    self._last_flush_t = 0.0
    self._stop_signal: int | None = None
    self._polled = False
    self._periods = 0
    self._signal_period = 0
    self._prev_handlers: dict[int, Any] = {}

    self.path.parent.mkdir(parents=True, exist_ok=True)
    self._ctx = foxglove.Context()   # one context per run: runs in one process never mix
    opts = MCAPWriteOptions(compression=comp[compression], profile=PROFILE, chunk_size=4 * 2**20,
                            compression_threads=0)
    try:
      self._writer = foxglove.open_mcap(str(self.part), context=self._ctx, writer_options=opts)
    except OSError as e:  # the SDK's message does not name the file
      raise LogWriteError(f"cannot write log {str(self.part)!r}: {e}") from None
    try:
      self._open_channels()
      self._write_static_records(extra)
    except BaseException:
      self._writer.close()
      raise
    if handle_signals and threading.current_thread() is threading.main_thread():
      for sig in (signal.SIGINT, signal.SIGTERM):
        self._prev_handlers[sig] = signal.getsignal(sig)
        signal.signal(sig, self._on_signal)

  # --- setup ------------------------------------------------------------------
  def _open_channels(self) -> None:
    ctx = self._ctx
    fds = enc.file_descriptor_set()
    self._ch: dict[str, Any] = {}
    self._ch["tf"] = foxglove.Channel(TOPICS["tf"], schema=FrameTransforms.get_schema(),
                                      message_encoding="protobuf", context=ctx)
    self._ch["scene"] = SceneUpdateChannel(TOPICS["scene"], context=ctx)
    for key, spec in SCALAR_SPECS.items():
      meta = {"units": json.dumps(spec.units()), "description": spec.doc}
      if self.encoding == "protobuf":
        schema = foxglove.Schema(name=spec.name, encoding="protobuf", data=fds)
        self._ch[key] = foxglove.Channel(TOPICS[key], schema=schema, message_encoding="protobuf",
                                         context=ctx, metadata=meta)
      else:
        self._ch[key] = foxglove.Channel(TOPICS[key], schema=enc.json_schema(spec), context=ctx,
                                         metadata=meta)
    # channel.base.log(bytes, log_time) is the SDK's raw entry point (the typed
    # wrapper adds ~0.4 us of Python per message)
    self._log = {k: getattr(c, "base", c).log for k, c in self._ch.items() if k != "scene"}

  def config(self) -> dict:
    """Everything needed to reproduce the run (the config.json attachment)."""
    ctrl = self.controller
    settings = ctrl.settings() if hasattr(ctrl, "settings") else {}
    return {
        "params": dataclasses.asdict(self.robot.params),
        "options": dataclasses.asdict(self.robot.options),
        "controller": {"name": getattr(ctrl, "name", type(ctrl).__name__), "class":
                       f"{type(ctrl).__module__}.{type(ctrl).__qualname__}", "settings": settings},
        "scenario": self.scenario.as_dict(),
        "log": {"rate": self.rate, "decimation": self.decimation, "dt": self.dt, "Ts": self.Ts,
                "scalar_encoding": self.encoding, "flush_every": self.flush_every},
        "seed": self.seed,
        "metrics": {"u_limit": self.u_limit, "lead": self.lead},
    }

  def _write_static_records(self, extra) -> None:
    w = self._writer
    cfg = self.config()
    w.write_metadata("twsbr", {**dict(_versions()), "git": git_describe(), "python": platform.python_version(),
                               "platform": platform.platform(),
                               "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    w.write_metadata("params", _strings(cfg["params"]))
    w.write_metadata("options", _strings(cfg["options"]))
    w.write_metadata("controller", _strings(cfg["controller"]))
    w.write_metadata("scenario", _strings(cfg["scenario"]))
    w.write_metadata("log", _strings({**cfg["log"], "seed": self.seed, "u_limit": self.u_limit,
                                      "lead": self.lead,
                                      "v_supply": self.robot.params.v_supply,
                                      "nq": int(self.robot.model.nq)}))
    if extra:
      w.write_metadata("extra", _strings(extra))
    now = time.time_ns()
    for name, media, data in (("robot.xml", "application/xml", self.robot.xml.encode()),
                              ("config.json", "application/json",
                               (json.dumps(cfg, indent=2, default=enc.json_default) + "\n").encode()),
                              (LAYOUT_FILE, "application/json", layout_text().encode())):
      w.attach(log_time=0, create_time=now, name=name, media_type=media, data=data)

  # --- signals ------------------------------------------------------------------
  def _on_signal(self, signum, frame) -> None:
    if self._stop_signal is not None:
      # second signal: stop now; close() still leaves a valid (.part) file
      self._raise_for(signum)
    self._stop_signal = signum
    self._signal_period = self._periods

  def stop_requested(self) -> bool:
    """True once SIGINT/SIGTERM arrived: the runner ends the run (INTERRUPTED)."""
    if self._stop_signal is not None:
      self._polled = True
      return True
    return False

  def _raise_for(self, signum: int) -> None:
    """End the run as the unhandled signal would (the previous handlers restored)."""
    self._restore_signals()
    if signum == signal.SIGINT:
      raise KeyboardInterrupt
    raise SystemExit(128 + signum)

  def _restore_signals(self) -> None:
    for sig, handler in self._prev_handlers.items():
      try:
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
      except (ValueError, TypeError):
        pass
    self._prev_handlers = {}

  # --- the Observer protocol -----------------------------------------------------
  def start(self, meta: dict, t0: float, x0: np.ndarray, pos0: np.ndarray,
            qpos0: np.ndarray | None, r0: np.ndarray) -> None:
    if self._started:
      raise RuntimeError("McapLogger records one run; create a new logger for the next one")
    self._started = True
    if abs(float(meta.get("dt", self.dt)) - self.dt) > 1e-15 or abs(float(meta.get("Ts", self.Ts)) - self.Ts) > 1e-15:
      raise ValueError(f"the run's dt/Ts {meta.get('dt')!r}/{meta.get('Ts')!r} differ from the "
                       f"logger's {self.dt!r}/{self.Ts!r}")
    self._has_qpos = qpos0 is not None
    self._writer.write_metadata("run", _strings(meta))
    self._log_scene(0)
    self._held = (0, np.asarray(x0, dtype=float), np.asarray(pos0, dtype=float),
                  None if qpos0 is None else np.asarray(qpos0, dtype=float),
                  np.asarray(r0, dtype=float))

  def period(self, k: int, tk: float, xk: np.ndarray, rk: np.ndarray, u_cmd: np.ndarray,
             u_applied: np.ndarray, info, compute_time: float, t: np.ndarray, block, u: np.ndarray,
             r: np.ndarray) -> None:
    self._periods += 1
    nb = block.x.shape[0]
    i0, hx, hpos, hq, hr = self._held
    if nb:
      # rows i0 .. i0+nb-1 now have their input u[i0:i0+nb]; row i0+nb waits for the next one
      idx = np.arange(i0, i0 + nb)
      x = np.concatenate([hx[None], block.x[:-1]])
      pos = np.concatenate([hpos[None], block.pos[:-1]])
      rr = np.concatenate([hr[None], r[:-1]])
      qp = None
      if self._has_qpos:
        qp = np.concatenate([hq[None], block.qpos[:-1]]) if block.qpos is not None else None
      uu = np.array(u, dtype=float)
      m = self.decimation
      if m > 1:
        keep = idx % m == 0
        idx, x, pos, rr, uu = idx[keep], x[keep], pos[keep], rr[keep], uu[keep]
        qp = None if qp is None else qp[keep]
      self._pending.append((idx, x, pos, qp, rr, uu))
      self._last_u = np.array(u[-1], dtype=float)
      self._held = (i0 + nb, np.array(block.x[-1]), np.array(block.pos[-1]),
                    None if block.qpos is None or not self._has_qpos else np.array(block.qpos[-1]),
                    np.array(r[-1]))
    self._pending_ctrl.append((k, np.array(u_cmd, dtype=float), np.array(u_applied, dtype=float),
                               bool(info.saturated), int(info.status), float(compute_time),
                               float(info.solve_time), int(info.iterations),
                               np.array(xk, dtype=float), np.array(rk, dtype=float)))
    t_end = float(t[-1]) if len(t) else float(tk)
    if t_end - self._last_flush_t + self.Ts > self.flush_every + 1e-9:
      self._drain()
      self._writer.flush()
      self._last_flush_t = t_end
    if self._stop_signal is not None and not self._polled and self._periods - self._signal_period >= 2:
      # nobody polls stop_requested(): end the run by raising, as an unhandled signal would
      self._raise_for(self._stop_signal)

  def finish(self, episode) -> None:
    if self._held is not None:
      # the last row: the runner repeats the held input there (Episode.u[-1] = u[-2])
      i, x, pos, qp, r = self._held
      if i % self.decimation == 0:
        self._pending.append((np.array([i]), x[None], pos[None], None if qp is None else qp[None],
                              r[None], self._last_u[None]))
      self._held = None
    self._drain()
    m = metrics_mod.metrics_of(episode, u_limit=self.u_limit, lead=self.lead)
    self.metrics = m
    t_end = int(_ns(episode.end_time))
    ch = foxglove.Channel(TOPICS["metrics"], schema=enc.metrics_json_schema(m), context=self._ctx,
                          metadata={"description": "final metrics; exact values in the 'metrics' "
                                                   "metadata record"})
    ch.log(dumps(m).encode(), log_time=t_end)  # non-finite -> null; exact values in metadata
    self._writer.write_metadata("metrics", _strings(m))
    self._writer.write_metadata("episode", _strings({
        "status": episode.status.value, "message": episode.message, "end_time": episode.end_time,
        "n_phys": int(episode.t.shape[0]), "n_ctrl": int(episode.tc.shape[0]),
        "signal": None if self._stop_signal is None else signal.Signals(self._stop_signal).name}))
    self._finished = True

  # --- writing ---------------------------------------------------------------------
  def _log_scene(self, t_ns: int) -> None:
    stamp = Timestamp(int(t_ns // 1_000_000_000), int(t_ns % 1_000_000_000))
    by_frame: dict[str, dict[str, list]] = {}
    for p in self.scene.primitives:
      pose = Pose(position=Vector3(x=p.position[0], y=p.position[1], z=p.position[2]),
                  orientation=Quaternion(x=p.orientation[0], y=p.orientation[1],
                                         z=p.orientation[2], w=p.orientation[3]))
      size = Vector3(x=p.size[0], y=p.size[1], z=p.size[2])
      color = Color(r=p.color[0], g=p.color[1], b=p.color[2], a=p.color[3])
      lists = by_frame.setdefault(p.frame, {"cubes": [], "cylinders": [], "spheres": []})
      if p.kind == "cube":
        lists["cubes"].append(CubePrimitive(pose=pose, size=size, color=color))
      elif p.kind == "cylinder":
        lists["cylinders"].append(CylinderPrimitive(pose=pose, size=size, bottom_scale=1.0,
                                                    top_scale=1.0, color=color))
      else:
        lists["spheres"].append(SpherePrimitive(pose=pose, size=size, color=color))
    entities = [SceneEntity(timestamp=stamp, frame_id=frame, id=frame, frame_locked=True, **lists)
                for frame, lists in by_frame.items()]
    self._ch["scene"].log(SceneUpdate(entities=entities), log_time=int(t_ns))
    v = self.robot.params.v_supply
    c = np.nan if self.u_limit is None else float(self.u_limit)
    lim = enc.encode(enc.LIMITS, {"supply_max": np.array([v]), "supply_min": np.array([-v]),
                                  "controller_max": np.array([c]), "controller_min": np.array([-c])},
                     self.encoding)
    self._log["limits"](lim[0], int(t_ns))

  def _drain(self) -> None:
    """Encode and write everything buffered since the last flush."""
    e = self.encoding
    if self._pending:
      pend = self._pending
      self._pending = []
      idx = np.concatenate([p[0] for p in pend])
      if idx.size:
        x = np.concatenate([p[1] for p in pend])
        pos = np.concatenate([p[2] for p in pend])
        qpos = None if not self._has_qpos else np.concatenate([p[3] for p in pend])
        r = np.concatenate([p[4] for p in pend])
        u = np.concatenate([p[5] for p in pend])
        ns = _ns(idx * self.dt)
        if ns[0] > 0:   # each flushed chunk starts with the scene (seeking shows the robot)
          self._log_scene(int(ns[0]))
        cols = {name: x[:, j] for j, name in enumerate(STATE_NAMES)}
        cols.update(x=pos[:, 0], y=pos[:, 1], v_l=u[:, 0], v_r=u[:, 1], theta_ref=r[:, 0],
                    psi_ref=r[:, 1], phi_ref=r[:, 2], position_ref=r[:, 0] * self.robot.params.R)
        if qpos is not None:
          cols["qpos"] = qpos
        state = enc.encode(enc.STATE, cols, e)
        tr, rot = self.scene.transforms(qpos if qpos is not None
                                        else qpos_from_state(self.robot, x, pos))
        tf = enc.encode_frame_transforms(ns, self._frames, tr, rot)
        log_tf, log_state = self._log["tf"], self._log["state"]
        for t, a, b in zip(ns.tolist(), tf, state):
          log_tf(a, t)
          log_state(b, t)
    if self._pending_ctrl:
      rows = self._pending_ctrl
      self._pending_ctrl = []
      k = np.array([c[0] for c in rows])
      ucmd = np.stack([c[1] for c in rows])
      uapp = np.stack([c[2] for c in rows])
      cols = {"v_l": ucmd[:, 0], "v_r": ucmd[:, 1], "v_l_applied": uapp[:, 0],
              "v_r_applied": uapp[:, 1], "saturated": np.array([c[3] for c in rows]),
              "status": np.array([c[4] for c in rows]), "compute_time": np.array([c[5] for c in rows]),
              "solve_time": np.array([c[6] for c in rows]), "iterations": np.array([c[7] for c in rows]),
              "state": np.stack([c[8] for c in rows]), "reference": np.stack([c[9] for c in rows])}
      msgs = enc.encode(enc.CONTROL, cols, e)
      log_c = self._log["control"]
      for kk, msg in zip(_ns(k * self.Ts).tolist(), msgs):
        log_c(msg, kk)

  def close(self) -> Path:
    """Finish the file. After :meth:`finish` it is renamed to its final name;
    otherwise (the run raised) it stays NAME.mcap.part, a valid MCAP. Returns
    the path written. Safe to call twice."""
    if self._closed:
      return self.written
    self._closed = True
    try:
      try:
        self._drain()
      finally:
        self._writer.close()
      if self._finished:
        os.replace(self.part, self.path)
        self.written = self.path
      else:
        self.written = self.part
    finally:
      self._restore_signals()
    return self.written

  def __enter__(self) -> "McapLogger":
    return self

  def __exit__(self, *exc) -> None:
    self.close()


# --- recovery output -------------------------------------------------------------

def write_records(path: str | os.PathLike, records: Iterable, *, profile: str = PROFILE,
                  library: str = "twsbr-mj recover") -> dict[str, int]:
  """Write mcap records (Schema, Channel, Message, Metadata, Attachment, as read
  by :class:`mcap.stream_reader.StreamReader`, in file order) to a new, indexed
  MCAP file. Schema and channel ids are renumbered consistently.

  Returns counts: {"messages", "channels", "metadata", "attachments"}.
  """
  from mcap import records as R
  from mcap.writer import CompressionType, Writer

  counts = {"messages": 0, "channels": 0, "metadata": 0, "attachments": 0}
  with open(path, "wb") as f:
    w = Writer(f, compression=CompressionType.ZSTD)
    started = False
    schema_ids: dict[int, int] = {0: 0}
    pending_channels: dict[int, R.Channel] = {}
    channel_ids: dict[int, int] = {}
    for rec in records:
      if isinstance(rec, R.Header):
        if not started:
          w.start(profile=rec.profile or profile, library=library)
          started = True
        continue
      if not started:
        w.start(profile=profile, library=library)
        started = True
      if isinstance(rec, R.Schema):
        if rec.id not in schema_ids:
          schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
      elif isinstance(rec, R.Channel):
        if rec.id not in channel_ids and rec.id not in pending_channels:
          pending_channels[rec.id] = rec
      elif isinstance(rec, R.Message):
        cid = channel_ids.get(rec.channel_id)
        if cid is None:
          ch = pending_channels.pop(rec.channel_id, None)
          if ch is None or ch.schema_id not in schema_ids:
            continue  # a message whose channel record was lost: cannot be decoded
          cid = channel_ids[rec.channel_id] = w.register_channel(
              ch.topic, ch.message_encoding, schema_ids[ch.schema_id], dict(ch.metadata))
          counts["channels"] += 1
        w.add_message(cid, log_time=rec.log_time, data=rec.data, publish_time=rec.publish_time,
                      sequence=rec.sequence)
        counts["messages"] += 1
      elif isinstance(rec, R.Metadata):
        w.add_metadata(rec.name, dict(rec.metadata))
        counts["metadata"] += 1
      elif isinstance(rec, R.Attachment):
        w.add_attachment(create_time=rec.create_time, log_time=rec.log_time, name=rec.name,
                         media_type=rec.media_type, data=rec.data)
        counts["attachments"] += 1
    if not started:
      w.start(profile=profile, library=library)
    w.finish()
  return counts
