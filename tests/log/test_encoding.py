"""Log encoders, 3D scene and layout: checked against independent decoders
(google.protobuf via mcap_protobuf, the SDK's own message encoder, MuJoCo's
kinematics), no simulation runs."""

import json

import mujoco
import numpy as np
import pytest
from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from twsbr_mj.controllers.base import ControlStatus
from twsbr_mj.log import encoding as enc
from twsbr_mj.log import layout
from twsbr_mj.log.scene import SceneModel, qpos_from_state, quat_mul, quat_rotate
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.robot.params import RobotParams

FRAMES = [("world", "chassis"), ("chassis", "wheel_l"), ("chassis", "wheel_r")]


def _decoder(name, data=None, sid=1):
  schema = Schema(
    id=sid, data=enc.file_descriptor_set() if data is None else data, encoding="protobuf", name=name
  )
  return DecoderFactory().decoder_for("protobuf", schema)


def _special_floats():
  return np.array([0.0, -0.0, 1e-310, -1.5e300, np.pi, 1 / 3, np.nextafter(1.0, 2.0), -7.25])


def test_state_rows_decode_to_the_exact_doubles():
  rng = np.random.default_rng(1)
  n = 8
  names = (
    "theta",
    "psi",
    "dtheta",
    "dpsi",
    "phi",
    "dphi",
    "x",
    "v_l",
    "v_r",
    "theta_ref",
    "psi_ref",
    "phi_ref",
    "position_ref",
  )
  cols = {name: rng.normal(size=n) for name in names}
  cols["y"] = _special_floats()
  cols["qpos"] = rng.normal(size=(n, 9))
  dec = _decoder("twsbr.State")
  for i, data in enumerate(enc.encode_protobuf(enc.STATE, cols)):
    m = dec(data)
    for name in names + ("y",):
      assert getattr(m, name) == cols[name][i]
    assert np.signbit(m.y) == np.signbit(cols["y"][i])
    assert list(m.qpos) == cols["qpos"][i].tolist()


def test_state_without_qpos_leaves_the_field_out():
  cols = {name: np.arange(3.0) for name in ("theta", "psi", "dtheta", "dpsi", "phi", "dphi", "x", "y")}
  cols["qpos"] = np.zeros((3, 0))
  m = _decoder("twsbr.State")(enc.encode_protobuf(enc.STATE, cols)[2])
  assert m.theta == 2.0 and len(m.qpos) == 0


def test_control_varints_of_mixed_lengths_keep_row_order():
  rng = np.random.default_rng(2)
  n = 40
  iters = rng.choice([0, 1, 127, 128, 300, 16384, 2**31 - 1], size=n)
  cols = {
    "v_l": rng.normal(size=n),
    "v_r": rng.normal(size=n),
    "v_l_applied": rng.normal(size=n),
    "v_r_applied": rng.normal(size=n),
    "saturated": rng.random(n) > 0.5,
    "status": rng.integers(0, 3, n),
    "compute_time": rng.random(n),
    "solve_time": rng.random(n),
    "iterations": iters,
    "state": rng.normal(size=(n, 6)),
    "reference": rng.normal(size=(n, 3)),
  }
  dec = _decoder("twsbr.Control")
  for i, data in enumerate(enc.encode_protobuf(enc.CONTROL, cols)):
    m = dec(data)
    assert m.iterations == iters[i]
    assert m.status == cols["status"][i] and m.saturated == cols["saturated"][i]
    assert (m.v_l, m.v_r, m.v_l_applied, m.v_r_applied) == tuple(
      cols[k][i] for k in ("v_l", "v_r", "v_l_applied", "v_r_applied")
    )
    assert (m.compute_time, m.solve_time) == (cols["compute_time"][i], cols["solve_time"][i])
    assert list(m.state) == cols["state"][i].tolist()
    assert list(m.reference) == cols["reference"][i].tolist()


def test_varint_matches_protobuf_for_negative_and_large_values():
  values = np.array([0, 1, 127, 128, 2**35, -1, -(2**31)])
  buf, length = enc.varint(values)
  from google.protobuf.internal import encoder

  for v, row, n in zip(values.tolist(), buf, length):
    out = []
    encoder._EncodeSignedVarint(out.append, v)
    assert bytes(row[:n]) == b"".join(out)


def test_descriptor_names_the_control_status_enum():
  from google.protobuf.descriptor_pb2 import FileDescriptorSet

  fds = FileDescriptorSet.FromString(enc.file_descriptor_set())
  (fd,) = fds.file
  assert fd.package == "twsbr"
  names = {m.name for m in fd.message_type}
  assert names == {s.short_name for s in enc.SPECS}
  (enum,) = fd.enum_type
  assert {v.name: v.number for v in enum.value} == {s.name: int(s) for s in ControlStatus}


def test_bad_columns_are_refused():
  with pytest.raises(ValueError, match="rows"):
    enc.encode_protobuf(enc.STATE, {"v_l": np.zeros(3), "v_r": np.zeros(2)})
  with pytest.raises(ValueError, match="state"):
    enc.encode_protobuf(enc.CONTROL, {"state": np.zeros((2, 5))})
  with pytest.raises(ValueError, match="scalar encoding"):
    enc.encode(enc.STATE, {"v_l": np.zeros(1)}, "cbor")


def test_frame_transforms_equal_the_sdk_encoding():
  rng = np.random.default_rng(3)
  # timestamps with every varint length: 0, < 1 s, whole seconds, many seconds
  ns = np.array([0, 1, 999_999_999, 1_000_000_000, 1_000_000_001, 3_600_123_456_789, 1_000])
  n = ns.size
  tr = rng.normal(size=(n, 3, 3))
  ro = rng.normal(size=(n, 3, 4))
  tr[1] = 0.0  # zero fields: the SDK leaves them out, we write them; decoding must agree
  ours = enc.encode_frame_transforms(ns, FRAMES, tr, ro)
  dec = _decoder("foxglove.FrameTransforms", FrameTransforms.get_schema().data)
  for i in range(n):
    stamp = Timestamp(int(ns[i] // 10**9), int(ns[i] % 10**9))
    sdk = FrameTransforms(
      transforms=[
        FrameTransform(
          timestamp=stamp,
          parent_frame_id=p,
          child_frame_id=c,
          translation=Vector3(x=tr[i, j, 0], y=tr[i, j, 1], z=tr[i, j, 2]),
          rotation=Quaternion(x=ro[i, j, 0], y=ro[i, j, 1], z=ro[i, j, 2], w=ro[i, j, 3]),
        )
        for j, (p, c) in enumerate(FRAMES)
      ]
    ).encode()
    assert dec(ours[i]) == dec(sdk)


def test_metrics_message_keeps_non_finite_doubles_and_types():
  m = {
    "status": "fell",
    "end_time": 1.25,
    "settling_theta_s": np.inf,
    "overshoot_phi_pct": np.nan,
    "low": -np.inf,
    "fell_at": None,
    "periods": 12,
    "solver_failures": 0,
    "supply_saturated": True,
    "message": "",
  }
  spec = enc.metrics_spec(m)
  data = enc.encode_metrics(spec, m)
  fds = enc.file_descriptor_set((spec,), file=enc.METRICS_FILE)
  d = _decoder("twsbr.Metrics", fds)(data)  # google.protobuf's dynamic decoder
  assert d.status == "fell" and d.end_time == 1.25 and d.periods == 12
  assert d.settling_theta_s == np.inf and d.low == -np.inf
  assert np.isnan(d.overshoot_phi_pct) and np.isnan(d.fell_at)
  assert d.supply_saturated is True and d.solver_failures == 0 and d.message == ""
  units = json.loads(enc.channel_units(spec))
  assert units["settling_theta_s"] == "s" and units["overshoot_phi_pct"] == "%"
  assert units["periods"] == "1" and units["status"] == ""


def test_metadata_json_is_standard_and_exact():
  from twsbr_mj.log import metajson

  values = {
    "a": [1.0, np.inf, -np.inf, np.nan, 0.1 + 0.2, 5e-324],
    "b": {"c": np.float64(-0.0)},
    "s": "NaN",
    "n": None,
    "i": 2**60,
  }
  text = metajson.dumps(values)
  strict = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard token {c}"))
  assert strict["a"][1] == {"$float": "Infinity"} and strict["s"] == "NaN"
  back = metajson.loads(text)
  assert back["a"][:3] == [1.0, np.inf, -np.inf] and np.isnan(back["a"][3])
  assert back["a"][4] == 0.1 + 0.2 and back["a"][5] == 5e-324
  assert str(back["b"]["c"]) == "-0.0" and back["s"] == "NaN" and back["n"] is None
  assert back["i"] == 2**60
  # logs written before the fix (Python's NaN/Infinity tokens) read the same
  assert metajson.loads('{"x": Infinity, "y": NaN}')["x"] == np.inf


# --- scene ---------------------------------------------------------------------


def test_frames_compose_to_mujoco_body_poses(robot):
  scene = SceneModel(robot)
  assert scene.frame_pairs == FRAMES
  m, d = robot.model, robot.make_data()
  rng = np.random.default_rng(4)
  qpos = np.empty((5, m.nq))
  for i in range(5):
    q = rng.normal(size=m.nq)
    q[3:7] /= np.linalg.norm(q[3:7])
    qpos[i] = q
  tr, rot = scene.transforms(qpos)
  wxyz = lambda q: np.r_[q[3], q[:3]]
  for i in range(5):
    d.qpos[:] = qpos[i]
    mujoco.mj_kinematics(m, d)
    pc, qc = tr[i, 0], wxyz(rot[i, 0])
    for j, name in ((1, "wheel_l"), (2, "wheel_r")):
      b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
      np.testing.assert_allclose(pc + quat_rotate(qc, tr[i, j]), d.xpos[b], atol=1e-12)
      q = quat_mul(qc, wxyz(rot[i, j]))
      assert min(np.abs(q - d.xquat[b]).max(), np.abs(q + d.xquat[b]).max()) < 1e-12


def test_hinges_off_the_body_origin_and_fixed_bodies():
  m = mujoco.MjModel.from_xml_string("""
  <mujoco><worldbody>
    <body name="a" pos="0.1 0.2 0.3" quat="0.9 0.1 0.3 0.2"><freejoint/>
      <geom type="capsule" size="0.01 0.05"/>
      <body name="b" pos="0.2 0 0" quat="0.8 0.0 0.6 0.0">
        <joint type="hinge" axis="0.3 0.4 0.5" pos="0.05 -0.02 0.01"/>
        <geom type="ellipsoid" size="0.01 0.02 0.03"/>
        <body name="c" pos="0 0.1 0"><geom type="box" size="0.01 0.01 0.01"/></body>
      </body>
    </body>
  </worldbody></mujoco>""")
  scene = SceneModel(m)
  assert [f.kind for f in scene.frames] == ["free", "hinge", "fixed"]
  d = mujoco.MjData(m)
  rng = np.random.default_rng(6)
  d.qpos[:] = rng.normal(size=m.nq)
  d.qpos[3:7] /= np.linalg.norm(d.qpos[3:7])
  mujoco.mj_kinematics(m, d)
  tr, rot = scene.transforms(d.qpos[None].copy())
  wxyz = lambda q: np.r_[q[3], q[:3]]
  p, q = np.zeros(3), np.array([1.0, 0, 0, 0])
  for j, name in enumerate(("a", "b", "c")):  # compose down the chain
    p = p + quat_rotate(q, tr[0, j])
    q = quat_mul(q, wxyz(rot[0, j]))
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
    np.testing.assert_allclose(p, d.xpos[b], atol=1e-12)
    assert min(np.abs(q - d.xquat[b]).max(), np.abs(q + d.xquat[b]).max()) < 1e-12
  assert {p.kind for p in scene.primitives} == {"cylinder", "sphere", "cube"}


def test_primitives_follow_the_parameters():
  p = RobotParams().replace(W=0.2, R=0.05, H=0.2)
  scene = SceneModel(RobotModel(p))
  prims = {x.name: x for x in scene.primitives}
  assert "wheel_l_collision" not in prims  # collision spheres (group 3) are not drawn
  body = prims["chassis"]
  assert body.kind == "cube" and body.frame == "chassis"
  np.testing.assert_allclose(body.size, (p.D, p.W, p.H))
  np.testing.assert_allclose(body.position, (0, 0, p.H / 2))
  for side in ("l", "r"):
    wheel = prims[f"wheel_{side}_visual"]
    assert wheel.kind == "cylinder" and wheel.frame == f"wheel_{side}"
    np.testing.assert_allclose(wheel.size[:2], (2 * p.R, 2 * p.R))
    # the cylinder's axis (local z) points along the axle (y)
    q = np.r_[wheel.orientation[3], wheel.orientation[:3]]
    np.testing.assert_allclose(np.abs(quat_rotate(q, np.array([0.0, 0.0, 1.0]))), [0, 1, 0], atol=1e-12)
    assert f"wheel_{side}_spoke" in prims
  floor = prims["floor"]
  assert floor.frame == "world" and floor.position[2] + floor.size[2] / 2 == pytest.approx(0.0)


def test_qpos_from_state_matches_set_state(robot):
  rng = np.random.default_rng(5)
  d = robot.make_data()
  x = rng.normal(scale=0.5, size=(4, 6))
  pos = rng.normal(size=(4, 2))
  q = qpos_from_state(robot, x, pos)
  for i in range(4):
    robot.set_state(d, x[i], position=pos[i])
    np.testing.assert_allclose(q[i], d.qpos, atol=1e-15)
  with pytest.raises(ValueError, match="x must have shape"):
    qpos_from_state(robot, x[:, :5], pos)


# --- layout --------------------------------------------------------------------


def test_shipped_layout_is_the_generated_one():
  assert layout.layout_text() == layout.render(layout.build_layout())


def test_layout_plots_only_fields_the_log_has():
  lay = json.loads(layout.layout_text())
  topics = {"/state": enc.STATE, "/limits": enc.LIMITS}
  paths = []
  for pid, cfg in lay["configById"].items():
    for s in cfg.get("paths", []):
      topic, _, field = s["value"].partition(".")
      enc_spec = topics[topic]
      enc_spec.field(field)  # KeyError if the layout names a field the schema lacks
      paths.append(s["value"])
  for needed in (
    "/state.psi",
    "/state.position",
    "/state.position_ref",
    "/state.phi",
    "/state.phi_ref",
    "/state.v_l",
    "/state.v_r",
    "/limits.supply_max",
    "/limits.supply_min",
  ):
    assert needed in paths
  three_d = lay["configById"]["3D!robot"]
  assert three_d["followTf"] == "chassis" and three_d["topics"]["/scene"]["visible"]

  def leaves(node):
    if isinstance(node, str):
      return {node}
    return leaves(node["first"]) | leaves(node["second"])

  assert leaves(lay["layout"]) == set(lay["configById"])


def test_quat_mul_xyzw_is_quat_mul_bit_for_bit():
  """The frames' rotations in few NumPy passes: quat_mul's bits, reordered
  x, y, z, w, also for NaN, infinities, -0.0 and subnormals."""
  from twsbr_mj.log.scene import quat_mul_xyzw, wxyz_to_xyzw

  rng = np.random.default_rng(3)
  a, b = rng.normal(size=(2, 400, 2, 4)) * 10.0 ** rng.integers(-300, 300, size=(2, 400, 2, 4))
  special = np.array([np.nan, np.inf, -np.inf, -0.0, 0.0, 5e-324, 1.0])
  a[:50] = rng.choice(special, size=(50, 2, 4))
  b[25:75] = rng.choice(special, size=(50, 2, 4))
  with np.errstate(all="ignore"):
    want = wxyz_to_xyzw(quat_mul(a, b))
    got = quat_mul_xyzw(a, b)
    const = quat_mul_xyzw(a[0], b)  # one quaternion per frame, as the hinges' rest poses
    want_const = wxyz_to_xyzw(quat_mul(np.broadcast_to(a[0], b.shape), b))
  assert got.tobytes() == want.tobytes()
  assert const.tobytes() == want_const.tobytes()


def test_varints_of_small_values_match_protobuf():
  """One-byte varints (flags, status, small counts) take a short path: the
  same bytes as protobuf's encoder, and as the general path's."""
  from google.protobuf.internal import encoder

  for values in (np.array([0, 1, 0, 1], bool), np.array([0, 3, 127, 5], np.int8), np.arange(128)):
    buf, length = enc.varint(values)
    assert buf.shape == (values.size, 1) and length.tolist() == [1] * values.size
    for v, row, n in zip(values.tolist(), buf, length):
      out = []
      encoder._EncodeSignedVarint(out.append, int(v))
      assert bytes(row[:n]) == b"".join(out)
  buf, length = enc.varint(np.array([5, 128]))
  assert length.tolist() == [1, 2] and bytes(buf[0, :1]) == b"\x05" and bytes(buf[1]) == b"\x80\x01"
