"""MCAP logs of short runs: what Foxglove needs (channels, schemas, encodings,
counts, sim-time stamps), self-description, and the round trip run -> log ->
reader -> metrics. The file is inspected with mcap's own reader, independently
of twsbr_mj.log.reader, wherever the reader itself is not under test."""

import dataclasses
import json
import signal

import numpy as np
import pytest
from mcap.reader import make_reader

from twsbr_mj import metrics, scenarios, sim
from twsbr_mj.cli import main
from twsbr_mj.controllers.base import ControlInfo, ControlStatus
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.log import layout
from twsbr_mj.log.reader import LogError, read_log
from twsbr_mj.log.writer import LogWriteError, McapLogger, part_path
from twsbr_mj.mjmodel import RobotModel

DURATION = 2.0
TS = 0.1


@pytest.fixture(scope="module")
def robot():
  return RobotModel()


def _scenario(name="pulse", duration=DURATION):
  return scenarios.load(name).with_changes(duration=duration)


@pytest.fixture(scope="module")
def u_limit(robot):
  """A limit 5% under the largest voltage the LQR asks for on the 2 s pulse:
  the logged run saturates (without falling)."""
  ep = sim.run(robot, LQRController(robot.params, Ts=TS), _scenario())
  return 0.95 * float(np.abs(ep.u_cmd).max())


def _run(robot, path, *, controller=None, scenario=None, plant=None, u_limit=None, **kw):
  ctrl = controller if controller is not None else LQRController(robot.params, Ts=TS,
                                                                 u_limit=u_limit)
  sc = scenario if scenario is not None else _scenario()
  logger = McapLogger(path, robot=robot, controller=ctrl, scenario=sc, **kw)
  try:
    ep = sim.run(robot, ctrl, sc, plant=plant, observers=[logger], stop=logger.stop_requested)
  finally:
    logger.close()
  return ep, logger


def _assert_same_metrics(a, b):
  """Equal to 1e-12 (NaN equals NaN: no step in the reference gives NaN settling times)."""
  assert set(a) == set(b)
  for k in a:
    if isinstance(a[k], float) and np.isnan(a[k]):
      assert isinstance(b[k], float) and np.isnan(b[k]), k
    elif isinstance(a[k], float):
      assert b[k] == pytest.approx(a[k], rel=1e-12, abs=1e-12), k
    else:
      assert a[k] == b[k], k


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
  for topic, name in (("/state", "twsbr.State"), ("/control", "twsbr.Control"),
                      ("/limits", "twsbr.Limits")):
    assert info[topic][:3] == (name, "protobuf", "protobuf")
    assert json.loads(info[topic][3]["units"])   # units travel with the channel
  assert info["/metrics"][:3] == ("twsbr.Metrics", "jsonschema", "json")
  assert set(info) == {"/tf", "/scene", "/state", "/control", "/limits", "/metrics"}


def test_counts_are_duration_times_rate_and_stamps_are_sim_time(logged, robot):
  path, ep, _ = logged
  msgs, _, _, _ = _messages(path)
  dt = robot.timestep
  n = round(DURATION / dt)
  for topic in ("/state", "/tf"):
    times = np.array([t for t, _, _ in msgs[topic]])   # in file order
    assert times.size == n + 1, topic
    np.testing.assert_array_equal(times, np.rint(np.arange(n + 1) * dt * 1e9))
    assert np.all(np.diff(times) > 0)
  ctrl = np.array(sorted(t for t, _, _ in msgs["/control"]))
  np.testing.assert_array_equal(ctrl, np.rint(np.arange(round(DURATION / TS)) * TS * 1e9))
  assert all(lt == pt for m in msgs.values() for lt, pt, _ in m)   # publish = log time
  scene = sorted(t for t, _, _ in msgs["/scene"])
  assert scene == [0, 1_000_000_000, 2_000_000_000]   # at the start of every flushed chunk
  (metric,) = msgs["/metrics"]
  assert metric[0] == round(ep.end_time * 1e9)


def test_tf_follows_qpos_and_scene_holds_the_robot(logged):
  path, ep, _ = logged
  from mcap_protobuf.decoder import DecoderFactory
  with open(path, "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    tfs = [(m.log_time, d) for _, _, m, d in r.iter_decoded_messages(topics=["/tf"])]
    scene = next(d for _, _, _, d in r.iter_decoded_messages(topics=["/scene"]))
  i = 1234
  t, tf = tfs[i]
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
  assert {"twsbr", "params", "options", "controller", "scenario", "log", "run", "metrics",
          "episode"} <= set(meta)
  assert meta["twsbr"]["mujoco"] and meta["twsbr"]["foxglove-sdk"] and "git" in meta["twsbr"]
  params = {k: json.loads(v) for k, v in meta["params"].items()}
  assert params == dataclasses.asdict(robot.params)
  ctrl = json.loads(meta["controller"]["settings"])
  assert ctrl["type"] == "lqr" and ctrl["u_limit"] == u_limit
  assert json.loads(meta["scenario"]["name"]) == "pulse"
  assert json.loads(meta["log"]["seed"]) is None and json.loads(meta["log"]["dt"]) == robot.timestep
  assert json.loads(meta["episode"]["status"]) == ep.status.value
  assert att["robot.xml"] == ("application/xml", robot.xml.encode())
  cfg = json.loads(att["config.json"][1])
  assert cfg["scenario"] == _scenario().as_dict() and cfg["params"] == dataclasses.asdict(robot.params)
  assert att["foxglove_layout.json"][1].decode() == layout.layout_text()


def test_round_trip_gives_the_runs_arrays_and_metrics(logged, u_limit):
  path, ep, logger = logged
  data = read_log(path)
  back = data.episode
  for f in dataclasses.fields(sim.Episode):
    a, b = getattr(ep, f.name), getattr(back, f.name)
    if isinstance(a, np.ndarray):
      assert a.dtype == b.dtype and a.shape == b.shape, f.name
      np.testing.assert_array_equal(a, b, err_msg=f.name)
    else:
      assert a == b, f.name
  assert ep.status.value == "completed" and ep.saturated.any()   # the limit was hit
  m_run = metrics.metrics_of(ep, u_limit=u_limit)
  _assert_same_metrics(metrics.metrics_of(back, u_limit=data.u_limit), m_run)
  _assert_same_metrics(data.stored_metrics, m_run)
  _assert_same_metrics(logger.metrics, m_run)
  assert data.complete


@pytest.mark.parametrize("case", ["json", "analytic", "fell", "controller_error"])
def test_round_trip_edge_cases(robot, tmp_path, case):
  kw, ctrl, sc, plant = {}, None, None, None
  if case == "json":
    kw["scalar_encoding"] = "json"
  elif case == "analytic":
    plant = sim.make_plant(robot, "analytic")
    sc = _scenario("tilt", 0.5)
  elif case == "fell":
    ctrl, sc = _Zero(), _scenario("tilt", 3.0)
  else:
    ctrl, sc = _Raises(at=7), _scenario("balance", 2.0)
  ep, _ = _run(robot, tmp_path / "r.mcap", controller=ctrl, scenario=sc, plant=plant, **kw)
  back = read_log(tmp_path / "r.mcap").episode
  expected = {"json": "completed", "analytic": "completed", "fell": "fell",
              "controller_error": "controller_error"}[case]
  assert ep.status.value == expected == back.status.value
  for name in ("t", "x", "u", "r", "pos", "tc", "xc", "rc", "u_cmd", "u_applied", "ctrl_status",
               "compute_time", "iterations", "saturated"):
    np.testing.assert_array_equal(getattr(ep, name), getattr(back, name), err_msg=name)
  assert (back.qpos is None) == (ep.qpos is None)
  _assert_same_metrics(metrics.metrics_of(back), metrics.metrics_of(ep))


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


@pytest.mark.parametrize("rate, per_s", [("control", 1 / TS), (50.0, 50.0), (1000.0, 1000.0)])
def test_logging_rate(robot, tmp_path, rate, per_s):
  ep, _ = _run(robot, tmp_path / "r.mcap", rate=rate, scenario=_scenario("tilt", 1.0))
  msgs, _, _, _ = _messages(tmp_path / "r.mcap")
  times = np.array(sorted(t for t, _, _ in msgs["/state"]))
  assert times.size == round(1.0 * per_s) + 1
  np.testing.assert_array_equal(times, np.rint(np.arange(times.size) / per_s * 1e9))
  assert len(msgs["/tf"]) == times.size
  assert len(msgs["/control"]) == 10   # the control channel is always at control rate
  back = read_log(tmp_path / "r.mcap").episode
  np.testing.assert_array_equal(back.x, ep.x[::round(1 / (per_s * robot.timestep))])


def test_bad_options_are_refused(robot, tmp_path):
  c, sc = LQRController(robot.params, Ts=TS), _scenario()
  for kw, match in (({"rate": 300.0}, "does not divide"), ({"rate": "fast"}, "rate must be"),
                    ({"scalar_encoding": "xml"}, "scalar_encoding"), ({"flush_every": 0}, "flush_every"),
                    ({"compression": "gzip"}, "compression")):
    with pytest.raises(ValueError, match=match):
      McapLogger(tmp_path / "x.mcap", robot=robot, controller=c, scenario=sc, **kw)
  part_path(tmp_path / "y.mcap").write_bytes(b"left over")
  with pytest.raises(LogWriteError, match="recover"):
    McapLogger(tmp_path / "y.mcap", robot=robot, controller=c, scenario=sc)


def test_part_file_until_complete_then_renamed(robot, tmp_path):
  path = tmp_path / "r.mcap"
  seen = []

  class Probe:
    def start(self, *a):
      pass

    def period(self, *a):
      seen.append((path.exists(), part_path(path).exists()))

    def finish(self, ep):
      pass

  c, sc = LQRController(robot.params, Ts=TS), _scenario("tilt", 0.5)
  logger = McapLogger(path, robot=robot, controller=c, scenario=sc)
  try:
    sim.run(robot, c, sc, observers=[logger, Probe()])
  finally:
    written = logger.close()
  assert seen and all(s == (False, True) for s in seen)
  assert written == path and path.exists() and not part_path(path).exists()


def test_a_run_that_raises_leaves_a_valid_part(robot, tmp_path):
  path = tmp_path / "r.mcap"

  class Boom:
    def start(self, *a):
      pass

    def period(self, k, *a):
      if k == 12:
        raise RuntimeError("observer failed")

    def finish(self, ep):
      pass

  c, sc = LQRController(robot.params, Ts=TS), _scenario()
  logger = McapLogger(path, robot=robot, controller=c, scenario=sc)
  with pytest.raises(RuntimeError, match="observer failed"):
    try:
      sim.run(robot, c, sc, observers=[logger, Boom()])
    finally:
      logger.close()
  assert not path.exists() and part_path(path).exists()
  with open(part_path(path), "rb") as f:
    assert make_reader(f).get_summary() is not None   # finished as MCAP, just not renamed
  back = read_log(part_path(path)).episode
  # every row up to the failing period's end but the last (its input never came)
  assert back.status.value == "interrupted"
  assert back.end_time == pytest.approx(1.3 - robot.timestep)


def test_signal_handlers_set_a_flag_and_are_restored(robot, tmp_path):
  def previous(signum, frame):
    pass

  old = signal.signal(signal.SIGTERM, previous)
  try:
    logger = McapLogger(tmp_path / "r.mcap", robot=robot,
                        controller=LQRController(robot.params, Ts=TS), scenario=_scenario())
    assert not logger.stop_requested()
    signal.raise_signal(signal.SIGTERM)
    assert logger.stop_requested()
    logger.close()
    assert signal.getsignal(signal.SIGTERM) is previous
  finally:
    signal.signal(signal.SIGTERM, old)


def test_a_second_signal_aborts(robot, tmp_path):
  old = signal.getsignal(signal.SIGTERM)
  logger = McapLogger(tmp_path / "r.mcap", robot=robot,
                      controller=LQRController(robot.params, Ts=TS), scenario=_scenario())
  try:
    signal.raise_signal(signal.SIGTERM)
    with pytest.raises(SystemExit) as exc:
      signal.raise_signal(signal.SIGTERM)
    assert exc.value.code == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is old   # restored before raising
  finally:
    logger.close()


def test_a_signal_nobody_polls_still_ends_the_run(robot, tmp_path):
  """Without stop=logger.stop_requested the logger raises two periods later,
  as the unhandled signal would have; the .part is a valid MCAP."""
  path = tmp_path / "r.mcap"

  class Signal:
    def start(self, *a):
      pass

    def period(self, k, *a):
      if k == 3:
        signal.raise_signal(signal.SIGINT)

    def finish(self, ep):
      pass

  c, sc = LQRController(robot.params, Ts=TS), _scenario()
  logger = McapLogger(path, robot=robot, controller=c, scenario=sc)
  with pytest.raises(KeyboardInterrupt):
    try:
      sim.run(robot, c, sc, observers=[logger, Signal()])
    finally:
      logger.close()
  back = read_log(part_path(path)).episode
  assert back.tc.size == 6 and back.status.value == "interrupted"


def test_two_runs_in_one_process_never_mix(robot, tmp_path):
  c = LQRController(robot.params, Ts=TS)
  a_sc, b_sc = _scenario("tilt", 0.5), _scenario("push", 0.8)
  a = McapLogger(tmp_path / "a.mcap", robot=robot, controller=c, scenario=a_sc)
  b = McapLogger(tmp_path / "b.mcap", robot=robot, controller=c, scenario=b_sc)
  try:
    sim.run(robot, c, a_sc, observers=[a])
    sim.run(robot, c, b_sc, observers=[b])
  finally:
    a.close()
    b.close()
  for name, sc in (("a", a_sc), ("b", b_sc)):
    msgs, _, meta, _ = _messages(tmp_path / f"{name}.mcap")
    assert len(msgs["/state"]) == round(sc.duration / robot.timestep) + 1
    assert json.loads(meta["scenario"]["name"]) == sc.name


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


def test_report_flags_a_subsampled_log(robot, tmp_path, capsys, u_limit):
  _run(robot, tmp_path / "r.mcap", rate="control", u_limit=u_limit)
  assert main(["report", str(tmp_path / "r.mcap"), "--no-plots"]) == 1
  assert "differ from the in-run metrics" in capsys.readouterr().err


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all\n",
                                     b"\x89MCAP0\r\n" + bytes(range(256)) * 4])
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
