"""``twsbr validate``: the analytic model against MuJoCo, with stated tolerances.

Seven groups of checks, each a numbered line of the printed table (README
"Fidelity" explains every tolerance):

1. mass properties: the compiled MuJoCo bodies, the motor constants and the
   mass matrix projected on the rolling constraint equal the analytic model's;
2. the contact-free twin (:mod:`twsbr_mj.twin`): one-step A, B from
   ``mjd_transitionFD`` equal the analytic model stepped by the same
   integrator, and its mass matrix equals D(q) at several pitch angles;
3. the contact model linearised at upright: continuous-time eigenvalues of
   the sagittal and yaw modes, and the map over one control period reduced to
   the six analytic states, against the analytic linear model;
4. closed-loop trajectories, MuJoCo against the analytic model integrated
   accurately (DOP853, rtol 1e-10) under the same controller and held
   voltages: (a) tilt recovery with LQR, (b) the paper's pulse scenario with
   LQR and with MPC, (c) driving while turning, where the non-holonomic terms
   matter;
5. the motor backends (affine, callback, native dcmotor) give the same
   trajectories;
6. the fidelity target of the simulation settings on (a) and (b);
7. overlay plots (PNG) of each trajectory case.

:func:`validate` returns a :class:`Report`; the exit code is 0 when every
check passes and 1 otherwise, naming the failing lines. ``analytic_params``
(CLI: the hidden ``--analytic-set NAME=VALUE``) builds the analytic side from
different parameters than the MuJoCo side, to prove that the checks fail when
the two models differ.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
import time
from pathlib import Path
from typing import Callable, Iterable

import mujoco
import numpy as np
from scipy import optimize

from twsbr_mj import analytic, scenarios, sim, twin
from twsbr_mj.jsonio import dumps
from twsbr_mj.controllers.base import DEFAULT_TS
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.mjmodel import MOTORS, WHEEL_JOINTS, Integrator, RobotModel, SimOptions
from twsbr_mj.motor import DCMotor, MotorBackend
from twsbr_mj.params import RobotParams
from twsbr_mj.plants import AnalyticPlant

# --- tolerances (README "Fidelity" gives the reasons) -------------------------
TOL_EXACT = 1e-12      # relative: the same numbers, up to rounding
TOL_TWIN = 1e-9        # relative: one-step maps by finite differences (eps 1e-6)
TOL_LINEAR = 0.01      # relative: the soft contact against the rolling constraint
TOL_PSI = 5e-4         # rad: the fidelity target on the pitch
TOL_PEAK = 0.01        # fraction of a signal's peak: the target on theta and phi
TOL_ABSENT = 1e-6      # rad: error allowed on a signal that stays at zero
ABSENT_PEAK = 1e-3     # rad: below this peak a signal counts as absent
TOL_BACKEND = 1e-9     # rad: backends with the same law and integration

FD_EPS = 1e-6
PITCH_ANGLES = (-1.0, -0.4, 0.0, 0.3, 0.9)      # rad, for D(q)
YAW_ANGLES = (0.0, 0.7, -2.5)                   # rad, for the projected mass matrix
CONTROL_PERIOD = DEFAULT_TS                     # s, the paper's Ts
TURN_AMPLITUDE = 5.0                            # V on each wheel, opposite signs
TURN_FREQUENCY = 2.0                            # rad/s

LINES = {
    "1": "mass properties", "2": "contact-free twin", "3": "linearisation at upright",
    "4": "trajectories", "5": "motor backends", "6": "fidelity target", "7": "overlay plots",
}

PASS, FAIL, INFO, NA = "pass", "fail", "info", "n/a"


@dataclasses.dataclass
class Check:
  """One row of the table.

  Attributes:
    id: line number and letter, e.g. "4a.psi".
    name: what is measured.
    value: the measured figure (None if not measured).
    tolerance: the bound it must not exceed (None for information rows).
    unit: unit of value and tolerance ("rel" for a relative error).
    status: "pass", "fail", "info" or "n/a".
    detail: free text (where the worst case is, why n/a).
  """

  id: str
  name: str
  value: float | None
  tolerance: float | None
  unit: str
  status: str
  detail: str = ""

  @property
  def line(self) -> str:
    return self.id.split(".")[0].rstrip("abcdefghijklmnopqrstuvwxyz")


def _check(id_: str, name: str, value: float, tolerance: float, unit: str,
           detail: str = "") -> Check:
  ok = bool(np.isfinite(value)) and value <= tolerance
  return Check(id_, name, float(value), float(tolerance), unit, PASS if ok else FAIL, detail)


@dataclasses.dataclass
class Report:
  checks: list[Check]
  settings: dict
  plots: list[str]
  elapsed: float

  @property
  def failures(self) -> list[Check]:
    return [c for c in self.checks if c.status == FAIL]

  @property
  def passed(self) -> bool:
    return not self.failures

  @property
  def exit_code(self) -> int:
    return 0 if self.passed else 1

  def as_dict(self) -> dict:
    return {"passed": self.passed, "settings": self.settings, "elapsed_s": self.elapsed,
            "plots": self.plots, "checks": [dataclasses.asdict(c) for c in self.checks],
            "failures": [c.id for c in self.failures]}


def _rel(a, b) -> float:
  """max |a - b| / |b| elementwise; where b = 0 the absolute difference."""
  a = np.asarray(a, dtype=float)
  b = np.asarray(b, dtype=float)
  scale = np.where(b == 0.0, 1.0, np.abs(b))
  return float(np.max(np.abs(a - b) / scale))


def _rel_max(a, b) -> float:
  """max |a - b| / max |b|: an error relative to the matrix's largest entry."""
  a = np.asarray(a, dtype=float)
  b = np.asarray(b, dtype=float)
  return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# --- line 1: mass properties ---------------------------------------------------

def check_mass_properties(robot: RobotModel, ap: RobotParams) -> list[Check]:
  """Compiled bodies, motor constants and the constrained mass matrix."""
  m = robot.model
  body = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
  ch = body("chassis")
  pairs = [  # (what, compiled, analytic)
      ("chassis mass", m.body_mass[ch], ap.M),
      ("chassis COM", m.body_ipos[ch], [0.0, 0.0, ap.L]),
      ("chassis inertia", m.body_inertia[ch], [ap.J_roll, ap.J_psi, ap.J_phi]),
      ("chassis inertia axes", m.body_iquat[ch], [1.0, 0.0, 0.0, 0.0]),
      ("gravity", m.opt.gravity, [0.0, 0.0, -ap.g]),
  ]
  for side, sign in (("l", 1.0), ("r", -1.0)):
    w = body(f"wheel_{side}")
    geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"wheel_{side}_collision")
    pairs += [
        (f"wheel_{side} mass", m.body_mass[w], ap.m),
        (f"wheel_{side} COM", m.body_ipos[w], [0.0, 0.0, 0.0]),
        (f"wheel_{side} inertia", m.body_inertia[w], [ap.J_wd, ap.J_w, ap.J_wd]),
        (f"wheel_{side} position", m.body_pos[w], [0.0, sign * ap.W / 2, 0.0]),
        (f"wheel_{side} radius", m.geom_size[geom, 0], ap.R),
    ]
  worst, where = _worst(pairs)
  out = [_check("1a", "bodies: masses, COMs, inertias, geometry", worst, TOL_EXACT, "rel", where)]

  motor = DCMotor.from_params(ap)
  motor_pairs = []
  for jname in WHEEL_JOINTS:
    dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, jname)]
    motor_pairs += [(f"{jname} armature n^2 J_m", m.dof_armature[dof], motor.armature),
                    (f"{jname} damping f_m", m.dof_damping[dof], motor.f_m)]
  for aname in MOTORS:
    a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, aname)
    motor_pairs.append((f"{aname} supply limit", m.actuator_ctrlrange[a],
                        [-ap.v_supply, ap.v_supply]))
    if m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE or \
        m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_USER:
      motor_pairs += [(f"{aname} gain alpha", m.actuator_gainprm[a, 0] * m.actuator_gear[a, 0],
                       motor.gain),
                      (f"{aname} back-EMF", -m.actuator_biasprm[a, 2], motor.back_emf_damping)]
  worst, where = _worst(motor_pairs)
  out.append(_check("1b", "motor: armature, damping, gain, back-EMF, limit", worst, TOL_EXACT,
                    "rel", where))

  worst, where = 0.0, ""
  d = robot.make_data()
  for phi in YAW_ANGLES:
    for psi in PITCH_ANGLES:
      Mq, T = _constrained_mass_matrix(robot, d, psi, phi)
      e = _rel_max(T.T @ Mq @ T, analytic.mass_matrix(ap, psi))
      if e >= worst:
        worst, where = e, f"psi = {psi:g}, phi = {phi:g}"
  out.append(_check("1c", "mass matrix on the rolling constraint = D(q)", worst, TOL_EXACT,
                    "rel", f"{len(PITCH_ANGLES) * len(YAW_ANGLES)} poses; worst at {where}"))
  return out


def _worst(pairs) -> tuple[float, str]:
  """Largest relative error over (what, compiled, analytic) and a note naming it."""
  errs = [(_rel(a, b), what) for what, a, b in pairs]
  worst, where = max(errs)
  if worst == 0.0:
    return 0.0, f"all {len(pairs)} quantities identical"
  return worst, f"worst: {where} (of {len(pairs)} quantities)"


def _constrained_mass_matrix(robot: RobotModel, d: mujoco.MjData, psi: float, phi: float):
  """MuJoCo's full mass matrix (nv, nv) and T (nv, 3): qvel = T [theta', psi', phi']."""
  m = robot.model
  rates = (2, 3, 5)  # theta', psi', phi' in x
  T = np.zeros((m.nv, 3))
  for j, i in enumerate(rates):
    x = np.array([0.0, psi, 0.0, 0.0, phi, 0.0])
    x[i] = 1.0
    robot.set_state(d, x)  # qvel is linear in the rates
    T[:, j] = d.qvel
  robot.set_state(d, np.array([0.0, psi, 0.0, 0.0, phi, 0.0]))
  Mq = np.zeros((m.nv, m.nv))
  mujoco.mj_fullM(m, d, Mq)
  return Mq, T


# --- line 2: the contact-free twin --------------------------------------------

def check_twin(mp: RobotParams, ap: RobotParams, options: SimOptions) -> list[Check]:
  """One-step maps and mass matrix of the twin built from ``mp`` against ``ap``."""
  out = []
  integrators = [Integrator.IMPLICITFAST.value]
  if options.integrator not in integrators:
    integrators.append(options.integrator)
  for k, integ in enumerate(integrators):
    tw = twin.build_twin(mp, timestep=options.timestep, integrator=integ)
    A, B = twin.transition(tw, eps=FD_EPS)
    Ad, Bd = twin.analytic_step(ap, options.timestep, integ)
    err = max(_rel_max(A, Ad), _rel_max(B, Bd))
    how = "mjd_transitionFD" if integ != Integrator.RK4.value else "centered differences of mj_step"
    out.append(_check(f"2{'ab'[k]}", f"one-step A, B ({integ}, dt {options.timestep:g} s)", err,
                      TOL_TWIN, "rel",
                      f"{how}, eps {FD_EPS:g}; |dA|/|A| {_rel_max(A, Ad):.1e}, "
                      f"|dB|/|B| {_rel_max(B, Bd):.1e}"))
  tw = twin.build_twin(mp, timestep=options.timestep)
  errs = [(_rel_max(twin.mass_matrix(tw, psi), analytic.mass_matrix(ap, psi)), psi)
          for psi in PITCH_ANGLES]
  worst, where = max(errs)
  out.append(_check(f"2{'abc'[len(integrators)]}", "twin mass matrix = D(q)", worst, TOL_EXACT,
                    "rel", f"psi in {list(PITCH_ANGLES)}; worst at psi = {where:g}"))
  return out


# --- line 3: linearisation of the contact model ------------------------------

def _contact_jacobian(robot: RobotModel) -> np.ndarray:
  """Continuous-time Jacobian (2nv, 2nv) of the contact model at upright rest.

  mjd_transitionFD on a copy integrated by explicit Euler (its implicit joint
  damping disabled): then v+ = v + dt a(q, v) and q+ = q + dt v+ exactly, so
  the one-step A gives da/dq and da/dv without any integrator error. The
  constrained dynamics themselves do not depend on the integrator.
  """
  m = copy.copy(robot.model)
  m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
  m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
  A, _ = _transition(robot, m)
  nv, dt = m.nv, m.opt.timestep
  J = np.zeros((2 * nv, 2 * nv))
  J[:nv, nv:] = np.eye(nv)
  J[nv:, :nv] = A[nv:, :nv] / dt
  J[nv:, nv:] = (A[nv:, nv:] - np.eye(nv)) / dt
  return J


def _transition(robot: RobotModel, m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
  """mjd_transitionFD of ``m`` (a copy of robot.model; its solver tolerance is
  set to 0) at upright rest, 0 V. Tangent space: A (2nv+na, 2nv+na), B (2nv+na, nu).
  """
  m.opt.tolerance = 0.0
  rest = robot.make_data()
  robot.set_state(rest, np.zeros(6))
  d = mujoco.MjData(m)
  d.qpos[:] = rest.qpos
  d.qvel[:] = rest.qvel
  d.ctrl[:] = 0.0
  mujoco.mj_forward(m, d)
  n = 2 * m.nv + m.na
  A = np.zeros((n, n))
  B = np.zeros((n, m.nu))
  mujoco.mjd_transitionFD(m, d, FD_EPS, True, A, B, None, None)
  return A, B


def _state_maps(robot: RobotModel, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
  """E (2nv, 6): analytic x -> MuJoCo tangent state; P (6, 2nv): back.

  Centered differences of RobotModel.set_state and RobotModel.states at
  upright rest.
  """
  m = robot.model
  nv = m.nv
  d = robot.make_data()
  E = np.zeros((2 * nv, 6))
  for j in range(6):
    ends = []
    for s in (1.0, -1.0):
      x = np.zeros(6)
      x[j] = s * h
      robot.set_state(d, x)
      ends.append((d.qpos.copy(), d.qvel.copy()))
    (qp, vp), (qm, vm) = ends
    dq = np.zeros(nv)
    mujoco.mj_differentiatePos(m, dq, 2 * h, qm, qp)
    E[:nv, j] = dq
    E[nv:, j] = (vp - vm) / (2 * h)
  robot.set_state(d, np.zeros(6))
  q0, v0 = d.qpos.copy(), d.qvel.copy()
  P = np.zeros((6, 2 * nv))
  for j in range(nv):
    cols = []
    for s in (1.0, -1.0):
      dq = np.zeros(nv)
      dq[j] = s * h
      q = q0.copy()
      mujoco.mj_integratePos(m, q, dq, 1.0)
      cols.append(robot.states(q[None], v0[None])[0])
    P[:, j] = (cols[0] - cols[1]) / (2 * h)
    cols = []
    for s in (1.0, -1.0):
      v = v0.copy()
      v[j] += s * h
      cols.append(robot.states(q0[None], v[None])[0])
    P[:, nv + j] = (cols[0] - cols[1]) / (2 * h)
  return E, P


def _match_eigenvalues(reference: np.ndarray, candidates: np.ndarray, floor: float):
  """Assign each reference eigenvalue its own candidate; relative errors.

  The error of a zero reference eigenvalue is |candidate| / floor (floor: the
  slowest non-zero analytic mode).
  """
  scale = np.maximum(np.abs(reference), floor)
  cost = np.abs(reference[:, None] - candidates[None, :]) / scale[:, None]
  rows, cols = optimize.linear_sum_assignment(cost)
  matched = np.empty(reference.shape, dtype=complex)
  matched[rows] = candidates[cols]
  return matched, cost[rows, cols][np.argsort(rows)]


def check_linearization(robot: RobotModel, ap: RobotParams,
                        Ts: float = CONTROL_PERIOD) -> list[Check]:
  """Eigenvalues and the map over one control period at upright rest."""
  A_an, B_an, _ = analytic.linearize(ap)
  sag, yaw = [0, 1, 2, 3], [4, 5]
  ev_sag = np.linalg.eigvals(A_an[np.ix_(sag, sag)])
  ev_yaw = np.linalg.eigvals(A_an[np.ix_(yaw, yaw)])
  ev_all = np.concatenate([ev_sag, ev_yaw])
  floor = float(np.min(np.abs(ev_all[np.abs(ev_all) > 1e-9])))
  ev_mj = np.linalg.eigvals(_contact_jacobian(robot))
  matched, errs = _match_eigenvalues(ev_all, ev_mj, floor)
  out = []
  for k, (name, idx) in enumerate((("sagittal", slice(0, 4)), ("yaw", slice(4, 6)))):
    i = int(np.argmax(errs[idx]))
    ref, got = ev_all[idx][i], matched[idx][i]
    listing = ", ".join(f"{_fmt_complex(a)}:{_fmt_complex(b)}"
                        for a, b in zip(ev_all[idx], matched[idx]))
    out.append(_check(f"3{'ab'[k]}", f"{name} eigenvalues (continuous time)", errs[idx][i],
                      TOL_LINEAR, "rel",
                      f"analytic:MuJoCo 1/s {listing}; worst {_fmt_complex(ref)} vs "
                      f"{_fmt_complex(got)}"))
  # the map over one control period, reduced to the analytic states
  dt = robot.timestep
  N = sim.compute_n_steps(Ts, dt)
  if robot.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
    AN, BN = _n_step_fd(robot, N)  # mjd_transitionFD refuses RK4
    how = f"centered differences of {N} mj_steps"
  else:
    A1, B1 = _transition(robot, copy.copy(robot.model))
    AN = np.linalg.matrix_power(A1, N)
    BN = np.zeros_like(B1)
    Ak = np.eye(A1.shape[0])
    for _ in range(N):
      BN += Ak @ B1
      Ak = A1 @ Ak
    how = f"(mjd_transitionFD one-step map)^{N}"
  E, P = _state_maps(robot)
  Ad, Bd, _ = analytic.discretize(ap, Ts)
  A_red, B_red = P @ AN @ E, P @ BN
  scaleA = np.max(np.abs(Ad))
  coupling = max(np.max(np.abs(A_red[np.ix_(sag, yaw)])), np.max(np.abs(A_red[np.ix_(yaw, sag)])))
  errs = {"sagittal": _rel_max(A_red[np.ix_(sag, sag)], Ad[np.ix_(sag, sag)]),
          "yaw": _rel_max(A_red[np.ix_(yaw, yaw)], Ad[np.ix_(yaw, yaw)]),
          "coupling": float(coupling / scaleA)}
  out.append(_check("3c", f"{N}-step map A over Ts = {Ts:g} s vs ZOH", max(errs.values()),
                    TOL_LINEAR, "rel", f"{how}; max |dA_ij| / max |A_ij| per block: "
                    + ", ".join(f"{n} {e:.2e}" for n, e in errs.items())))
  errs = {"sagittal": _rel_max(B_red[sag], Bd[sag]), "yaw": _rel_max(B_red[yaw], Bd[yaw])}
  out.append(_check("3d", f"{N}-step map B over Ts = {Ts:g} s vs ZOH", max(errs.values()),
                    TOL_LINEAR, "rel", "max |dB_ij| / max |B_ij| per block: "
                    + ", ".join(f"{n} {e:.2e}" for n, e in errs.items())))
  return out


def _n_step_fd(robot: RobotModel, n: int, eps: float = FD_EPS) -> tuple[np.ndarray, np.ndarray]:
  """Centered differences of ``n`` mj_steps at upright rest, in tangent space.

  Returns A (2nv, 2nv), B (2nv, nu) of the map over the n steps.
  """
  m = copy.copy(robot.model)
  m.opt.tolerance = 0.0
  nv, nu = m.nv, m.nu
  rest = robot.make_data()
  robot.set_state(rest, np.zeros(6))
  d = mujoco.MjData(m)

  def run(dz: np.ndarray, du: np.ndarray) -> np.ndarray:
    mujoco.mj_resetData(m, d)
    d.qpos[:] = rest.qpos
    mujoco.mj_integratePos(m, d.qpos, dz[:nv], 1.0)
    d.qvel[:] = rest.qvel + dz[nv:]
    d.ctrl[:] = du
    mujoco.mj_step(m, d, nstep=n)
    out = np.zeros(2 * nv)
    mujoco.mj_differentiatePos(m, out[:nv], 1.0, rest.qpos, d.qpos)
    out[nv:] = d.qvel
    return out

  A = np.zeros((2 * nv, 2 * nv))
  B = np.zeros((2 * nv, nu))
  zero_u = np.zeros(nu)
  for j in range(2 * nv):
    dz = np.zeros(2 * nv)
    dz[j] = eps
    A[:, j] = (run(dz, zero_u) - run(-dz, zero_u)) / (2 * eps)
  for j in range(nu):
    du = np.zeros(nu)
    du[j] = eps
    B[:, j] = (run(np.zeros(2 * nv), du) - run(np.zeros(2 * nv), -du)) / (2 * eps)
  return A, B


def _fmt_complex(z: complex) -> str:
  z = complex(z)
  if abs(z.imag) < 1e-6 * max(1.0, abs(z.real)):
    return f"{z.real:.4g}"
  return f"{z.real:.4g}{z.imag:+.4g}j"


# --- line 4: trajectories ------------------------------------------------------

class DifferentialDrive:
  """A controller plus a differential voltage a*sin(w t) * [-1, +1].

  Added to the inner controller's output at each control period and held
  like it, so both plants get the same voltages for the same states.
  """

  def __init__(self, inner, *, amplitude: float = TURN_AMPLITUDE,
               frequency: float = TURN_FREQUENCY):
    for name, v in (("amplitude", amplitude), ("frequency", frequency)):
      if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    self.inner = inner
    self.amplitude = float(amplitude)
    self.frequency = float(frequency)
    self.Ts = inner.Ts
    self.preview = getattr(inner, "preview", 0)
    self.name = (f"{getattr(inner, 'name', 'controller')} + {amplitude:g} sin({frequency:g} t) V "
                 "differential")

  def reset(self) -> None:
    self.inner.reset()

  def __call__(self, t, x, ref):
    u, info = self.inner(t, x, ref)
    diff = self.amplitude * math.sin(self.frequency * t) * np.array([-1.0, 1.0])
    return np.asarray(u) + diff, info


@dataclasses.dataclass(frozen=True)
class Case:
  """A trajectory case: a scenario and a controller factory."""

  key: str                 # "4a", "4b.lqr", ...
  name: str
  scenario: scenarios.Scenario
  make_controller: Callable[[RobotParams], object] | None
  unavailable: str = ""    # why the controller cannot be built (then make_controller is None)


def _mpc_factory():
  try:
    from twsbr_mj.controllers.mpc import MPCController
  except ImportError as e:
    return None, f"twsbr_mj.controllers.mpc is not importable ({e})"
  return (lambda p: MPCController(p, Ts=CONTROL_PERIOD)), ""


TURN_SCENARIO = scenarios.Scenario(
    name="drive_turn", duration=5.0,
    references=(scenarios.Reference(signal="position", shape="step", amplitude=0.2, start=0.5),),
    description="drive 0.2 m forward from t = 0.5 s while a differential voltage "
                f"+-{TURN_AMPLITUDE:g} sin({TURN_FREQUENCY:g} t) V turns the robot")


def trajectory_cases() -> list[Case]:
  """(a) tilt + LQR, (b) pulse + LQR and + MPC, (c) driving while turning."""
  lqr = lambda p: LQRController(p, Ts=CONTROL_PERIOD)  # noqa: E731
  mpc, why = _mpc_factory()
  return [
      Case("4a", "tilt recovery, LQR", scenarios.BUILTIN["tilt"], lqr),
      Case("4b.lqr", "paper pulse, LQR", scenarios.BUILTIN["pulse"], lqr),
      Case("4b.mpc", "paper pulse, MPC", scenarios.BUILTIN["pulse"], mpc, why),
      Case("4c", "driving while turning, LQR + differential", TURN_SCENARIO,
           lambda p: DifferentialDrive(LQRController(p, Ts=CONTROL_PERIOD))),
  ]


@dataclasses.dataclass
class CaseResult:
  case: Case
  t: np.ndarray            # (n,) common time grid [s]
  x_mujoco: np.ndarray     # (n, 6)
  x_analytic: np.ndarray   # (n, 6)
  status: str              # "" if both runs completed, else what went wrong
  error: np.ndarray        # (3,) max |d theta|, |d psi|, |d phi| [rad]
  peak: np.ndarray         # (3,) max |theta|, |psi|, |phi| of the analytic run [rad]


def compare_episodes(case: Case, em: sim.Episode, ea: sim.Episode) -> CaseResult:
  """Align two episodes on their common physics-rate time points and compare.

  The analytic episode may be sampled more finely than the MuJoCo one (its
  step must divide the MuJoCo step).
  """
  ratio = em.dt / ea.dt
  k = int(round(ratio))
  if k < 1 or abs(k - ratio) > 1e-9 * ratio:
    raise ValueError(f"the MuJoCo step {em.dt!r} s is not a multiple of the analytic "
                     f"step {ea.dt!r} s")
  xa = ea.x[::k]
  n = min(xa.shape[0], em.x.shape[0])
  problems = [f"{kind} run {e.status.value}: {e.message}"
              for kind, e in (("MuJoCo", em), ("analytic", ea))
              if e.status is not sim.EpisodeStatus.COMPLETED]
  t = em.t[:n]
  xm, xa = em.x[:n], xa[:n]
  idx = list(analytic.OUTPUT_INDEX)
  err = np.max(np.abs(xm[:, idx] - xa[:, idx]), axis=0)
  peak = np.max(np.abs(xa[:, idx]), axis=0)
  return CaseResult(case, t, xm, xa, "; ".join(problems), err, peak)


def run_case(case: Case, robot: RobotModel, ap: RobotParams, *,
             reference: sim.Episode | None = None) -> CaseResult:
  """Run ``case`` on the MuJoCo robot and on the analytic model of ``ap``."""
  controller = case.make_controller(robot.params)
  em = sim.run(robot, controller, case.scenario)
  if reference is None:
    reference = sim.run(robot, controller, case.scenario,
                        plant=AnalyticPlant(ap, robot.timestep))
  return compare_episodes(case, em, reference)


def trajectory_checks(result: CaseResult) -> list[Check]:
  """|d theta|, |d psi|, |d phi| of one case against the fidelity target."""
  out = []
  names = ("theta", "psi", "phi")
  for j, sig in enumerate(names):
    err, peak = float(result.error[j]), float(result.peak[j])
    cid = f"{result.case.key}.{sig}"
    label = f"{result.case.name}: max |d{sig}|"
    if result.status:
      out.append(Check(cid, label, err, None, "rad", FAIL, result.status))
      continue
    if sig == "psi":
      out.append(_check(cid, label, err, TOL_PSI, "rad",
                        f"peak {peak:.4g} rad; {100 * err / peak:.3g}% of peak"
                        if peak > 0 else ""))
    elif peak < ABSENT_PEAK:
      out.append(_check(cid, label, err, TOL_ABSENT, "rad",
                        f"signal absent (peak {peak:.1e} rad): absolute bound"))
    else:
      out.append(_check(cid, label + " / peak", err / peak, TOL_PEAK, "rel",
                        f"{err:.3g} rad of peak {peak:.4g} rad"))
  return out


# --- line 5: motor backends --------------------------------------------------

def check_backends(mp: RobotParams, options: SimOptions, case: Case) -> list[Check]:
  """The same case under each motor backend, against the affine one."""
  def run(backend: str, integrator: str | None = None) -> np.ndarray:
    opts = dataclasses.replace(options, motor_backend=backend,
                               integrator=integrator or options.integrator)
    robot = RobotModel(mp, opts)
    ep = sim.run(robot, case.make_controller(mp), case.scenario)
    return ep.x[:, list(analytic.OUTPUT_INDEX)]

  def diff(a, b):
    n = min(a.shape[0], b.shape[0])
    bad = a.shape[0] != b.shape[0]
    return float(np.max(np.abs(a[:n] - b[:n]))) if not bad else float("inf")

  affine = run(MotorBackend.AFFINE.value)
  out = [_check("5a", f"dcmotor vs affine ({options.integrator})", diff(run("dcmotor"), affine),
                TOL_BACKEND, "rad", f"{case.name}: max over theta, psi, phi")]
  callback = run(MotorBackend.CALLBACK.value)
  implicit = options.integrator in (Integrator.IMPLICITFAST.value, Integrator.IMPLICIT.value)
  if implicit:
    # MuJoCo cannot differentiate a Python callback: implicit integrators
    # then treat its back-EMF explicitly. Same law, same integration: Euler.
    eul = Integrator.EULER.value
    out.append(_check("5b", "callback vs affine (euler: both explicit)",
                      diff(run("callback", eul), run("affine", eul)), TOL_BACKEND, "rad",
                      f"{case.name}; at {options.integrator} MuJoCo integrates a callback's "
                      "back-EMF explicitly, see 5c"))
    out.append(Check("5c", f"callback vs affine ({options.integrator})", diff(callback, affine),
                     None, "rad", INFO, "explicit vs implicit back-EMF: not a model difference"))
  else:
    out.append(_check("5b", f"callback vs affine ({options.integrator})", diff(callback, affine),
                      TOL_BACKEND, "rad", f"{case.name}: max over theta, psi, phi"))
  return out


# --- line 6: fidelity target ---------------------------------------------------

def fidelity_checks(results: dict[str, CaseResult], options: SimOptions,
                    unavailable: dict[str, str]) -> list[Check]:
  """Worst (a), (b) figures against the target, plus the settings and cost."""
  keys = [k for k in ("4a", "4b.lqr", "4b.mpc") if k in results]
  note = "".join(f"; {k} n/a" for k in ("4a", "4b.lqr", "4b.mpc") if k in unavailable)
  out = []
  bad = [k for k in keys if results[k].status]
  if not keys:
    return [Check("6", "fidelity target", None, None, "", NA, "no trajectory case ran")]
  psi = max((float(results[k].error[1]), k) for k in keys)
  out.append(_check("6a", "worst max |dpsi| on (a), (b)", psi[0], TOL_PSI, "rad",
                    f"at {psi[1]}{note}"))
  for sig, cid, idx in (("theta", "6b", 0), ("phi", "6c", 2)):  # idx: in CaseResult.error
    rel = [(float(results[k].error[idx] / results[k].peak[idx]), k) for k in keys
           if results[k].peak[idx] >= ABSENT_PEAK]
    if rel:
      worst = max(rel)
      out.append(_check(cid, f"worst max |d{sig}| / peak on (a), (b)", worst[0], TOL_PEAK, "rel",
                        f"at {worst[1]}{note}"))
  if bad:
    for c in out:
      c.status, c.detail = FAIL, f"runs did not complete: {', '.join(bad)}"
  out.append(Check("6d", "cost: mj_step", step_cost_us(RobotModel(options=options)), None,
                   "us/step", INFO,
                   f"{options.integrator}, dt {options.timestep:g} s, contact timeconst "
                   f"{options.contact_timeconst:g} s (indicative: shared machine)"))
  return out


def step_cost_us(robot: RobotModel, *, steps: int = 2000, repeats: int = 3) -> float:
  """Best-of-``repeats`` wall time of one mj_step [us] while balancing near upright."""
  m = robot.model
  d = robot.make_data()
  best = float("inf")
  for _ in range(repeats):
    robot.set_state(d, np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.3]))
    d.ctrl[:] = [0.2, -0.2]
    t0 = time.perf_counter()
    mujoco.mj_step(m, d, nstep=steps)
    best = min(best, (time.perf_counter() - t0) / steps * 1e6)
  return best


# --- line 7: plots -------------------------------------------------------------

def plot_case(result: CaseResult, path: Path) -> Path:
  """Overlay of MuJoCo and analytic theta, psi, phi and their differences (PNG)."""
  from matplotlib.backends.backend_agg import FigureCanvasAgg
  from matplotlib.figure import Figure

  fig = Figure(figsize=(9, 7), layout="constrained")
  FigureCanvasAgg(fig)
  axes = fig.subplots(4, 1, sharex=True)
  t = result.t
  idx = list(analytic.OUTPUT_INDEX)
  labels = (r"$\theta$ [rad]", r"$\psi$ [rad]", r"$\phi$ [rad]")
  for ax, j, label in zip(axes[:3], idx, labels):
    ax.plot(t, result.x_analytic[:, j], color="0.2", lw=2.2, label="analytic (DOP853)")
    ax.plot(t, result.x_mujoco[:, j], color="tab:orange", lw=1.0, ls="--", label="MuJoCo")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
  axes[0].legend(loc="best", fontsize=8)
  for j, name in zip(idx, ("theta", "psi", "phi")):
    axes[3].plot(t, result.x_mujoco[:, j] - result.x_analytic[:, j], lw=1.0, label=f"d{name}")
  axes[3].set_ylabel("MuJoCo - analytic [rad]")
  axes[3].set_xlabel("t [s]")
  axes[3].grid(alpha=0.3)
  axes[3].legend(loc="best", fontsize=8, ncol=3)
  fig.suptitle(f"{result.case.key} {result.case.name}: max |d| = "
               + ", ".join(f"{v:.2e}" for v in result.error) + " rad")
  path.parent.mkdir(parents=True, exist_ok=True)
  fig.savefig(path, dpi=110)
  return path


# --- the whole validation --------------------------------------------------------

def validate(*, params: RobotParams | None = None, analytic_params: RobotParams | None = None,
             options: SimOptions | None = None, out: str | Path | None = "out/validate",
             lines: Iterable[str] | None = None, cases: Iterable[str] | None = None) -> Report:
  """Run the checks and return the :class:`Report`.

  Args:
    params: parameters of the MuJoCo model (default RobotParams()).
    analytic_params: parameters of the analytic model (default: ``params``).
      Different values make the two models differ on purpose.
    options: simulation settings of the MuJoCo model (default SimOptions()).
    out: folder for the overlay plots (None: no plots).
    lines: run only these line numbers ("1".."7"; default all).
    cases: run only these trajectory cases ("4a", "4b.lqr", "4b.mpc", "4c";
      default all).
  """
  t0 = time.perf_counter()
  mp = params if params is not None else RobotParams()
  ap = analytic_params if analytic_params is not None else mp
  options = options if options is not None else SimOptions()
  selected = set(LINES) if lines is None else {str(x) for x in lines}
  unknown = selected - set(LINES)
  if unknown:
    raise ValueError(f"lines must be among {', '.join(LINES)}; got {', '.join(sorted(unknown))}")
  robot = RobotModel(mp, options)
  checks: list[Check] = []
  plots: list[str] = []
  if "1" in selected:
    checks += check_mass_properties(robot, ap)
  if "2" in selected:
    checks += check_twin(mp, ap, options)
  if "3" in selected:
    checks += check_linearization(robot, ap)
  results: dict[str, CaseResult] = {}
  unavailable: dict[str, str] = {}
  all_cases = trajectory_cases()
  if cases is None:
    cases = all_cases
  else:
    wanted = {str(c) for c in cases}
    known = {c.key for c in all_cases}
    if wanted - known:
      raise ValueError(f"cases must be among {', '.join(sorted(known))}; "
                       f"got {', '.join(sorted(wanted - known))}")
    cases = [c for c in all_cases if c.key in wanted]
  if selected & {"4", "6", "7"}:
    for case in cases:
      if case.make_controller is None:
        unavailable[case.key] = case.unavailable
        continue
      results[case.key] = run_case(case, robot, ap)
  if "4" in selected:
    for case in cases:
      if case.key in unavailable:
        checks.append(Check(case.key, f"{case.name}", None, None, "", NA,
                            f"not available: {unavailable[case.key]}"))
      else:
        checks += trajectory_checks(results[case.key])
  if "5" in selected:
    checks += check_backends(mp, options, all_cases[-1])
  if "6" in selected:
    checks += fidelity_checks(results, options, unavailable)
  if "7" in selected and out is not None:
    for key, res in results.items():
      path = Path(out) / f"validate_{key.replace('.', '_')}.png"
      plots.append(str(plot_case(res, path)))
    checks.append(Check("7", "overlay plots", float(len(plots)), None, "files", INFO,
                        ", ".join(plots)))
  settings = {"integrator": options.integrator, "timestep": options.timestep,
              "contact_timeconst": options.contact_timeconst,
              "motor_backend": options.motor_backend, "control_period": CONTROL_PERIOD,
              "mujoco_params": mp.as_dict(),
              "analytic_params": ap.as_dict() if ap is not mp else "same as mujoco_params"}
  return Report(checks, settings, plots, time.perf_counter() - t0)


def format_report(report: Report, *, details: bool = True) -> str:
  """The table, one row per check, and a verdict line naming the failures."""
  rows = []
  for c in report.checks:
    group = LINES.get(c.line, "")
    name = c.name if c.line == "4" else f"{group}: {c.name}"
    rows.append([c.id, name, _fmt_value(c.value), _fmt_value(c.tolerance), c.unit,
                 c.status.upper() if c.status == FAIL else c.status]
                + ([c.detail] if details else []))
  heads = ["line", "check", "measured", "tolerance", "unit", "result"]
  heads += ["detail"] if details else []
  right = {2, 3}  # numbers right-aligned, text left-aligned
  widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(heads)]

  def fmt(cells):
    return "  ".join(c.rjust(w) if i in right else c.ljust(w)
                     for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

  s = report.settings
  lines = [f"twsbr validate: MuJoCo ({s['integrator']}, dt {s['timestep']:g} s, contact timeconst "
           f"{s['contact_timeconst']:g} s, motor {s['motor_backend']}) vs the analytic model",
           fmt(heads), fmt(["-" * w for w in widths])]
  lines += [fmt(r) for r in rows]
  if report.passed:
    lines.append(f"PASS: all {len(report.checks)} checks within tolerance ({report.elapsed:.1f} s)")
  else:
    lines.append(f"FAIL: {len(report.failures)} of {len(report.checks)} checks failed: "
                 + "; ".join(f"{c.id} ({c.name})" for c in report.failures))
  return "\n".join(lines)


def _fmt_value(v) -> str:
  if v is None:
    return "-"
  if v == 0:
    return "0"
  if abs(v) >= 1e-2 and abs(v) < 1e4:
    return f"{v:.4g}"
  return f"{v:.2e}"


# --- CLI -----------------------------------------------------------------------

def _add_arguments(p: argparse.ArgumentParser) -> None:
  from twsbr_mj.cli import add_robot_arguments

  p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
  p.add_argument("--out", default="out/validate", metavar="DIR",
                 help="folder for the overlay plots (default out/validate)")
  p.add_argument("--lines", default=None, metavar="1,2,...",
                 help="run only these lines of the table (default: all)")
  # internal: perturb the analytic model only (tests prove that checks fail)
  p.add_argument("--analytic-set", metavar="NAME=VALUE", action="append", default=[],
                 help=argparse.SUPPRESS)
  add_robot_arguments(p)
  p.add_argument("--contact-timeconst", type=float, metavar="S",
                 help="solref time constant of the wheel-floor contact [s]")


def _handler(args) -> int:
  from twsbr_mj.cli import parse_assignments, robot_from_args

  robot = robot_from_args(args)
  if args.contact_timeconst is not None:
    robot = RobotModel(robot.params, dataclasses.replace(
        robot.options, contact_timeconst=args.contact_timeconst))
  overrides = parse_assignments(args.analytic_set, "--analytic-set")
  ap = robot.params.replace(**overrides) if overrides else None
  lines = None
  if args.lines is not None:
    lines = [s.strip() for s in args.lines.split(",") if s.strip()]
  report = validate(params=robot.params, analytic_params=ap, options=robot.options,
                    out=args.out, lines=lines)
  if args.json:
    print(dumps(report.as_dict()))
  else:
    print(format_report(report))
  return report.exit_code




CLI_COMMANDS = {
    "validate": (_add_arguments, _handler,
                 "check the MuJoCo robot against the analytic model (tolerances, plots)"),
}
