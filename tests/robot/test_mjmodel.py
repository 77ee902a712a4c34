"""The MJCF robot: file = defaults, compiled model = analytic model, errors.

The raw file is compiled directly with mujoco.MjModel.from_xml_path (not
through the loader) and compared with what the loader builds from
RobotParams(); the compiled model's bodies are compared with the analytic
model's quantities written out here from Yamamoto's formulas, and its full
mass matrix, projected onto the rolling robot's three speeds by a Jacobian
built by hand, with analytic.mass_matrix.
"""

from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic, mjmodel
from twsbr_mj.robot.mjmodel import ModelFileError, RobotModel, SimOptions
from twsbr_mj.robot.params import ParameterError, RobotParams

REPO_MODEL = Path(__file__).resolve().parents[2] / "models" / "twsbr.xml"

# every array of the compiled model that a parameter or a documented setting defines
FIELDS = [
  "body_mass",
  "body_inertia",
  "body_ipos",
  "body_iquat",
  "body_pos",
  "body_quat",
  "geom_type",
  "geom_size",
  "geom_pos",
  "geom_quat",
  "geom_solref",
  "geom_solimp",
  "geom_friction",
  "geom_condim",
  "geom_contype",
  "geom_conaffinity",
  "geom_bodyid",
  "site_pos",
  "jnt_type",
  "jnt_axis",
  "jnt_pos",
  "dof_damping",
  "dof_armature",
  "dof_frictionloss",
  "actuator_trntype",
  "actuator_trnid",
  "actuator_gear",
  "actuator_gaintype",
  "actuator_gainprm",
  "actuator_biastype",
  "actuator_biasprm",
  "actuator_dyntype",
  "actuator_ctrllimited",
  "actuator_ctrlrange",
  "key_qpos",
  "sensor_type",
  "sensor_objid",
]


def _raw_model(path=None) -> mujoco.MjModel:
  return mujoco.MjModel.from_xml_path(str(path or mjmodel.default_model_path()))


def _body(m, name):
  return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)


def _geom(m, name):
  return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)


def test_packaged_model_path_resolves():
  path = mjmodel.default_model_path()
  assert path.is_file() and path.name == "twsbr.xml"
  # the packaged copy is the repository's file, not a stale one
  if REPO_MODEL.is_file():
    assert path.read_bytes() == REPO_MODEL.read_bytes()


@pytest.mark.parametrize("source", ["packaged", "repository"])
def test_file_numbers_are_the_defaults(robot, source):
  path = mjmodel.default_model_path() if source == "packaged" else REPO_MODEL
  if source == "repository" and not REPO_MODEL.is_file():
    path = mjmodel.default_model_path()  # an installed test run without the checkout
  raw = _raw_model(path)
  built = robot.model
  for counts in ("nq", "nv", "nu", "nbody", "ngeom", "nsensor", "nkey", "nsite"):
    assert getattr(raw, counts) == getattr(built, counts), counts
  for name in FIELDS:
    a, b = np.asarray(getattr(raw, name)), np.asarray(getattr(built, name))
    assert a.shape == b.shape, name
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=0, err_msg=name)
  assert raw.opt.timestep == built.opt.timestep == SimOptions().timestep
  assert raw.opt.integrator == built.opt.integrator == mjmodel.Integrator(SimOptions().integrator).mj
  assert raw.opt.cone == built.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
  assert SimOptions().contact_cone == "elliptic"
  assert raw.opt.impratio == built.opt.impratio == mjmodel.ELLIPTIC_IMPRATIO
  for g in range(raw.ngeom):  # the solref of every geom that can touch another
    if raw.geom_contype[g] or raw.geom_conaffinity[g]:
      np.testing.assert_array_equal(raw.geom_solref[g], built.geom_solref[g])
  np.testing.assert_array_equal(
    built.geom_solref[built.geom("floor").id], [SimOptions().contact_timeconst, 1.0]
  )
  np.testing.assert_array_equal(raw.opt.gravity, built.opt.gravity)
  np.testing.assert_array_equal(raw.opt.gravity, [0.0, 0.0, -RobotParams().g])


def _expected_quantities(p: RobotParams) -> dict:
  """The analytic model's bodies, from Yamamoto's formulas on the raw fields."""
  L = p.H / 2
  return {
    "M": p.M,
    "m": p.m,
    "L": L,
    "J_body": [p.M * (p.W**2 + p.H**2) / 12, p.M * L**2 / 3, p.M * (p.W**2 + p.D**2) / 12],
    "J_wheel": [p.m * p.R**2 / 4, p.m * p.R**2 / 2, p.m * p.R**2 / 4],
    "armature": p.n**2 * p.J_m,
    "gain": p.n * p.K_t / p.R_m,
    "emf": p.n**2 * p.K_t * p.K_b / p.R_m,
  }


PARAM_VARIANTS = [
  RobotParams(),
  RobotParams(M=0.8, R=0.05, W=0.2, H=0.2, D=0.06, m=0.04, n=2.0, J_m=2e-5, f_m=0.003, v_supply=9.0, g=9.7),
]


@pytest.mark.parametrize("p", PARAM_VARIANTS, ids=["defaults", "changed"])
def test_compiled_bodies_equal_analytic_quantities(p):
  m = RobotModel(p).model
  e = _expected_quantities(p)
  ch, wl, wr = _body(m, "chassis"), _body(m, "wheel_l"), _body(m, "wheel_r")
  assert mujoco.mj_getTotalmass(m) == pytest.approx(p.M + 2 * p.m, rel=1e-12)
  assert m.body_mass[ch] == pytest.approx(e["M"], rel=1e-12)
  assert m.body_mass[wl] == m.body_mass[wr] == pytest.approx(e["m"], rel=1e-12)
  # principal axes = body axes (roll x, pitch y, yaw z)
  np.testing.assert_array_equal(m.body_iquat[[ch, wl, wr]], np.tile([1.0, 0, 0, 0], (3, 1)))
  np.testing.assert_allclose(m.body_inertia[ch], e["J_body"], rtol=1e-12)
  np.testing.assert_allclose(m.body_inertia[wl], e["J_wheel"], rtol=1e-12)
  np.testing.assert_allclose(m.body_inertia[wr], e["J_wheel"], rtol=1e-12)
  # COM L above the axle; chassis frame at the axle; left wheel at +y
  np.testing.assert_allclose(m.body_ipos[ch], [0, 0, e["L"]], rtol=1e-12, atol=0)
  np.testing.assert_allclose(m.body_pos[ch], [0, 0, p.R], rtol=1e-12, atol=0)
  np.testing.assert_allclose(m.body_pos[wl], [0, p.W / 2, 0], rtol=1e-12, atol=0)
  np.testing.assert_allclose(m.body_pos[wr], [0, -p.W / 2, 0], rtol=1e-12, atol=0)
  np.testing.assert_allclose(m.body_ipos[[wl, wr]], 0.0, atol=0)
  # geometry: sphere collision of radius R, visual cylinder of radius R, block D x W x H
  for side in ("l", "r"):
    col = _geom(m, f"wheel_{side}_collision")
    vis = _geom(m, f"wheel_{side}_visual")
    assert m.geom_type[col] == mujoco.mjtGeom.mjGEOM_SPHERE
    assert m.geom_size[col, 0] == pytest.approx(p.R, rel=1e-12)
    assert m.geom_type[vis] == mujoco.mjtGeom.mjGEOM_CYLINDER
    assert m.geom_size[vis, 0] == pytest.approx(p.R, rel=1e-12)
    assert m.geom_contype[vis] == 0 and m.geom_conaffinity[vis] == 0
  box = _geom(m, "chassis")
  np.testing.assert_allclose(m.geom_size[box], [p.D / 2, p.W / 2, p.H / 2], rtol=1e-12)
  np.testing.assert_allclose(m.geom_pos[box], [0, 0, p.H / 2], rtol=1e-12, atol=0)
  # motor: hinge damping f_m, armature n^2 J_m, affine actuator in volts
  for j in mjmodel.WHEEL_JOINTS:
    dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
    assert m.dof_damping[dof] == pytest.approx(p.f_m, rel=1e-12)
    assert m.dof_armature[dof] == pytest.approx(e["armature"], rel=1e-12)
  np.testing.assert_allclose(m.actuator_gainprm[:, 0], e["gain"], rtol=1e-12)
  np.testing.assert_allclose(m.actuator_biasprm[:, :3], [[0, 0, -e["emf"]]] * 2, rtol=1e-12, atol=0)
  np.testing.assert_allclose(m.actuator_ctrlrange, [[-p.v_supply, p.v_supply]] * 2, rtol=1e-12)
  assert np.all(m.actuator_ctrllimited == 1)
  np.testing.assert_allclose(m.opt.gravity, [0, 0, -p.g], rtol=1e-12)
  np.testing.assert_allclose(m.site_pos[0], [0, 0, e["L"]], rtol=1e-12, atol=0)
  assert m.key_qpos[0, 2] == pytest.approx(p.R, rel=1e-12)


def _projected_mass_matrix(robot: RobotModel, psi: float, phi: float) -> np.ndarray:
  """J^T M_mujoco J at pitch psi, yaw phi, with qvel = J (theta', psi', phi')."""
  p, m = robot.params, robot.model
  d = mujoco.MjData(m)
  d.qpos[2] = p.R
  xyzw = Rotation.from_euler("ZY", [phi, psi]).as_quat()  # R_z(phi) R_y(psi)
  d.qpos[3:7] = [xyzw[3], *xyzw[:3]]
  mujoco.mj_forward(m, d)
  full = np.zeros((m.nv, m.nv))
  mujoco.mj_fullM(m, d, full)
  k = p.W / (2 * p.R)
  dl, dr = robot.idx.wheel_dof
  J = np.zeros((m.nv, 3))
  J[0, 0], J[1, 0] = p.R * np.cos(phi), p.R * np.sin(phi)  # rolling: v = R theta'
  J[3, 2], J[4, 1], J[5, 2] = -np.sin(psi), 1.0, np.cos(psi)  # body-frame angular velocity
  J[dl] = [1.0, -1.0, -k]  # hinge = absolute - pitch
  J[dr] = [1.0, -1.0, k]
  return J.T @ full @ J


@pytest.mark.parametrize("p", PARAM_VARIANTS, ids=["defaults", "changed"])
def test_mujoco_mass_matrix_equals_analytic(p):
  robot = RobotModel(p)
  for psi, phi in [(0.0, 0.0), (0.3, 1.2), (-0.7, -2.5), (1.2, 4.0)]:
    D = _projected_mass_matrix(robot, psi, phi)
    Da = analytic.mass_matrix(p, psi)
    assert np.max(np.abs(D - Da)) <= 1e-12 * np.max(np.abs(Da)), (psi, phi, D, Da)


def test_changing_a_parameter_changes_the_model():
  base = RobotModel().model
  for name, value in [("M", 0.9), ("R", 0.05), ("W", 0.2), ("J_m", 3e-5), ("K_t", 0.4)]:
    p = RobotParams().replace(**{name: value})
    m = RobotModel(p).model
    changed = [f for f in FIELDS if not np.array_equal(getattr(m, f), getattr(base, f))]
    assert changed, name
    e = _expected_quantities(p)
    ch = _body(m, "chassis")
    assert m.body_mass[ch] == pytest.approx(e["M"], rel=1e-12)
    assert m.geom_size[_geom(m, "wheel_l_collision"), 0] == pytest.approx(p.R, rel=1e-12)
    assert m.body_pos[_body(m, "wheel_l"), 1] == pytest.approx(p.W / 2, rel=1e-12)
    assert m.dof_armature[_wheel_dofs(m)].tolist() == pytest.approx([e["armature"]] * 2, rel=1e-12)
    assert m.actuator_gainprm[0, 0] == pytest.approx(e["gain"], rel=1e-12)


def _wheel_dofs(m):
  return [m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in mjmodel.WHEEL_JOINTS]


def test_resting_height_follows_radius_and_weight():
  light, heavy, big = (
    RobotModel(RobotParams(M=0.3)),
    RobotModel(RobotParams(M=1.2)),
    RobotModel(RobotParams(R=0.05)),
  )
  # soft contact: the wheels sink a little, more under more weight
  assert 0 < light.params.R - light.rest_height < heavy.params.R - heavy.rest_height < 1e-3
  assert 0 < big.params.R - big.rest_height < 1e-3


def test_sim_options_applied():
  r = RobotModel(options=SimOptions(timestep=0.0005, integrator="implicitfast", contact_timeconst=0.004))
  m = r.model
  assert m.opt.timestep == 0.0005 and r.timestep == 0.0005
  assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
  for g in ("floor", "wheel_l_collision", "wheel_r_collision"):
    np.testing.assert_array_equal(m.geom_solref[_geom(m, g)], [0.004, 1.0])
  # the file's elliptic cone gives way to a pyramidal choice, and back
  pyramidal = RobotModel(options=SimOptions(contact_cone="pyramidal")).model
  assert (pyramidal.opt.cone, pyramidal.opt.impratio) == (mujoco.mjtCone.mjCONE_PYRAMIDAL, 1.0)
  elliptic = RobotModel(options=SimOptions(contact_cone="elliptic")).model
  assert (elliptic.opt.cone, elliptic.opt.impratio) == (mujoco.mjtCone.mjCONE_ELLIPTIC, 100.0)


@pytest.mark.parametrize(
  "kwargs, field",
  [
    ({"timestep": 0.0}, "timestep"),
    ({"timestep": -1e-3}, "timestep"),
    ({"timestep": True}, "timestep"),
    ({"contact_timeconst": float("nan")}, "contact_timeconst"),
    ({"integrator": "leapfrog"}, "integrator"),
    ({"motor_backend": "steam"}, "motor backend"),
  ],
)
def test_sim_options_refused(kwargs, field):
  with pytest.raises(InputError, match=field):
    SimOptions(**kwargs)


def test_missing_model_file(tmp_path):
  missing = tmp_path / "nowhere.xml"
  with pytest.raises(ModelFileError) as e:
    RobotModel(model_path=missing)
  assert str(missing) in str(e.value) and "does not exist" in str(e.value)


def test_malformed_model_file(tmp_path):
  bad = tmp_path / "bad.xml"
  bad.write_text("<mujoco><worldbody><body name='chassis'>\n</mujoco>\n")
  with pytest.raises(ModelFileError) as e:
    RobotModel(model_path=bad)
  assert str(bad) in str(e.value) and "not valid MJCF" in str(e.value)


def test_model_file_without_the_robot(tmp_path):
  # valid MJCF, but not this robot: name the missing parts, not an AttributeError
  other = tmp_path / "other.xml"
  other.write_text("<mujoco><worldbody><geom name='floor' type='plane' size='1 1 1'/></worldbody></mujoco>\n")
  with pytest.raises(ModelFileError) as e:
    RobotModel(model_path=other)
  assert "'chassis'" in str(e.value) and "'motor_l'" in str(e.value)


def test_wheel_floor_friction_refused():
  with pytest.raises(ParameterError) as e:
    RobotModel(RobotParams(f_w=0.01))
  assert "'f_w'" in str(e.value) and "0.01" in str(e.value)


def test_sensors_an_embedded_controller_has(robot):
  m = robot.model
  kinds = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i): m.sensor_type[i] for i in range(m.nsensor)}
  assert kinds["encoder_l"] == kinds["encoder_r"] == mujoco.mjtSensor.mjSENS_JOINTPOS
  assert kinds["gyro"] == mujoco.mjtSensor.mjSENS_GYRO
  assert kinds["accelerometer"] == mujoco.mjtSensor.mjSENS_ACCELEROMETER


def test_xml_of_the_built_model_recompiles(robot):
  # the loader's spec round-trips to XML (what a log attaches). MuJoCo's XML
  # writer prints 6 significant digits, so the motor constants come back
  # ~1e-6 off (measured 9.4e-7 for the gain): close, not bit-exact.
  m = mujoco.MjModel.from_xml_string(robot.xml)
  for name in ("body_mass", "body_inertia", "body_ipos", "geom_size", "dof_armature", "dof_damping"):
    np.testing.assert_allclose(getattr(m, name), getattr(robot.model, name), rtol=1e-12)
  for name in ("actuator_gainprm", "actuator_biasprm"):
    np.testing.assert_allclose(getattr(m, name), getattr(robot.model, name), rtol=2e-6)
