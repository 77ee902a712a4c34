"""`twsbr validate`, its registry of checks, the MuJoCo probes and the twin.

The validation itself runs once through the CLI (what CI sees) and every
entry of :data:`twsbr_mj.fidelity.checks.REGISTRY` must pass there within the
tolerances it declares: the test is parametrised over the registry, so a new
entry is tested without another list to update. Perturbing one model only
must make the validation fail and name the failing lines. The pieces it
relies on are checked against independent references: the twin against the
analytic model for every integrator, the continuous-time Jacobian recovered
from mjd_transitionFD against finite differences of mj_forward's
accelerations, and the turning case against a model without the
non-holonomic terms, which it must reject.
"""

import contextlib
import io
import json
import math
import types

import mujoco
import numpy as np
import pytest

from twsbr_mj import cli
from twsbr_mj.controllers.base import ControlInfo
from twsbr_mj.controllers.diffdrive import DifferentialDrive
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.core.errors import InputError
from twsbr_mj.fidelity import checks, probes, trajectories, twin, validate
from twsbr_mj.robot import analytic, analytic_rhs, mjmodel
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import plants
from twsbr_mj.sim import runner as sim

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
REGISTRY_IDS = [g.id for g in checks.REGISTRY]
TRAJECTORY_TOL = checks.entry("4").tolerances


def _run_cli(capsys, *argv):
  try:
    code = cli.main(["validate", *argv])
  except SystemExit as e:  # an option rejected while parsing
    code = e.code
  out, err = capsys.readouterr()
  return code, out, err


def _rows(report: dict) -> list[checks.Check]:
  return [checks.Check(**c) for c in report["checks"]]


# --- the whole validation, as CI runs it -----------------------------------------


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
  """(exit code, JSON report) of `twsbr validate --json` at the defaults, run once."""
  out = tmp_path_factory.mktemp("validate")
  stdout = io.StringIO()
  with contextlib.redirect_stdout(stdout):
    code = cli.main(["validate", "--json", "--out", str(out)])
  return code, json.loads(stdout.getvalue())


def test_validate_passes_at_the_defaults(default_run):
  code, report = default_run
  assert code == 0 and report["passed"] and report["failures"] == []
  # every registry entry ran, its rows together and in registry order
  lines = [c.line for c in _rows(report)]
  assert [x for i, x in enumerate(lines) if i == 0 or lines[i - 1] != x] == REGISTRY_IDS
  assert len({c["id"] for c in report["checks"]}) == len(report["checks"])
  # the settings validated are the defaults
  d = SimOptions()
  s = report["settings"]
  assert (s["integrator"], s["timestep"], s["contact_timeconst"]) == (
    d.integrator,
    d.timestep,
    d.contact_timeconst,
  )
  # one overlay plot per trajectory case that ran, as real PNG files
  ran = [c for c in trajectories.trajectory_cases() if c.make_controller is not None]
  assert len(report["plots"]) == len(ran) >= 3
  for path in report["plots"]:
    with open(path, "rb") as f:
      assert f.read(8) == PNG_MAGIC


@pytest.mark.parametrize("line", REGISTRY_IDS)
def test_every_registered_line_passes_within_its_declared_tolerances(default_run, line):
  _, report = default_run
  group = checks.entry(line)
  rows = [c for c in _rows(report) if c.line == line]
  assert rows, f"line {line} gave no row"
  for c in rows:
    assert c.status in {"pass", "info", "n/a"}, c
    if c.status == "pass":
      assert c.value is not None and math.isfinite(c.value) and c.value <= c.tolerance, c
    else:
      assert c.tolerance is None, c  # information rows are bounded by nothing
  # the bounds the rows apply are exactly the ones the entry declares
  assert {c.tolerance for c in rows if c.status == "pass"} == set(group.tolerances.values())


def test_a_new_registry_entry_is_run_reported_and_can_fail(monkeypatch):
  def extra(ctx, tol):
    return [checks.within("98a", "always too large", 2.0, tol["bound"], "rel", "on purpose")]

  entry = checks.CheckGroup("98", "extra line", extra, {"bound": 1.0}, "a test entry")
  monkeypatch.setattr(checks, "REGISTRY", checks.REGISTRY + (entry,))
  report = validate.validate(out=None, lines=["1", "98"])
  assert [c.id for c in report.failures] == ["98a"] and report.exit_code == 1
  table = validate.format_report(report)
  assert "extra line: always too large" in table
  assert table.splitlines()[-1] == "FAIL: 1 of 4 checks failed: 98a (always too large)"


def test_table_output_names_every_line(tmp_path, capsys):
  code, out, _ = _run_cli(capsys, "--lines", "1,2", "--out", str(tmp_path))
  assert code == 0
  body = out.splitlines()
  assert body[1].split() == ["line", "check", "measured", "tolerance", "unit", "result", "detail"]
  rows = {line.split()[0]: line for line in body[3:-1]}
  # at the default RK4, line 2 adds the twin's RK4 step (2b) to its implicitfast one (2a)
  assert list(rows) == ["1a", "1b", "1c", "2a", "2b", "2c"]
  # each row is prefixed by its registry entry's title
  assert "mass properties: bodies" in rows["1a"] and "contact-free twin: twin mass" in rows["2c"]
  assert "(rk4, dt 0.002 s)" in rows["2b"]
  assert body[-1].startswith("PASS: all 6 checks")


# --- one model perturbed: exit 1, the failing lines named --------------------------


def test_perturbed_analytic_mass_fails_and_names_the_lines(tmp_path, capsys):
  M = RobotParams().M * 1.01
  code, out, _ = _run_cli(capsys, "--analytic-set", f"M={M!r}", "--lines", "1,2,3", "--out", str(tmp_path))
  assert code == 1
  verdict = out.strip().splitlines()[-1]
  assert verdict.startswith("FAIL")
  for line in ("1a", "1c", "2a", "2b"):  # bodies, D(q), twin map and twin mass matrix
    assert line in verdict, line
  assert "1b" not in verdict  # the motor constants were not touched


def test_perturbed_analytic_motor_fails(capsys, tmp_path):
  code, out, _ = _run_cli(
    capsys, "--json", "--analytic-set", "K_t=0.32", "--lines", "1,2", "--out", str(tmp_path)
  )
  report = json.loads(out)
  assert code == 1 and not report["passed"]
  assert "1b" in report["failures"] and "2a" in report["failures"]
  assert "1a" not in report["failures"]


def test_perturbed_mujoco_side_fails():
  # the other way round: the MuJoCo model from different parameters
  report = validate.validate(
    params=RobotParams(m=0.0303), analytic_params=RobotParams(), out=None, lines=["1"]
  )
  assert report.exit_code == 1
  assert {c.id for c in report.failures} == {"1a", "1c"}


def test_turning_case_rejects_a_model_without_nonholonomic_terms(monkeypatch):
  # Yamamoto's equations drop -M L R sin(psi) phi'^2 (theta row) and
  # M L R sin(psi) theta' phi' (phi row); case (c) must see the difference
  case = trajectories.case_by_key("4c")
  robot = RobotModel()
  good = checks.trajectory_checks(trajectories.run_case(case, robot, robot.params), TRAJECTORY_TOL)
  assert all(c.status == "pass" for c in good), [(c.id, c.value) for c in good]
  full_bias = analytic.bias

  def yamamoto_bias(p, q, dq):
    h = full_bias(p, q, dq)
    s = np.sin(q[1])
    h[0] += p.M * p.L * p.R * s * dq[2] ** 2
    h[2] -= p.M * p.L * p.R * s * dq[0] * dq[2]
    return h

  monkeypatch.setattr(analytic, "bias", yamamoto_bias)
  # the plant integrates the model's reference form (which calls analytic.bias),
  # not its constant-folded copy (robot.analytic_rhs, equal to it to rounding)
  monkeypatch.setattr(
    analytic_rhs, "extended_rhs", lambda p: lambda z, u, q=None: analytic.dynamics_with_position(p, z, u, q)
  )
  bad = checks.trajectory_checks(trajectories.run_case(case, robot, robot.params), TRAJECTORY_TOL)
  failed = {c.id for c in bad if c.status == "fail"}
  assert "4c.psi" in failed


def test_unavailable_mpc_is_reported_not_failed_and_cases_run_once(monkeypatch):
  monkeypatch.setattr(trajectories, "_mpc_factory", lambda: (None, "not built yet"))
  runs = []
  real_run_case = checks.run_case
  monkeypatch.setattr(
    checks, "run_case", lambda case, *a, **k: runs.append(case.key) or real_run_case(case, *a, **k)
  )
  report = validate.validate(out=None, lines=["4", "6"], cases=["4a", "4b.mpc"])
  mpc = [c for c in report.checks if c.id == "4b.mpc"]
  assert len(mpc) == 1 and mpc[0].status == "n/a" and "not built yet" in mpc[0].detail
  assert report.exit_code == 0
  assert any(c.id == "6a" and "4b.mpc n/a" in c.detail for c in report.checks)
  assert runs == ["4a"]  # lines 4 and 6 share one run of the case


def test_a_run_that_falls_fails():
  # a controller that does nothing: both models fall; a fall is never a pass
  class Idle:
    Ts = trajectories.CONTROL_PERIOD
    preview = 0
    name = "idle"

    def reset(self):
      pass

    def __call__(self, t, x, ref):
      return np.zeros(2), ControlInfo()

  case = trajectories.Case("4x", "falls", trajectories.case_by_key("4a").scenario, lambda p: Idle())
  robot = RobotModel()
  rows = checks.trajectory_checks(trajectories.run_case(case, robot, robot.params), TRAJECTORY_TOL)
  assert all(c.status == "fail" for c in rows)
  assert "fell" in rows[0].detail


# --- bad input -------------------------------------------------------------------


@pytest.mark.parametrize(
  "argv, needle",
  [
    (["--analytic-set", "M"], "NAME=VALUE"),
    (["--analytic-set", "M=heavy"], "not a number"),
    (["--analytic-set", "Q=1"], "unknown field 'Q'"),
    (["--lines", "1,9"], "--lines"),
  ],
)
def test_bad_arguments_exit_2(capsys, argv, needle, tmp_path):
  code, _, err = _run_cli(capsys, *argv, "--out", str(tmp_path))
  assert code == 2 and needle in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("below", ["", "plots"])
def test_out_that_cannot_be_a_folder_fails_before_any_work(tmp_path, capsys, monkeypatch, below):
  # once it ran every check and then died on mkdir: "[Errno 17] File exists"
  existing = tmp_path / "notes.txt"
  existing.write_text("keep me\n")
  target = existing / below if below else existing

  def no_work(*args, **kwargs):
    raise AssertionError("the validation started")

  monkeypatch.setattr(mjmodel, "RobotModel", no_work)  # what building the robot needs first
  monkeypatch.setattr(validate, "validate", no_work)
  code, out, err = _run_cli(capsys, "--lines", "1", "--out", str(target))
  assert code == 2 and out == ""
  assert len(err.strip().splitlines()) == 1
  assert "--out" in err and repr(str(target)) in err and "not a folder" in err
  assert existing.read_text() == "keep me\n"


@pytest.mark.parametrize(
  "kwargs, needle",
  [
    ({"lines": ["98"]}, "lines must be one of 1, "),
    ({"cases": ["4z"]}, "cases must be one of 4a, "),
    ({"out": "notes.txt"}, "out 'notes.txt' exists and is not a folder"),
  ],
)
def test_library_input_errors_name_the_argument(kwargs, needle, monkeypatch, tmp_path):
  (tmp_path / "notes.txt").write_text("keep me\n")
  monkeypatch.chdir(tmp_path)
  monkeypatch.setattr(checks.Context, "runs", lambda self: pytest.fail("work started"))
  with pytest.raises(InputError, match=needle):
    validate.validate(**{"lines": ["4"], **kwargs})


# --- the differential-drive decorator ---------------------------------------------


def test_differential_drive_adds_a_held_opposite_sine():
  class Constant:
    Ts = 0.1
    preview = 3
    resets = 0

    def reset(self):
      self.resets += 1

    def __call__(self, t, x, ref):
      return np.array([1.0, 2.0]), ControlInfo(iterations=7)

  inner = Constant()
  dd = DifferentialDrive(inner, amplitude=5.0, frequency=2.0)
  u, info = dd(0.3, np.zeros(6), np.zeros((4, 3)))
  a = 5.0 * math.sin(0.6)
  np.testing.assert_allclose(u, [1.0 - a, 2.0 + a], rtol=1e-15)
  assert info.iterations == 7 and (dd.Ts, dd.preview) == (0.1, 3)
  dd.reset()
  assert inner.resets == 1


def test_differential_drive_checks_its_arguments():
  with pytest.raises(ValueError, match="amplitude"):
    DifferentialDrive(LQRController(), amplitude=float("nan"), frequency=1.0)
  with pytest.raises(ValueError, match="frequency"):
    DifferentialDrive(LQRController(), amplitude=1.0, frequency="fast")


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
    np.testing.assert_allclose(twin.mass_matrix(tw, psi), D, rtol=1e-12, atol=1e-15 * np.abs(D).max())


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


# --- the probes of the contact model ---------------------------------------------


def test_recovered_jacobian_equals_forward_differences_of_qacc():
  # independent reference: centered differences of mj_forward's qacc
  robot = RobotModel()
  J = probes.contact_jacobian(robot)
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
  assert m.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER  # the robot's model untouched


def test_state_maps_invert_each_other():
  robot = RobotModel()
  E, P = probes.state_maps(robot)
  np.testing.assert_allclose(P @ E, np.eye(6), atol=1e-8)


def test_period_map_equals_centered_differences_of_n_steps():
  # implicitfast, where the period map is MuJoCo's one-step derivative to the
  # n-th power; at RK4 (the default) it is the centered differences themselves
  robot = RobotModel(options=SimOptions(timestep=0.0005, integrator="implicitfast", contact_timeconst=0.001))
  AN, BN, how = probes.period_map(robot, 20)
  A_fd, B_fd = probes.n_step_fd(robot, 20)
  assert "mjd_transitionFD" in how
  assert "centered differences" in probes.period_map(RobotModel(), 2)[2]
  assert np.max(np.abs(AN - A_fd)) <= 1e-6 * np.max(np.abs(AN))
  assert np.max(np.abs(BN - B_fd)) <= 1e-6 * np.max(np.abs(BN))
  # and the reduced one-period map is what line 3 passes on
  rows = {c.id: c for c in checks.entry("3")(checks.Context.build())}
  assert rows["3c"].status == "pass" and rows["3a"].status == "pass"


def test_constrained_mass_matrix_at_rest_is_D():
  # at upright the projection needs no pose: D(0) from the analytic model
  robot = RobotModel()
  Mq, T = probes.constrained_mass_matrix(robot, robot.make_data(), 0.0, 0.0)
  D = analytic.mass_matrix(robot.params, 0.0)
  np.testing.assert_allclose(T.T @ Mq @ T, D, rtol=1e-12, atol=1e-15 * np.abs(D).max())


def test_match_eigenvalues():
  ref = np.array([0.0, -10.0, 5.0])
  cand = np.array([5.05, -30.0, 0.001, -9.9])
  matched, errs = checks.match_eigenvalues(ref, cand, floor=5.0)
  np.testing.assert_allclose(matched.real, [0.001, -9.9, 5.05])
  np.testing.assert_allclose(errs, [0.001 / 5.0, 0.01, 0.01])


# --- comparing runs --------------------------------------------------------------


def test_compare_episodes_aligns_different_steps():
  robot = RobotModel()
  case = trajectories.case_by_key("4a")
  ctrl = case.make_controller(robot.params)
  sc = case.scenario.with_changes(duration=0.5)
  em = sim.run(robot, ctrl, sc)
  fine = sim.run(robot, ctrl, sc, plant=plants.AnalyticPlant(robot.params, robot.timestep / 2))
  res = trajectories.compare_episodes(case, em, fine)
  assert res.x_mujoco.shape == res.x_analytic.shape == (em.x.shape[0], 6)
  np.testing.assert_allclose(res.t, em.t)
  with pytest.raises(ValueError, match="multiple"):
    coarse = sim.run(robot, ctrl, sc, plant=plants.AnalyticPlant(robot.params, 0.1 / 3 / 10))
    trajectories.compare_episodes(case, em, coarse)


def test_max_difference_reads_theta_psi_phi_only():
  # stand-ins with the one field it reads: the states x (n, 6)
  rng = np.random.default_rng(3)
  a = types.SimpleNamespace(x=rng.normal(size=(40, 6)))
  assert trajectories.max_difference(a, a) == 0.0
  x = a.x.copy()
  x[5, 4] += 0.25  # phi: an output
  x[7, 2] += 9.0  # theta': not one
  x[9, 1] -= 0.125  # psi: an output, smaller
  assert trajectories.max_difference(types.SimpleNamespace(x=x), a) == pytest.approx(0.25)
  assert trajectories.max_difference(types.SimpleNamespace(x=a.x[:-1]), a) == math.inf
