"""MCAP logs of short runs: what Foxglove needs (channels, schemas, encodings,
counts, sim-time stamps), self-description, and the round trip run -> log ->
reader -> metrics. The file is inspected with mcap's own reader, independently
of twsbr_mj.log.reader, wherever the reader itself is not under test."""

import dataclasses
import json

import numpy as np
import pytest
from mcap.reader import make_reader

from twsbr_mj.cli import main
from twsbr_mj.controllers.base import ControlInfo, ControlStatus
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.log import layout
from twsbr_mj.log.reader import LogError, read_log
from twsbr_mj.log.writer import LogWriteError, McapLogger, part_path
from twsbr_mj.robot.mjmodel import SimOptions
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

DURATION = 2.0
TS = 0.1


def _scenario(name="pulse", duration=DURATION):
  return scenarios.load(name).with_changes(duration=duration)


@pytest.fixture(scope="module")
def u_limit(robot):
  """A limit 5% under the largest voltage the LQR asks for on the 2 s pulse:
  the logged run saturates (without falling)."""
  ep = sim.run(robot, LQRController(robot.params, Ts=TS), _scenario())
  return 0.95 * float(np.abs(ep.u_cmd).max())


def _run(robot, path, *, controller=None, scenario=None, plant=None, u_limit=None, **kw):
  ctrl = controller if controller is not None else LQRController(robot.params, Ts=TS, u_limit=u_limit)
  sc = scenario if scenario is not None else _scenario()
  with McapLogger(path, robot=robot, **kw) as logger:
    ep = sim.run(robot, ctrl, sc, plant=plant, observers=[logger])
  return ep, logger


def _assert_same_record(a, b):
  """Bit-for-bit equal columns (same dtype and shape), settings and status."""
  assert a.settings == b.settings
  assert (a.status, a.message, a.n_phys, a.n_ctrl) == (b.status, b.message, b.n_phys, b.n_ctrl)
  names_a = [c.name for c, _ in a.columns()]
  assert names_a == [c.name for c, _ in b.columns()]
  for c, col in a.columns():
    other = b.column(c.name)
    assert col.dtype == other.dtype and col.shape == other.shape, c.name
    np.testing.assert_array_equal(col, other, err_msg=c.name)


def _messages(path):
  """topic -> list of (log_time, publish_time, data); plus schema/channel info."""
  out, info = {}, {}
  with open(path, "rb") as f:
    r = make_reader(f)
    for schema, channel, msg in r.iter_messages(log_time_order=False):
      out.setdefault(channel.topic, []).append((msg.log_time, msg.publish_time, msg.data))
      info[channel.topic] = (schema.name, schema.encoding, channel.message_encoding, channel.metadata)
    meta = {m.name: m.metadata for m in r.iter_metadata()}
    att = {a.name: (a.media_type, a.data) for a in r.iter_attachments()}
  return out, info, meta, att


@pytest.fixture(scope="module")
def logged(robot, tmp_path_factory, u_limit):
  path = tmp_path_factory.mktemp("log") / "run.mcap"
  ep, logger = _run(robot, path, u_limit=u_limit)
  return path, ep, logger


def test_channels_schemas_and_encodings_are_what_foxglove_expects(logged):
  path, _, _ = logged
  _, info, _, _ = _messages(path)
  assert info["/tf"][:3] == ("foxglove.FrameTransforms", "protobuf", "protobuf")
  assert info["/scene"][:3] == ("foxglove.SceneUpdate", "protobuf", "protobuf")
  for topic, name in (("/state", "twsbr.State"), ("/control", "twsbr.Control"), ("/limits", "twsbr.Limits")):
    assert info[topic][:3] == (name, "protobuf", "protobuf")
  # a JSON-encoded channel would need a JSON schema Foxglove 1.48 can parse, and
  # JSON cannot hold the NaN/inf a run produces: every channel is protobuf
  assert info["/metrics"][:3] == ("twsbr.Metrics", "protobuf", "protobuf")
  assert set(info) == {"/tf", "/scene", "/state", "/control", "/limits", "/metrics"}
  for topic, (_, _, _, meta) in info.items():  # units travel with every channel
    units = json.loads(meta["units"])
    assert isinstance(units, dict) and units, topic


def test_metrics_channel_holds_the_non_finite_metrics_exactly(robot, tmp_path):
  """An MPC-free tilt run of 0.5 s does not settle: settling times are inf,
  overshoots NaN. The /metrics protobuf message keeps them (decoded by
  mcap-protobuf's dynamic decoder, not our code), and every metadata value
  and the config.json attachment parse with a strict (RFC 8259) parser."""
  from mcap_protobuf.decoder import DecoderFactory

  ep, _ = _run(robot, tmp_path / "r.mcap", scenario=_scenario("tilt", 0.5))
  m = ep.metrics()
  non_finite = [k for k, v in m.items() if isinstance(v, float) and not np.isfinite(v)]
  assert non_finite, m  # the case this test is about
  with open(tmp_path / "r.mcap", "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    ((_, _, _, dec),) = list(r.iter_decoded_messages(topics=["/metrics"]))
    meta = {x.name: x.metadata for x in r.iter_metadata()}
    att = {a.name: a.data for a in r.iter_attachments()}
  for k, v in m.items():
    got = getattr(dec, k)
    if v is None:
      assert np.isnan(got), k
    elif isinstance(v, float):
      assert got == v or (np.isnan(got) and np.isnan(v)), k
    else:
      assert got == v, k

  def strict(text):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON {c}"))

  for name, rec in meta.items():  # every record, every value: JSON text
    for k, v in rec.items():
      strict(v)
  strict(att["config.json"])
  # the exact values come back through the reader
  back = read_log(tmp_path / "r.mcap").stored_metrics
  assert _nan_equal(back, m)
  assert {k for k, v in back.items() if isinstance(v, float) and not np.isfinite(v)} == set(non_finite)


def test_json_schemas_on_the_log_are_what_foxglove_148_parses(logged):
  """Foxglove Studio 1.48's JSON-schema parser (parseJsonSchema in the app's
  bundle, tests/viewer/node_modules/@foxglove/studio-base/assets/8790.*.js)
  takes a string "type" of boolean/string/number/integer/object/array only;
  a type array such as ["number", "null"] makes it drop the topic. Today the
  log has no JSON channel at all; any that comes back must pass this."""
  path, _, _ = logged
  accepted = {"boolean", "string", "number", "integer", "object", "array"}

  def check(schema, where):
    t = schema.get("type")
    assert isinstance(t, str) and t in accepted, (where, t)
    for k, sub in schema.get("properties", {}).items():
      check(sub, f"{where}.{k}")
    if t == "array":
      check(schema["items"], f"{where}[]")

  with open(path, "rb") as f:
    summary = make_reader(f).get_summary()
  for ch in summary.channels.values():
    schema = summary.schemas[ch.schema_id]
    if schema.encoding == "jsonschema":
      check(json.loads(schema.data), ch.topic)
    assert ch.message_encoding != "json" or schema.encoding == "jsonschema", ch.topic


def test_counts_are_duration_times_rate_and_stamps_are_sim_time(logged, robot):
  path, ep, _ = logged
  msgs, _, _, _ = _messages(path)
  dt = robot.timestep
  n = round(DURATION / dt)
  for topic, hz in (("/state", 500), ("/tf", 100)):  # viewer 500 Hz; 3D view 100 Hz
    every = round(1 / (hz * dt))
    times = np.array([t for t, _, _ in msgs[topic]])  # in file order
    assert times.size == n // every + 1, topic
    np.testing.assert_array_equal(times, np.rint(np.arange(0, n + 1, every) * dt * 1e9))
    assert np.all(np.diff(times) > 0)
  ctrl = np.array(sorted(t for t, _, _ in msgs["/control"]))
  np.testing.assert_array_equal(ctrl, np.rint(np.arange(round(DURATION / TS)) * TS * 1e9))
  assert all(lt == pt for m in msgs.values() for lt, pt, _ in m)  # publish = log time
  scene = sorted(t for t, _, _ in msgs["/scene"])
  assert scene == [0, 1_000_000_000, 2_000_000_000]  # at the start of every flushed chunk
  (metric,) = msgs["/metrics"]
  assert metric[0] == round(ep.end_time * 1e9)


def test_tf_follows_qpos_and_scene_holds_the_robot(logged):
  path, ep, _ = logged
  from mcap_protobuf.decoder import DecoderFactory

  with open(path, "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    tfs = [(m.log_time, d) for _, _, m, d in r.iter_decoded_messages(topics=["/tf"])]
    scene = next(d for _, _, _, d in r.iter_decoded_messages(topics=["/scene"]))
  every = round(0.01 / ep.dt)  # /tf at 100 Hz
  i = 31 * every  # t = 0.31 s
  t, tf = tfs[i // every]
  assert t == round(ep.t[i] * 1e9)
  world = tf.transforms[0]
  assert (world.parent_frame_id, world.child_frame_id) == ("world", "chassis")
  q = ep.qpos[i]
  assert [world.translation.x, world.translation.y, world.translation.z] == q[0:3].tolist()
  assert [world.rotation.w, world.rotation.x, world.rotation.y, world.rotation.z] == q[3:7].tolist()
  wl = tf.transforms[1]
  assert wl.child_frame_id == "wheel_l"
  assert 2 * np.arctan2(wl.rotation.y, wl.rotation.w) == pytest.approx(np.angle(np.exp(1j * q[7])))
  assert world.timestamp.seconds * 10**9 + world.timestamp.nanos == t
  ents = {e.id: e for e in scene.entities}
  assert set(ents) >= {"world", "chassis", "wheel_l", "wheel_r"}
  assert all(e.frame_locked and e.frame_id == e.id for e in ents.values())
  assert len(ents["chassis"].cubes) == 1 and len(ents["wheel_l"].cylinders) == 1


def test_log_describes_itself(logged, robot, u_limit):
  path, ep, logger = logged
  _, _, meta, att = _messages(path)
  assert {"twsbr", "settings", "params", "options", "log", "metrics", "episode"} <= set(meta)
  prov = {k: json.loads(v) for k, v in meta["twsbr"].items()}  # JSON text like every record
  assert prov["mujoco"] and prov["foxglove-sdk"] and "git" in prov
  import os

  assert prov["pid"] == str(os.getpid())
  params = {k: json.loads(v) for k, v in meta["params"].items()}
  assert params == dataclasses.asdict(robot.params)
  settings = {k: json.loads(v) for k, v in meta["settings"].items()}
  assert settings == ep.settings.as_dict()  # the run's settings, exactly
  ctrl = settings["controller"]["settings"]
  assert ctrl["type"] == "lqr" and ctrl["u_limit"] == u_limit
  assert settings["scenario"] == _scenario().as_dict()
  assert settings["dt"] == robot.timestep and settings["metrics"] == {"u_limit": u_limit, "lead": 0.0}
  assert json.loads(meta["log"]["seed"]) is None
  assert json.loads(meta["episode"]["status"]) == ep.status.value
  assert att["robot.xml"] == ("application/xml", robot.xml.encode())
  cfg = json.loads(att["config.json"][1])
  assert cfg["settings"]["scenario"] == _scenario().as_dict()
  assert cfg["params"] == dataclasses.asdict(robot.params)
  assert att["foxglove_layout.json"][1].decode() == layout.layout_text()
  # the exact record: one Arrow block per rate per flush (2 s: 2 physics flushes
  # of 1 s and the last row, control blocks alike), readable by pyarrow alone
  import pyarrow as pa

  names = sorted(n for n in att if n.startswith("record/"))
  s = round(1.0 / ep.dt)  # physics rows per second
  assert names == [
    "record/control/000000000000",
    "record/control/000000000010",
    "record/physics/000000000000",
    f"record/physics/{s:012d}",
    f"record/physics/{2 * s:012d}",
  ]
  table = pa.ipc.open_stream(att[f"record/physics/{s:012d}"][1]).read_all()
  assert table.num_rows == s and table.column_names == [c.name for c, _ in ep.columns("physics")]
  np.testing.assert_array_equal(np.stack(table.column("x").to_numpy(zero_copy_only=False)), ep.x[s : 2 * s])
  assert table.schema.field("u").metadata[b"unit"] == b"V, V"


def test_round_trip_gives_the_runs_record_and_metrics(logged, u_limit):
  path, ep, logger = logged
  data = read_log(path)
  _assert_same_record(ep, data.record)
  assert ep.status.value == "completed" and ep.saturated.any()  # the limit was hit
  m_run = ep.metrics()
  # exactly equal: the same record, the same settings, the same function
  assert data.record.metrics() == m_run or _nan_equal(data.record.metrics(), m_run)
  assert _nan_equal(data.stored_metrics, m_run) and _nan_equal(logger.metrics, m_run)
  assert data.complete and data.gaps == []
  assert data.channels["/state"].messages == (ep.n_phys - 1) // round(0.002 / ep.dt) + 1  # 500 Hz
  assert data.channels["/tf"].messages == round(DURATION * 100) + 1  # 100 Hz


def _nan_equal(a, b):
  if set(a) != set(b):
    return False
  for k in a:
    x, y = a[k], b[k]
    if isinstance(x, float) and isinstance(y, float) and np.isnan(x) and np.isnan(y):
      continue
    if x != y or type(x) is not type(y):
      return False
  return True


@pytest.mark.parametrize("case", ["analytic", "fell", "controller_error"])
def test_round_trip_edge_cases(robot, tmp_path, case):
  kw, ctrl, sc, plant = {}, None, None, None
  if case == "analytic":
    plant = sim.make_plant(robot, "analytic")
    sc = _scenario("tilt", 0.5)
  elif case == "fell":
    ctrl, sc = _Zero(), _scenario("tilt", 3.0)
  else:
    ctrl, sc = _Raises(at=7), _scenario("balance", 2.0)
  ep, _ = _run(robot, tmp_path / "r.mcap", controller=ctrl, scenario=sc, plant=plant, **kw)
  back = read_log(tmp_path / "r.mcap").record
  expected = {"analytic": "completed", "fell": "fell", "controller_error": "controller_error"}[case]
  assert ep.status.value == expected == back.status.value
  _assert_same_record(ep, back)
  assert (back.qpos is None) == (case == "analytic")
  assert _nan_equal(back.metrics(), ep.metrics())


class _Zero:
  Ts, preview, name = TS, 0, "zero"

  def reset(self):
    pass

  def __call__(self, t, x, ref):
    return np.zeros(2), ControlInfo()


class _Raises(_Zero):
  name = "raises"

  def __init__(self, at):
    self.at, self.k = at, 0

  def reset(self):
    self.k = 0

  def __call__(self, t, x, ref):
    self.k += 1
    if self.k > self.at:
      raise RuntimeError("boom")
    return np.zeros(2), ControlInfo(status=ControlStatus.INACCURATE, iterations=self.k)


@pytest.mark.parametrize(
  "rate, per_s",
  [
    ("control", 1 / TS),
    (50.0, 50.0),
    (250.0, 250.0),
    ("physics", 1 / SimOptions().timestep),
    ("viewer", 500.0),
  ],
)
def test_logging_rate(robot, tmp_path, rate, per_s):
  ep, _ = _run(robot, tmp_path / "r.mcap", rate=rate, scenario=_scenario("tilt", 1.0))
  msgs, _, _, _ = _messages(tmp_path / "r.mcap")
  times = np.array(sorted(t for t, _, _ in msgs["/state"]))
  assert times.size == round(1.0 * per_s) + 1
  np.testing.assert_array_equal(times, np.rint(np.arange(times.size) / per_s * 1e9))
  assert len(msgs["/tf"]) == 101  # the 3D view's rate is its own (100 Hz)
  assert len(msgs["/control"]) == 10  # the control channel is always at control rate
  # the viewer rows are the record's rows at that rate; the record itself stays whole
  from mcap_protobuf.decoder import DecoderFactory

  with open(tmp_path / "r.mcap", "rb") as f:
    psi = [
      d.psi
      for _, _, _, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
        topics=["/state"]
      )
    ]
  np.testing.assert_array_equal(psi, ep.x[:: round(1 / (per_s * robot.timestep)), 1])
  _assert_same_record(ep, read_log(tmp_path / "r.mcap").record)


def test_bad_options_are_refused(robot, tmp_path):
  from twsbr_mj.core.errors import InputError

  for kw, match in (
    ({"rate": 300.0}, "does not divide"),
    ({"rate": "fast"}, "rate must be"),
    ({"scalar_encoding": "xml"}, "scalar_encoding"),
    ({"scalar_encoding": "json"}, "scalar_encoding = 'json' is no longer"),
    ({"flush_every": 0}, "flush_every"),
    ({"compression": "gzip"}, "compression"),
    ({"tf_rate": -1}, "tf_rate"),
  ):
    with pytest.raises(InputError, match=match):
      McapLogger(tmp_path / "x.mcap", robot=robot, **kw)
    assert not part_path(tmp_path / "x.mcap").exists()  # refused before any file
  part_path(tmp_path / "y.mcap").write_bytes(b"left over")
  with pytest.raises(LogWriteError, match="recover"):
    McapLogger(tmp_path / "y.mcap", robot=robot)
  (tmp_path / "z.mcap").write_bytes(b"precious")
  with pytest.raises(LogWriteError, match="--force"):
    McapLogger(tmp_path / "z.mcap", robot=robot)
  assert (tmp_path / "z.mcap").read_bytes() == b"precious"


def test_part_file_until_complete_then_renamed(robot, tmp_path):
  path = tmp_path / "r.mcap"
  seen = []

  from twsbr_mj.log.lifecycle import is_locked

  class Probe:
    def start(self, rec):
      pass

    def period(self, rec, period):
      seen.append((path.exists(), part_path(path).exists(), is_locked(part_path(path))))

    def finish(self, rec):
      pass

  c, sc = LQRController(robot.params, Ts=TS), _scenario("tilt", 0.5)
  logger = McapLogger(path, robot=robot)
  try:
    sim.run(robot, c, sc, observers=[logger, Probe()])
  finally:
    written = logger.close()
  assert seen and all(s == (False, True, True) for s in seen)  # locked while written
  assert written == path and path.exists() and not part_path(path).exists()


def test_a_run_that_raises_leaves_a_valid_part(robot, tmp_path):
  path = tmp_path / "r.mcap"

  class Boom:
    def start(self, rec):
      pass

    def period(self, rec, period):
      if period.k == 12:
        raise RuntimeError("observer failed")

    def finish(self, rec):
      pass

  c, sc = LQRController(robot.params, Ts=TS), _scenario()
  logger = McapLogger(path, robot=robot)
  with pytest.raises(RuntimeError, match="observer failed"):
    try:
      sim.run(robot, c, sc, observers=[logger, Boom()])
    finally:
      logger.close()
  assert not path.exists() and part_path(path).exists()
  with open(part_path(path), "rb") as f:
    assert make_reader(f).get_summary() is not None  # finished as MCAP, just not renamed
  from twsbr_mj.log.lifecycle import is_locked

  assert not is_locked(part_path(path))
  back = read_log(part_path(path)).record
  # every row up to the failing period's end but the last (its input never came)
  assert back.status.value == "interrupted"
  assert back.end_time == pytest.approx(1.3 - robot.timestep)
  assert back.n_ctrl == 13


def test_two_runs_in_one_process_never_mix(robot, tmp_path):
  c = LQRController(robot.params, Ts=TS)
  a_sc, b_sc = _scenario("tilt", 0.5), _scenario("push", 0.8)
  a = McapLogger(tmp_path / "a.mcap", robot=robot)
  b = McapLogger(tmp_path / "b.mcap", robot=robot)
  try:
    sim.run(robot, c, a_sc, observers=[a])
    sim.run(robot, c, b_sc, observers=[b])
  finally:
    a.close()
    b.close()
  for name, sc in (("a", a_sc), ("b", b_sc)):
    msgs, _, meta, _ = _messages(tmp_path / f"{name}.mcap")
    assert len(msgs["/state"]) == round(sc.duration / robot.timestep) // round(0.002 / robot.timestep) + 1
    assert json.loads(meta["settings"]["scenario"])["name"] == sc.name


def test_report_recomputes_the_metrics_and_writes_plots(logged, tmp_path, capsys):
  path, _, _ = logged
  assert main(["report", str(path), "--out", str(tmp_path / "rep")]) == 0
  out = capsys.readouterr().out
  assert "equal the in-run metrics" in out
  pngs = sorted(p.name for p in (tmp_path / "rep").glob("*.png"))
  assert pngs == ["run_path_timing.png", "run_response.png"]
  assert (tmp_path / "rep" / "run_path_timing.png").read_bytes()[:4] == b"\x89PNG"
  saved = json.loads((tmp_path / "rep" / "run_metrics.json").read_text())
  assert saved["recomputed"] == saved["stored"]


def test_report_of_a_subsampled_log_still_equals_the_run(robot, tmp_path, capsys, u_limit):
  """The viewer channel at the control rate: the record stays whole, so the
  report's metrics are still the run's (before the record, they differed)."""
  ep, _ = _run(robot, tmp_path / "r.mcap", rate="control", u_limit=u_limit)
  assert main(["report", str(tmp_path / "r.mcap"), "--no-plots", "--json"]) == 0
  out = json.loads(capsys.readouterr().out)
  assert out["matches_run"] and out["max_abs_diff"] == 0
  assert out["max_abs_psi"] == ep.metrics()["max_abs_psi"]


@pytest.mark.parametrize(
  "content", [b"", b"not an mcap file at all\n", b"\x89MCAP0\r\n" + bytes(range(256)) * 4]
)
@pytest.mark.parametrize("command", ["report", "recover"])
def test_corrupt_input_gives_a_one_line_error_and_exit_2(tmp_path, capsys, content, command):
  bad = tmp_path / "bad.mcap.part"
  bad.write_bytes(content)
  assert main([command, str(bad)]) == 2
  err = capsys.readouterr().err.strip()
  assert err.startswith(f"twsbr {command}: error:") and "\n" not in err
  assert "bad.mcap" in err
  assert not (tmp_path / "bad.mcap").exists()


def test_reader_refuses_an_mcap_that_is_not_a_twsbr_log(tmp_path):
  from mcap.writer import Writer

  with open(tmp_path / "other.mcap", "wb") as f:
    w = Writer(f)
    w.start()
    w.finish()
  with pytest.raises(LogError, match="not a twsbr log"):
    read_log(tmp_path / "other.mcap")


def test_logs_of_the_previous_format_read_exactly_as_before():
  """tests/data/log_v1_tilt.mcap was written by the format before strict
  metadata JSON (commit 9316191: Python's NaN tokens in the metadata, plain
  strings in the "twsbr" record, JSON-schema /metrics): 0.5 s of LQR on
  'tilt'. The values below are what that run printed as it ended."""
  from pathlib import Path

  data = read_log(Path(__file__).resolve().parents[1] / "data" / "log_v1_tilt.mcap")
  m = data.stored_metrics
  assert m["status"] == "completed" and m["periods"] == 5 and m["fell_at"] is None
  assert m["max_abs_u"] == 1.9457096937917795 and m["rms_theta"] == 0.36239508559377837
  for k in ("overshoot_theta_pct", "settling_theta_s", "overshoot_phi_pct", "settling_phi_s"):
    assert isinstance(m[k], float) and np.isnan(m[k]), k
  assert data.metadata["twsbr"]["mujoco"] and isinstance(data.metadata["twsbr"]["host"], str)
  rec = data.record
  assert rec.n_phys == 1001 and data.complete
  assert float(np.abs(rec.x[:, 1]).max()) == m["max_abs_psi"]
  assert data.channels["/metrics"].schema_encoding == "jsonschema"  # it is the old format
