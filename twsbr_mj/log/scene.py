"""The robot as Foxglove sees it: coordinate frames and primitives from the MJCF.

Foxglove has no MJCF loader, so the 3D view is rebuilt from the compiled
model: one frame per body (``world`` -> ``chassis`` from the free joint,
``chassis`` -> ``wheel_l``/``wheel_r`` from the hinges) and, per body, the
visible geoms (group < 3) as boxes, cylinders and spheres locked to that
frame. A thin white spoke is added to each wheel so that its rotation shows.

Everything here is plain data (no Foxglove import); :mod:`twsbr_mj.log.writer`
turns it into ``foxglove.SceneUpdate`` and ``foxglove.FrameTransforms``.
MuJoCo quaternions are (w, x, y, z), Foxglove's (x, y, z, w): the conversion
happens here, once.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from twsbr_mj.robot.mjmodel import RobotModel, quat_yaw_pitch

WORLD = "world"
VISIBLE_GROUPS = 3  # geoms in groups 0-2 are visual (MuJoCo viewer default)
FLOOR_EXTENT = 20.0  # m, side of the square drawn for an infinite plane
FLOOR_THICKNESS = 0.002  # m, drawn below z = 0
SPOKE_COLOR = (1.0, 1.0, 1.0, 1.0)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
  """(..., 4) MuJoCo (w, x, y, z) -> Foxglove (x, y, z, w)."""
  q = np.asarray(q, dtype=float)
  return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """Hamilton product of (..., 4) wxyz quaternions."""
  aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
  bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
  return np.stack(
    [
      aw * bw - ax * bx - ay * by - az * bz,
      aw * bx + ax * bw + ay * bz - az * by,
      aw * by - ax * bz + ay * bw + az * bx,
      aw * bz + ax * by - ay * bx + az * bw,
    ],
    axis=-1,
  )


# quat_mul's terms, the components in Foxglove's order (x, y, z, w): each is
# a_i * b_j (wxyz indices, flattened i * 4 + j) for its four terms, and the
# terms' signs (the first always +); x - y is x + (-y) in IEEE arithmetic, so
# the sums are quat_mul's, bit for bit
_XYZW_TERMS = np.array([[1, 4, 11, 14], [2, 7, 8, 13], [3, 6, 9, 12], [0, 5, 10, 15]])
_XYZW_SIGNS = np.array([[1, 1, 1, -1], [1, -1, 1, 1], [1, 1, -1, 1], [1, -1, -1, -1]], dtype=float).T


def quat_mul_xyzw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """wxyz_to_xyzw(quat_mul(a, b)) for (..., 4) wxyz quaternions, the same
  bits, in a few NumPy passes instead of one per product: every product
  a_i * b_j at once, then each component's terms summed in quat_mul's order."""
  p = np.asarray(a, dtype=float)[..., :, None] * np.asarray(b, dtype=float)[..., None, :]
  t = p.reshape(*p.shape[:-2], 16)[..., _XYZW_TERMS]  # (..., 4 components, 4 terms)
  s = _XYZW_SIGNS
  return ((t[..., 0] + s[1] * t[..., 1]) + s[2] * t[..., 2]) + s[3] * t[..., 3]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  # np.cross spends ~20 us in argument handling per call; this is plain arithmetic
  a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
  b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
  return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
  """Rotate (..., 3) vectors by (..., 4) wxyz unit quaternions."""
  q = np.asarray(q, dtype=float)
  v = np.asarray(v, dtype=float)
  w, u = q[..., 0:1], q[..., 1:4]
  t = 2.0 * _cross(u, np.broadcast_to(v, np.broadcast_shapes(u.shape, v.shape)))
  return v + w * t + _cross(u, t)


@dataclasses.dataclass(frozen=True)
class Primitive:
  """One shape, in the frame of the body it belongs to.

  kind: "cube", "cylinder" (axis along its local z) or "sphere"; size (3,) the
  full extents [m]; orientation (4,) xyzw; color (4,) rgba in [0, 1].
  """

  name: str
  kind: str
  frame: str
  position: tuple[float, float, float]
  orientation: tuple[float, float, float, float]
  size: tuple[float, float, float]
  color: tuple[float, float, float, float]


@dataclasses.dataclass(frozen=True)
class Frame:
  """A body frame relative to its parent body.

  kind: "free" (pose from qpos[adr:adr+7]), "hinge" (rotation by qpos[adr]
  about ``axis`` through ``joint_pos``) or "fixed". body_pos (3,) and
  body_quat (4,) wxyz: the body's rest pose in its parent.
  """

  parent: str
  child: str
  kind: str
  qpos_adr: int
  axis: tuple[float, float, float]
  joint_pos: tuple[float, float, float]
  body_pos: tuple[float, float, float]
  body_quat: tuple[float, float, float, float]


def _name(m: mujoco.MjModel, obj, i: int) -> str:
  return mujoco.mj_id2name(m, obj, i) or f"{'body' if obj == mujoco.mjtObj.mjOBJ_BODY else 'geom'}{i}"


def frames_of(m: mujoco.MjModel) -> list[Frame]:
  """Every body but the world, in body order (parents before children)."""
  out = []
  B = mujoco.mjtObj.mjOBJ_BODY
  for b in range(1, m.nbody):
    parent = WORLD if m.body_parentid[b] == 0 else _name(m, B, int(m.body_parentid[b]))
    nj = int(m.body_jntnum[b])
    common = dict(
      parent=parent,
      child=_name(m, B, b),
      body_pos=tuple(m.body_pos[b].tolist()),
      body_quat=tuple(m.body_quat[b].tolist()),
    )
    if nj == 0:
      out.append(Frame(kind="fixed", qpos_adr=-1, axis=(0.0, 0.0, 1.0), joint_pos=(0.0,) * 3, **common))
      continue
    if nj > 1:
      raise ValueError(f"body {common['child']!r} has {nj} joints; the scene supports one per body")
    j = int(m.body_jntadr[b])
    jtype = int(m.jnt_type[j])
    if jtype == mujoco.mjtJoint.mjJNT_FREE:
      kind = "free"
    elif jtype == mujoco.mjtJoint.mjJNT_HINGE:
      kind = "hinge"
    else:
      raise ValueError(f"body {common['child']!r}: joint type {jtype} is not supported by the scene")
    out.append(
      Frame(
        kind=kind,
        qpos_adr=int(m.jnt_qposadr[j]),
        axis=tuple(m.jnt_axis[j].tolist()),
        joint_pos=tuple(m.jnt_pos[j].tolist()),
        **common,
      )
    )
  return out


def primitives_of(m: mujoco.MjModel) -> list[Primitive]:
  """The visible geoms (group < 3) as primitives, plus a spoke on each hinged body."""
  G, B = mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_BODY
  out = []
  for g in range(m.ngeom):
    if m.geom_group[g] >= VISIBLE_GROUPS:
      continue
    b = int(m.geom_bodyid[g])
    frame = WORLD if b == 0 else _name(m, B, b)
    size = m.geom_size[g]
    rgba = m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]
    pos = np.array(m.geom_pos[g], dtype=float)
    quat = np.array(m.geom_quat[g], dtype=float)
    gtype = int(m.geom_type[g])
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
      kind, extent = "cube", 2 * size
    elif gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
      kind, extent = "cylinder", np.array([2 * size[0], 2 * size[0], 2 * size[1]])
    elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
      kind, extent = "sphere", np.full(3, 2 * size[0])
    elif gtype == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
      kind, extent = "sphere", 2 * size
    elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
      kind, extent = "cylinder", np.array([2 * size[0], 2 * size[0], 2 * (size[1] + size[0])])
    elif gtype == mujoco.mjtGeom.mjGEOM_PLANE:
      half = [s if s > 0 else FLOOR_EXTENT / 2 for s in size[:2]]
      kind, extent = "cube", np.array([2 * half[0], 2 * half[1], FLOOR_THICKNESS])
      pos = pos + quat_rotate(quat, np.array([0.0, 0.0, -FLOOR_THICKNESS / 2]))
    else:
      continue  # meshes, height fields: not drawn
    out.append(
      Primitive(
        name=_name(m, G, g),
        kind=kind,
        frame=frame,
        position=tuple(pos.tolist()),
        orientation=tuple(wxyz_to_xyzw(quat).tolist()),
        size=tuple(float(v) for v in extent),
        color=tuple(float(c) for c in rgba),
      )
    )
  # a spoke per wheel: a thin box from the hub to the rim just outside the visual disk
  for f in frames_of(m):
    if f.kind != "hinge":
      continue
    wheel = [p for p in out if p.frame == f.child and p.kind == "cylinder"]
    if not wheel:
      continue
    w = wheel[0]
    radius, half_width = w.size[0] / 2, w.size[2] / 2
    side = np.sign(f.body_pos[1]) or 1.0
    out.append(
      Primitive(
        name=f"{f.child}_spoke",
        kind="cube",
        frame=f.child,
        position=(radius / 2, float(side * (half_width + 0.001)), 0.0),
        orientation=(0.0, 0.0, 0.0, 1.0),
        size=(radius, 0.002, radius / 8),
        color=SPOKE_COLOR,
      )
    )
  return out


class SceneModel:
  """Frames and primitives of one compiled robot (a RobotModel or any
  mujoco.MjModel); poses from qpos, vectorised."""

  def __init__(self, robot: RobotModel | mujoco.MjModel):
    m = robot if isinstance(robot, mujoco.MjModel) else robot.model
    self.frames = frames_of(m)
    self.primitives = primitives_of(m)
    self.nq = int(m.nq)
    # the hinges about their body's origin, posed together in one pass of the
    # same elementwise arithmetic (the values do not change; the NumPy calls per
    # flush halve): frame indices, qpos addresses, unit axes (h, 3), rest
    # quaternions (h, 4) and positions (h, 3)
    hinges = [i for i, f in enumerate(self.frames) if f.kind == "hinge" and not any(f.joint_pos)]
    self._hinges = np.array(hinges, dtype=np.intp)
    self._others = [i for i in range(len(self.frames)) if i not in hinges]
    self._hinge_qpos = np.array([self.frames[i].qpos_adr for i in hinges], dtype=np.intp)
    self._hinge_axis = np.array(
      [np.asarray(self.frames[i].axis) / np.linalg.norm(self.frames[i].axis) for i in hinges]
    ).reshape(-1, 3)
    self._hinge_quat = np.array([self.frames[i].body_quat for i in hinges], dtype=float).reshape(-1, 4)
    self._hinge_pos = np.array([self.frames[i].body_pos for i in hinges], dtype=float).reshape(-1, 3)

  @property
  def frame_pairs(self) -> list[tuple[str, str]]:
    return [(f.parent, f.child) for f in self.frames]

  def transforms(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's pose in its parent for qpos (n, nq).

    Returns translations (n, m, 3) [m] and rotations (n, m, 4) xyzw.
    """
    qpos = np.asarray(qpos, dtype=float)
    if qpos.ndim != 2 or qpos.shape[1] != self.nq:
      raise ValueError(f"qpos must have shape (n, {self.nq}), got {qpos.shape}")
    n = qpos.shape[0]
    tr = np.empty((n, len(self.frames), 3))
    rot = np.empty((n, len(self.frames), 4))
    if self._hinges.size:
      half = 0.5 * qpos[:, self._hinge_qpos]  # (n, h)
      q_joint = np.concatenate([np.cos(half)[..., None], np.sin(half)[..., None] * self._hinge_axis], axis=-1)
      tr[:, self._hinges] = self._hinge_pos
      rot[:, self._hinges] = quat_mul_xyzw(self._hinge_quat, q_joint)
    for i in self._others:
      f = self.frames[i]
      if f.kind == "free":
        a = f.qpos_adr
        tr[:, i] = qpos[:, a : a + 3]
        rot[:, i, :3] = qpos[:, a + 4 : a + 7]  # wxyz -> xyzw
        rot[:, i, 3] = qpos[:, a + 3]
      elif f.kind == "hinge":
        half = 0.5 * qpos[:, f.qpos_adr]
        axis = np.asarray(f.axis) / np.linalg.norm(f.axis)
        q_joint = np.concatenate([np.cos(half)[:, None], np.sin(half)[:, None] * axis], axis=1)
        q = quat_mul(np.broadcast_to(f.body_quat, (n, 4)), q_joint)
        if any(f.joint_pos):
          # the joint axis passes through joint_pos: p = body_pos + R_body (jp - R_joint jp)
          jp = np.broadcast_to(np.asarray(f.joint_pos), (n, 3))
          offset = jp - quat_rotate(q_joint, jp)
          tr[:, i] = np.asarray(f.body_pos) + quat_rotate(np.broadcast_to(f.body_quat, (n, 4)), offset)
        else:
          tr[:, i] = f.body_pos
        rot[:, i] = wxyz_to_xyzw(q)
      else:
        tr[:, i] = f.body_pos
        rot[:, i] = wxyz_to_xyzw(np.asarray(f.body_quat))
    return tr, rot


def qpos_from_state(robot: RobotModel, x: np.ndarray, pos: np.ndarray) -> np.ndarray:
  """A MuJoCo qpos (n, nq) that shows state x (n, 6) at axle position pos (n, 2).

  For the analytic plant, which has no qpos: the same placement as
  :meth:`RobotModel.set_state` (axle at the resting height, body rotated by
  R_z(phi) R_y(psi), wheel hinges theta -+ W/(2R) phi - psi), vectorised.
  """
  x = np.asarray(x, dtype=float)
  pos = np.asarray(pos, dtype=float)
  if x.ndim != 2 or x.shape[1] != 6:
    raise ValueError(f"x must have shape (n, 6), got {x.shape}")
  if pos.shape != (x.shape[0], 2):
    raise ValueError(f"pos must have shape ({x.shape[0]}, 2), got {pos.shape}")
  p = robot.params
  n = x.shape[0]
  th, ps, ph = x[:, 0], x[:, 1], x[:, 4]
  k = p.W / (2 * p.R)
  qpos = np.zeros((n, robot.model.nq))
  qpos[:, 0:2] = pos
  qpos[:, 2] = robot.rest_height
  qpos[:, 3:7] = quat_yaw_pitch(ph, ps)
  il, ir = robot.idx.wheel_qpos
  qpos[:, il] = th - k * ph - ps
  qpos[:, ir] = th + k * ph - ps
  return qpos


__all__ = ["SceneModel", "Primitive", "Frame", "qpos_from_state", "wxyz_to_xyzw"]
