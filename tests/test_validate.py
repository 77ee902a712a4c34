"""`twsbr validate` and the contact-free twin.

The validation itself runs once through the CLI (what CI sees) and must pass
at the default settings; perturbing one model only must make it fail and name
the failing lines. The pieces it relies on are checked against independent
references: the twin against the analytic model for every integrator, the
continuous-time Jacobian recovered from mjd_transitionFD against finite
differences of mj_forward's accelerations, and the turning case against a
model without the non-holonomic terms, which it must reject.
"""

import copy
import json

import mujoco
import numpy as np
import pytest

from twsbr_mj import analytic, cli, plants, sim, twin, validate
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.mjmodel import RobotModel, SimOptions
from twsbr_mj.params import RobotParams

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _run_cli(capsys, *argv):
  code = cli.main(["validate", *argv])
  out, err = capsys.readouterr()
  return code, out, err


# --- the whole validation, as CI runs it -----------------------------------------

def test_validate_passes_at_the_defaults(tmp_path, capsys):
  # the whole validation as CI runs it: exit 0, every line present, every check passed
  code = cli.main(["validate", "--json", "--out", str(tmp_path)])
  report = json.loads(capsys.readouterr().out)
  assert code == 0 and report["passed"] and report["failures"] == []
  ids = {c["id"] for c in report["checks"]}
  for expected in ("1a", "1b", "1c", "2a", "2b", "3a", "3b", "3c", "3d", "4a.theta", "4a.psi",
                   "4a.phi", "4b.lqr.psi", "4c.theta", "4c.psi", "4c.phi", "5a", "5b", "6a",
                   "6b", "6c", "6d", "7"):
    assert expected in ids, expected
  statuses = {c["status"] for c in report["checks"]}
  assert statuses <= {"pass", "info", "n/a"}
  for c in report["checks"]:
    if c["status"] == "pass":
      assert c["value"] is not None and c["value"] <= c["tolerance"], c
  # the settings validated are the defaults
  d = SimOptions()
  s = report["settings"]
  assert (s["integrator"], s["timestep"], s["contact_timeconst"]) == \
      (d.integrator, d.timestep, d.contact_timeconst)
  # one overlay plot per trajectory case that ran, as real PNG files
  assert len(report["plots"]) >= 3
  for path in report["plots"]:
    with open(path, "rb") as f:
      assert f.read(8) == PNG_MAGIC


def test_table_output_names_every_line(tmp_path, capsys):
  code, out, _ = _run_cli(capsys, "--lines", "1,2", "--out", str(tmp_path))
  assert code == 0
  assert "1a" in out and "2a" in out and "PASS" in out and "tolerance" in out


# --- one model perturbed: exit 1, the failing lines named --------------------------

def test_perturbed_analytic_mass_fails_and_names_the_lines(tmp_path, capsys):
  M = RobotParams().M * 1.01
  code, out, _ = _run_cli(capsys, "--analytic-set", f"M={M!r}", "--lines", "1,2,3",
                          "--out", str(tmp_path))
  assert code == 1
  verdict = out.strip().splitlines()[-1]
  assert verdict.startswith("FAIL")
  for line in ("1a", "1c", "2a", "2b"):  # bodies, D(q), twin map and twin mass matrix
    assert line in verdict, line
  assert "1b" not in verdict  # the motor constants were not touched


def test_perturbed_analytic_motor_fails(capsys, tmp_path):
  code, out, _ = _run_cli(capsys, "--json", "--analytic-set", "K_t=0.32", "--lines", "1,2",
                          "--out", str(tmp_path))
  report = json.loads(out)
  assert code == 1 and not report["passed"]
  assert "1b" in report["failures"] and "2a" in report["failures"]
  assert "1a" not in report["failures"]


def test_perturbed_mujoco_side_fails():
  # the other way round: the MuJoCo model from different parameters
  report = validate.validate(params=RobotParams(m=0.0303), analytic_params=RobotParams(),
                             out=None, lines=["1"])
  assert report.exit_code == 1
  assert {c.id for c in report.failures} == {"1a", "1c"}


def test_turning_case_rejects_a_model_without_nonholonomic_terms(monkeypatch):
  # Yamamoto's equations drop -M L R sin(psi) phi'^2 (theta row) and
  # M L R sin(psi) theta' phi' (phi row); case (c) must see the difference
  case = next(c for c in validate.trajectory_cases() if c.key == "4c")
  robot = RobotModel()
  good = validate.trajectory_checks(validate.run_case(case, robot, robot.params))
  assert all(c.status == "pass" for c in good), [(c.id, c.value) for c in good]
  full_bias = analytic.bias

  def yamamoto_bias(p, q, dq):
    h = full_bias(p, q, dq)
    s = np.sin(q[1])
    h[0] += p.M * p.L * p.R * s * dq[2]**2
    h[2] -= p.M * p.L * p.R * s * dq[0] * dq[2]
    return h

  monkeypatch.setattr(analytic, "bias", yamamoto_bias)
  bad = validate.trajectory_checks(validate.run_case(case, robot, robot.params))
  failed = {c.id for c in bad if c.status == "fail"}
  assert "4c.psi" in failed


def test_unavailable_mpc_is_reported_not_failed(monkeypatch):
  monkeypatch.setattr(validate, "_mpc_factory", lambda: (None, "not built yet"))
  report = validate.validate(out=None, lines=["4", "6"], cases=["4a", "4b.mpc"])
  mpc = [c for c in report.checks if c.id == "4b.mpc"]
  assert len(mpc) == 1 and mpc[0].status == "n/a" and "not built yet" in mpc[0].detail
  assert report.exit_code == 0
  assert any(c.id == "6a" and "4b.mpc n/a" in c.detail for c in report.checks)


def test_a_run_that_falls_fails(monkeypatch):
  # a controller that does nothing: both models fall; a fall is never a pass
  class Idle:
    Ts = validate.CONTROL_PERIOD
    preview = 0
    name = "idle"

    def reset(self):
      pass

    def __call__(self, t, x, ref):
      from twsbr_mj.controllers.base import ControlInfo
      return np.zeros(2), ControlInfo()

  case = validate.Case("4x", "falls", validate.trajectory_cases()[0].scenario, lambda p: Idle())
  robot = RobotModel()
  checks = validate.trajectory_checks(validate.run_case(case, robot, robot.params))
  assert all(c.status == "fail" for c in checks)
  assert "fell" in checks[0].detail


# --- bad input -------------------------------------------------------------------

@pytest.mark.parametrize("argv, needle", [
    (["--analytic-set", "M"], "NAME=VALUE"),
    (["--analytic-set", "M=heavy"], "not a number"),
    (["--analytic-set", "Q=1"], "unknown parameter"),
    (["--lines", "1,9"], "lines"),
])
def test_bad_arguments_exit_2(capsys, argv, needle, tmp_path):
  code, _, err = _run_cli(capsys, *argv, "--out", str(tmp_path))
  assert code == 2 and needle in err and len(err.strip().splitlines()) == 1


def test_differential_drive_checks_its_arguments():
  with pytest.raises(ValueError, match="amplitude"):
    validate.DifferentialDrive(LQRController(), amplitude=float("nan"))


# --- the twin against the analytic model ---------------------------------------------

@pytest.mark.parametrize("integrator", ["euler", "implicitfast", "implicit", "rk4"])
@pytest.mark.parametrize("dt", [0.0005, 0.002])
def test_twin_one_step_map_equals_the_analytic_step(integrator, dt):
  p = RobotParams()
  A, B = twin.transition(twin.build_twin(p, timestep=dt, integrator=integrator))
  Ad, Bd = twin.analytic_step(p, dt, integrator)
  assert np.max(np.abs(A - Ad)) / np.max(np.abs(Ad)) <= 1e-9
  assert np.max(np.abs(B - Bd)) / np.max(np.abs(Bd)) <= 1e-9


def test_twin_step_differs_between_integrators():
  # the comparison above can fail: Euler and implicitfast steps differ
  p = RobotParams()
  Ae, _ = twin.analytic_step(p, 0.002, "euler")
  Ai, _ = twin.analytic_step(p, 0.002, "implicitfast")
  A, _ = twin.transition(twin.build_twin(p, timestep=0.002, integrator="implicitfast"))
  assert np.max(np.abs(Ae - Ai)) > 1e-3
  assert np.max(np.abs(A - Ai)) < 1e-9 < np.max(np.abs(A - Ae))


@pytest.mark.parametrize("params", [RobotParams(), RobotParams(M=1.1, H=0.2, W=0.2, n=2.0)])
def test_twin_mass_matrix_is_D(params):
  tw = twin.build_twin(params)
  for psi in (-1.2, -0.3, 0.0, 0.5, 1.1):
    D = analytic.mass_matrix(params, psi)
    np.testing.assert_allclose(twin.mass_matrix(tw, psi), D, rtol=1e-12,
                               atol=1e-15 * np.abs(D).max())


def test_twin_xml_round_trips_every_number():
  # numbers are written with repr(): the compiled model holds the same doubles
  p = RobotParams(M=0.6123456789012345, R=0.0412345678901234)
  tw = twin.build_twin(p)
  chassis = mujoco.mj_name2id(tw.model, mujoco.mjtObj.mjOBJ_BODY, "chassis")
  assert tw.model.body_mass[chassis] == p.M
  assert tw.model.body_ipos[chassis, 2] == p.L


def test_twin_rejects_bad_settings():
  with pytest.raises(ValueError, match="integrator"):
    twin.build_twin(integrator="leapfrog")
  with pytest.raises(ValueError, match="timestep"):
    twin.build_twin(timestep=0.0)
  with pytest.raises(ValueError, match="dt"):
    twin.analytic_step(RobotParams(), -1.0, "euler")


def test_twin_state_map_round_trip():
  p = RobotParams()
  x = np.array([0.3, -0.2, 1.5, 0.7, 0.4, -0.9])
  tw = twin.build_twin(p)
  d = mujoco.MjData(tw.model)
  twin.set_state(tw, d, x)
  np.testing.assert_allclose(twin.to_analytic(p, np.concatenate([d.qpos, d.qvel])), x, rtol=1e-15)
  assert d.qpos[0] == pytest.approx(p.R * x[0])


# --- the contact model's linearisation ---------------------------------------------

def test_recovered_jacobian_equals_forward_differences_of_qacc():
  # independent reference: centered differences of mj_forward's qacc
  robot = RobotModel()
  J = validate._contact_jacobian(robot)
  m = robot.model
  nv = m.nv
  rest = robot.make_data()
  robot.set_state(rest, np.zeros(6))
  saved = m.opt.tolerance
  m.opt.tolerance = 0.0
  try:
    def qacc(dz):
      d = mujoco.MjData(m)
      d.qpos[:] = rest.qpos
      mujoco.mj_integratePos(m, d.qpos, dz[:nv], 1.0)
      d.qvel[:] = rest.qvel + dz[nv:]
      mujoco.mj_forward(m, d)
      return d.qacc.copy()
    ref = np.zeros((nv, 2 * nv))
    h = 1e-6
    for j in range(2 * nv):
      dz = np.zeros(2 * nv)
      dz[j] = h
      ref[:, j] = (qacc(dz) - qacc(-dz)) / (2 * h)
  finally:
    m.opt.tolerance = saved
  assert np.max(np.abs(J[nv:] - ref)) <= 1e-9 * np.max(np.abs(ref))
  np.testing.assert_array_equal(J[:nv, nv:], np.eye(nv))


def test_state_maps_invert_each_other():
  robot = RobotModel()
  E, P = validate._state_maps(robot)
  np.testing.assert_allclose(P @ E, np.eye(6), atol=1e-8)


def test_n_step_map_by_transition_and_by_differences_agree():
  robot = RobotModel()
  checks = {c.id: c for c in validate.check_linearization(robot, robot.params)}
  A_fd, B_fd = validate._n_step_fd(robot, 20)
  A1, B1 = validate._transition(robot, copy.copy(robot.model))
  AN = np.linalg.matrix_power(A1, 20)
  assert np.max(np.abs(AN - A_fd)) <= 1e-6 * np.max(np.abs(AN))
  assert checks["3c"].status == "pass" and checks["3a"].status == "pass"


def test_match_eigenvalues():
  ref = np.array([0.0, -10.0, 5.0])
  cand = np.array([5.05, -30.0, 0.001, -9.9])
  matched, errs = validate._match_eigenvalues(ref, cand, floor=5.0)
  np.testing.assert_allclose(matched.real, [0.001, -9.9, 5.05])
  np.testing.assert_allclose(errs, [0.001 / 5.0, 0.01, 0.01])


# --- helpers ---------------------------------------------------------------------------

def test_compare_episodes_aligns_different_steps():
  robot = RobotModel()
  case = validate.trajectory_cases()[0]
  ctrl = case.make_controller(robot.params)
  sc = case.scenario.with_changes(duration=0.5)
  em = sim.run(robot, ctrl, sc)
  fine = sim.run(robot, ctrl, sc, plant=plants.AnalyticPlant(robot.params, robot.timestep / 2))
  res = validate.compare_episodes(case, em, fine)
  assert res.x_mujoco.shape == res.x_analytic.shape == (em.x.shape[0], 6)
  np.testing.assert_allclose(res.t, em.t)
  with pytest.raises(ValueError, match="multiple"):
    coarse = sim.run(robot, ctrl, sc, plant=plants.AnalyticPlant(robot.params, 0.1 / 3 / 10))
    validate.compare_episodes(case, em, coarse)
