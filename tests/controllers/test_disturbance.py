"""The input-disturbance observer (offset-free option) of the MPC and the tube MPC.

References independent of the observer code: the closed form of its error
(a geometric sequence in the pole), the velocity form's own implicit
estimate (the same controller at pole 0 when the disturbance enters through
Bd), the steady state of a loop with a constant input disturbance, and the
controllers' calls on a linear plant against the closed-loop matrix of
:mod:`twsbr_mj.controllers.linear_law`.
"""

import itertools
import subprocess
import sys

import numpy as np
import pytest

from twsbr_mj.controllers import catalog, linear_law
from twsbr_mj.controllers.base import DesignError
from twsbr_mj.controllers.delay import zoh
from twsbr_mj.controllers.mpc_settings import MPCSettings
from twsbr_mj.controllers.tube import TubeSettings
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

TS = 0.1
PRESTAB = {"formulation": "prestabilised"}
BOUNDED = {"formulation": "prestabilised", "u_limit": 5.0, "psi_limit": 0.01, "psi_backoff": 0.045}


def corner(signs, spread=0.2):
  base = RobotParams()
  names = ("M", "H", "R_m", "K_t", "R", "m")
  return base.replace(**{n: getattr(base, n) * (1 + s * spread) for n, s in zip(names, signs)})


def step_ref(ctrl, theta=0.5, phi=0.2):
  ref = np.zeros((ctrl.preview + 1, 3))
  ref[:, 0], ref[:, 2] = theta, phi
  return ref


def estimate(ctrl):
  """The controller's input-disturbance estimate d_hat (2,) [V]."""
  return ctrl.state.d_hat if hasattr(ctrl, "state") else ctrl.d_hat


def run_disturbed(ctrl, d_of_k, *, periods, ref, x0=None):
  """The controller on its own nominal model x+ = Ad x + Bd (u + d(k)) (u within
  the supply, as the motors get it); returns the inputs, states and estimates."""
  Ad, Bd = ctrl.Ad, ctrl.Bd
  x = np.zeros(6) if x0 is None else np.array(x0, dtype=float)
  us, xs, ds = [], [], []
  ctrl.reset()
  for k in range(periods):
    u, _ = ctrl(k * TS, x, ref)
    ds.append(np.array(estimate(ctrl)))
    us.append(np.array(u))
    x = Ad @ x + Bd @ (np.clip(u, -8.0, 8.0) + d_of_k(k))
    xs.append(x.copy())
  return np.array(us), np.array(xs), np.array(ds)


@pytest.mark.parametrize("pole", [0.0, 0.5, 0.9])
@pytest.mark.parametrize("options", [{}, PRESTAB, BOUNDED])
def test_the_estimate_of_a_constant_input_disturbance_closes_by_the_pole_each_period(pole, options):
  ctrl = catalog.build("mpc", RobotParams(), {**options, "disturbance": "observer", "observer_pole": pole})
  d = np.array([0.3, -0.2])
  _, _, ds = run_disturbed(ctrl, lambda k: d, periods=25, ref=step_ref(ctrl))
  # the first call has no x(k-1): d_hat = 0; then d_hat(k) = (1 - pole^k) d
  expect = np.array([(1 - pole**k) * d for k in range(25)])
  np.testing.assert_allclose(ds, expect, rtol=0, atol=1e-9)


@pytest.mark.parametrize("options", [{}, PRESTAB, BOUNDED])
def test_at_pole_zero_with_a_matched_disturbance_the_observer_is_the_velocity_forms_own(options):
  # the velocity form's x(k) - x(k-1) holds the disturbance the last step showed; at
  # pole 0 the observer's d_hat is that step's, and its equivalent x(k-1) is x(k-1)
  params = RobotParams()
  implicit = catalog.build("mpc", params, options)
  observed = catalog.build("mpc", params, {**options, "disturbance": "observer", "observer_pole": 0.0})
  d = lambda k: np.array([0.4 * np.sin(k / 5), 0.1 * np.cos(k / 3)])  # noqa: E731
  u_i, x_i, _ = run_disturbed(implicit, d, periods=60, ref=step_ref(implicit))
  u_o, x_o, _ = run_disturbed(observed, d, periods=60, ref=step_ref(observed))
  np.testing.assert_allclose(u_o, u_i, rtol=0, atol=1e-8)
  # and at a slow pole it is another controller (the test can fail)
  slow = catalog.build("mpc", params, {**options, "disturbance": "observer", "observer_pole": 0.9})
  u_s, _, _ = run_disturbed(slow, d, periods=60, ref=step_ref(slow))
  assert np.abs(u_s - u_i).max() > 1e-3


@pytest.mark.parametrize("kind, options", [("mpc", {}), ("mpc", PRESTAB), ("tube", {})])
def test_with_a_constant_input_disturbance_the_observer_is_offset_free_and_none_is_not(kind, options):
  params = RobotParams()
  d = np.array([0.5, 0.5])  # e.g. a supply offset on both motors [V]
  ends = {}
  for model in ("observer", "none"):
    ctrl = catalog.build(kind, params, {**options, "disturbance": model})
    ref = step_ref(ctrl)
    _, xs, ds = run_disturbed(ctrl, lambda k: d, periods=800, ref=ref)
    C = analytic.output_matrix()
    ends[model] = np.abs(C @ xs[-1] - ref[0]).max()
    if model == "observer":
      np.testing.assert_allclose(ds[-1], d, rtol=0, atol=1e-6)
  assert ends["observer"] < 1e-6
  assert ends["none"] > 1e-3


@pytest.mark.parametrize("options", [{}, PRESTAB, BOUNDED])
def test_on_the_exact_nominal_model_every_disturbance_model_is_the_same_controller(options):
  # no disturbance: the one-step residual is 0, the x(k-1) given is the measured one
  params = RobotParams()
  runs = {}
  for model in ("implicit", "observer", "none"):
    ctrl = catalog.build("mpc", params, {**options, "disturbance": model})
    runs[model], _, _ = run_disturbed(ctrl, lambda k: np.zeros(2), periods=60, ref=step_ref(ctrl))
  np.testing.assert_allclose(runs["observer"], runs["implicit"], rtol=0, atol=1e-9)
  np.testing.assert_allclose(runs["none"], runs["implicit"], rtol=0, atol=1e-9)


def closed_loop_vs_calls(ctrl, params, memory, x0, periods=40):
  """The controller's calls on robot ``params``' ZOH model against the closed-loop
  matrix, from the second call on (the first has no x(k-1)), the loop's xi taken
  from ``memory(ctrl)``: the largest state difference, relative."""
  M = linear_law.closed_loop(ctrl, params)
  A, B, _ = analytic.linearize(params)
  Phi, Gam = zoh(A, B, TS)
  ctrl.reset()
  ref = np.zeros((ctrl.preview + 1, 3))
  u, _ = ctrl(0.0, x0, ref)
  x = Phi @ x0 + Gam @ u
  s = np.concatenate([x, np.zeros(2), memory(ctrl)])
  assert s.shape == (M.shape[0],)
  worst = 0.0
  for _ in range(periods):
    u, _ = ctrl(0.0, x, ref)
    x = Phi @ x + Gam @ u
    s = M @ s
    worst = max(worst, float(np.abs(s[:6] - x).max() / max(1e-3, np.abs(x).max())))
  return worst


def mpc_memory(ctrl):
  st = ctrl.state
  parts = [st.x_prev, st.u_prev] + ([st.d_hat] if ctrl.config.disturbance == "observer" else [])
  return np.concatenate(parts)


def tube_memory(ctrl):
  st = ctrl.planner.state
  return np.concatenate([ctrl.z, st.x_prev, st.u_prev, ctrl.x_prev, ctrl.u_prev, ctrl.d_hat])


@pytest.mark.parametrize("model", ["observer", "none"])
@pytest.mark.parametrize("signs", [(1, -1, 1, -1, 1, -1), (1, 1, 1, 1, 1, 1)])
def test_the_mpcs_linear_law_with_an_explicit_disturbance_model_is_its_calls(model, signs):
  ctrl = catalog.build("mpc", RobotParams(), {**PRESTAB, "disturbance": model})
  x0 = np.array([0.0, 0.004, 0.0, 0.0, 0.0, 0.0])
  assert closed_loop_vs_calls(ctrl, corner(signs), mpc_memory, x0) < 1e-9


@pytest.mark.parametrize("signs", [None, (1, -1, 1, -1, 1, -1)])
def test_the_tubes_linear_law_with_its_observer_is_its_calls(signs):
  nominal = RobotParams()
  robot = nominal if signs is None else corner(signs)
  ctrl = catalog.build("tube", nominal, {"disturbance": "observer"})
  x0 = np.array([0.0, 0.002, 0.0, 0.0, 0.0, 0.0])  # small: no bound becomes active
  assert closed_loop_vs_calls(ctrl, robot, tube_memory, x0) < 1e-9


def test_the_observer_removes_the_implicit_estimates_instability_on_the_box():
  # the velocity form's implicit six-state estimate makes the prestabilised MPC linearly
  # unstable on half the box's corners; the observer's loop is the nominal law's
  nominal = RobotParams()
  implicit = catalog.build("mpc", nominal, BOUNDED)
  observed = catalog.build("mpc", nominal, {**BOUNDED, "disturbance": "observer"})
  none = catalog.build("mpc", nominal, {**BOUNDED, "disturbance": "none"})
  worst = {"implicit": 0.0, "observer": 0.0, "none": 0.0}
  for signs in itertools.product((-1, 1), repeat=6):
    p = corner(signs)
    for name, c in (("implicit", implicit), ("observer", observed), ("none", none)):
      worst[name] = max(worst[name], linear_law.spectral_radius(c, p))
  # 3.33 -> 1.47 (none: 1.52); the rest is the nominal-model law's own
  assert worst["implicit"] > 3.0
  assert worst["observer"] < 1.6
  assert worst["none"] < 1.6
  assert linear_law.spectral_radius(observed, nominal) == pytest.approx(0.9, abs=1e-6)


def test_the_tube_with_its_observer_stays_stable_on_all_64_corners_at_its_pole():
  tube = catalog.build("tube", RobotParams(), {"disturbance": "observer"})
  assert tube.config.observer_pole == 0.95
  rhos = [linear_law.spectral_radius(tube, corner(s)) for s in itertools.product((-1, 1), repeat=6)]
  assert max(rhos) < 1
  # the MPC's faster 0.9 loses one corner: why the tube has its own default
  fast = catalog.build("tube", RobotParams(), {"disturbance": "observer", "observer_pole": 0.9})
  assert linear_law.spectral_radius(fast, corner((1, 1, 1, -1, -1, -1))) > 1


@pytest.mark.parametrize(
  "make, field",
  [
    (lambda: MPCSettings(disturbance="kalman"), "disturbance"),
    (lambda: MPCSettings(disturbance="observer", observer_pole=1.0), "observer_pole"),
    (lambda: MPCSettings(observer_pole=-0.1), "observer_pole"),
  ],
)
def test_bad_mpc_disturbance_settings_name_the_field(make, field):
  with pytest.raises(InputError, match=field):
    make()


@pytest.mark.parametrize(
  "options, field",
  [({"disturbance": "implicit"}, "disturbance"), ({"observer_pole": 2.0}, "observer_pole")],
)
def test_bad_tube_disturbance_settings_name_the_field(options, field):
  with pytest.raises(DesignError, match=field):
    TubeSettings(**options)


def test_the_tubes_planner_takes_the_disturbance_only_in_its_own_none_mode():
  ctrl = catalog.build("mpc", RobotParams(), PRESTAB)
  with pytest.raises(InputError, match="disturbance = 'none'"):
    ctrl(0.0, np.zeros(6), np.zeros((ctrl.preview + 1, 3)), disturbance=np.zeros(2))


def twsbr(*args):
  return subprocess.run([sys.executable, "-m", "twsbr_mj.cli", *args], capture_output=True, text=True)


@pytest.mark.parametrize(
  "args, needle",
  [
    (["--controller", "mpc", "--disturbance", "kalman"], "--disturbance"),
    (["--controller", "mpc", "--observer-pole", "1"], "--observer-pole"),
    (["--controller", "tube", "--disturbance", "implicit"], "disturbance"),
    (["--controller", "lqr", "--disturbance", "observer"], "--disturbance"),
  ],
)
def test_bad_disturbance_options_are_one_line_and_exit_2(args, needle):
  r = twsbr("run", "--scenario", "tilt", *args)
  assert r.returncode == 2, r.stderr
  assert needle in r.stderr
  assert len(r.stderr.strip().splitlines()) == 1, r.stderr
  assert "Traceback" not in r.stderr
