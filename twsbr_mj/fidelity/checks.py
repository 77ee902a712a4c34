"""The registry of ``twsbr validate``'s checks: the analytic model against MuJoCo.

:data:`REGISTRY` holds one :class:`CheckGroup` per numbered line of the
table, declared once with its id, title, function, tolerances and
description. ``twsbr validate`` (:mod:`twsbr_mj.fidelity.validate`) runs the entries in
order and tests/fidelity/test_validate.py is parametrised over them, so a new line is
one entry here, reported and tested without another list to update.

A group's function takes a :class:`Context` (both models, the settings, the
trajectory runs made once on first use) and its own tolerances, and returns
its rows (:class:`Check`), ids prefixed by the group's: "1a", "4b.lqr.psi".
How many rows a group gives may depend on the settings (line 2 adds a row
for a second integrator, line 5 one for implicit integrators).

docs/fidelity.md explains every tolerance.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import mujoco
import numpy as np
from scipy import optimize

from twsbr_mj.core.validators import choice
from twsbr_mj.fidelity import probes, twin
from twsbr_mj.fidelity.trajectories import (
  CONTROL_PERIOD,
  Case,
  CaseResult,
  case_by_key,
  max_difference,
  run_case,
  trajectory_cases,
)
from twsbr_mj.robot import analytic
from twsbr_mj.robot.mjmodel import MOTORS, WHEEL_JOINTS, Integrator, RobotModel, SimOptions
from twsbr_mj.robot.motor import DCMotor, MotorBackend
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim.record import RunRecord

# --- tolerances (docs/fidelity.md gives the reasons) ---------------------------
TOL_EXACT = 1e-12  # relative: the same numbers, up to rounding
TOL_TWIN = 1e-9  # relative: one-step maps by finite differences (eps 1e-6)
TOL_LINEAR = 0.01  # relative: the soft contact against the rolling constraint
TOL_PSI = 5e-4  # rad: the fidelity target on the pitch
TOL_PEAK = 0.01  # fraction of a signal's peak: the target on theta and phi
TOL_ABSENT = 1e-6  # rad: error allowed on a signal that stays at zero
TOL_BACKEND = 1e-9  # rad: backends with the same law and integration
ABSENT_PEAK = 1e-3  # rad: below this peak a signal counts as absent (not a tolerance)

PITCH_ANGLES = (-1.0, -0.4, 0.0, 0.3, 0.9)  # rad, for D(q)
YAW_ANGLES = (0.0, 0.7, -2.5)  # rad, for the projected mass matrix
BACKEND_CASE = "4c"  # the motor backends run the case where both wheels differ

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
    """The id of the group (registry entry) this row belongs to."""
    return self.id.split(".")[0].rstrip("abcdefghijklmnopqrstuvwxyz")

  @property
  def failed(self) -> bool:
    return self.status == FAIL


def within(id_: str, name: str, value: float, tolerance: float, unit: str, detail: str = "") -> Check:
  """A row that passes when ``value`` is finite and <= ``tolerance``."""
  ok = bool(np.isfinite(value)) and value <= tolerance
  return Check(id_, name, float(value), float(tolerance), unit, PASS if ok else FAIL, detail)


# --- what the checks read --------------------------------------------------------


@dataclasses.dataclass
class Context:
  """Both models, the settings, and the trajectory runs shared by lines 4, 6, 7.

  Attributes:
    mp: parameters of the MuJoCo model.
    ap: parameters of the analytic model (``mp`` itself unless perturbed).
    options: simulation settings of the MuJoCo model.
    robot: the MuJoCo model of ``mp`` under ``options``.
    cases: the selected trajectory cases, in table order.
    out: folder for the overlay plots (None: no plots).
    plots: the plot files written (filled by line 7).
  """

  mp: RobotParams
  ap: RobotParams
  options: SimOptions
  robot: RobotModel
  cases: list[Case]
  out: Path | None = None
  plots: list[str] = dataclasses.field(default_factory=list)
  _runs: tuple[dict[str, CaseResult], dict[str, str]] | None = dataclasses.field(
    default=None, init=False, repr=False
  )

  @classmethod
  def build(
    cls,
    *,
    params: RobotParams | None = None,
    analytic_params: RobotParams | None = None,
    options: SimOptions | None = None,
    out: str | Path | None = None,
    cases: Iterable[str] | None = None,
  ) -> Context:
    """Defaults: RobotParams(), the same for the analytic side, SimOptions(),
    every trajectory case. Unknown case keys raise InputError."""
    mp = params if params is not None else RobotParams()
    ap = analytic_params if analytic_params is not None else mp
    options = options if options is not None else SimOptions()
    all_cases = trajectory_cases()
    if cases is not None:
      keys = [c.key for c in all_cases]
      wanted = {choice("cases", str(k), keys) for k in cases}
      all_cases = [c for c in all_cases if c.key in wanted]
    return cls(mp, ap, options, RobotModel(mp, options), all_cases, None if out is None else Path(out))

  def runs(self) -> tuple[dict[str, CaseResult], dict[str, str]]:
    """(key -> result, key -> why not available) of the selected cases.

    Run on first use only: they take most of the validation's time.
    """
    if self._runs is None:
      results, unavailable = {}, {}
      for case in self.cases:
        if case.make_controller is None:
          unavailable[case.key] = case.unavailable
        else:
          results[case.key] = run_case(case, self.robot, self.ap)
      self._runs = (results, unavailable)
    return self._runs

  def settings(self) -> dict:
    """What was validated, for the report."""
    o = self.options
    return {
      "integrator": o.integrator,
      "timestep": o.timestep,
      "contact_timeconst": o.contact_timeconst,
      "contact_cone": o.contact_cone,
      "motor_backend": o.motor_backend,
      "control_period": CONTROL_PERIOD,
      "mujoco_params": self.mp.as_dict(),
      "analytic_params": self.ap.as_dict() if self.ap is not self.mp else "same as mujoco_params",
    }


# --- comparisons -----------------------------------------------------------------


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


def _worst(pairs) -> tuple[float, str]:
  """Largest relative error over (what, compiled, analytic) and a note naming it."""
  errs = [(_rel(a, b), what) for what, a, b in pairs]
  worst, where = max(errs)
  if worst == 0.0:
    return 0.0, f"all {len(pairs)} quantities identical"
  return worst, f"worst: {where} (of {len(pairs)} quantities)"


def match_eigenvalues(
  reference: np.ndarray, candidates: np.ndarray, floor: float
) -> tuple[np.ndarray, np.ndarray]:
  """Assign each reference eigenvalue its own candidate; relative errors.

  Returns the matched candidates and their errors, both shaped like
  ``reference``. The error of a zero reference eigenvalue is |candidate| /
  floor (floor: the slowest non-zero analytic mode).
  """
  scale = np.maximum(np.abs(reference), floor)
  cost = np.abs(reference[:, None] - candidates[None, :]) / scale[:, None]
  rows, cols = optimize.linear_sum_assignment(cost)
  matched = np.empty(reference.shape, dtype=complex)
  matched[rows] = candidates[cols]
  return matched, cost[rows, cols][np.argsort(rows)]


def _fmt_complex(z: complex) -> str:
  z = complex(z)
  if abs(z.imag) < 1e-6 * max(1.0, abs(z.real)):
    return f"{z.real:.4g}"
  return f"{z.real:.4g}{z.imag:+.4g}j"


# --- line 1: mass properties ---------------------------------------------------


def mass_properties(ctx: Context, tol: Mapping[str, float]) -> list[Check]:
  """Compiled bodies, motor constants and the constrained mass matrix."""
  robot, ap = ctx.robot, ctx.ap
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
  out = [within("1a", "bodies: masses, COMs, inertias, geometry", worst, tol["exact"], "rel", where)]

  motor = DCMotor.from_params(ap)
  motor_pairs = []
  for jname in WHEEL_JOINTS:
    dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, jname)]
    motor_pairs += [
      (f"{jname} armature n^2 J_m", m.dof_armature[dof], motor.armature),
      (f"{jname} damping f_m", m.dof_damping[dof], motor.f_m),
    ]
  for aname in MOTORS:
    a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, aname)
    motor_pairs.append((f"{aname} supply limit", m.actuator_ctrlrange[a], [-ap.v_supply, ap.v_supply]))
    if (
      m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
      or m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_USER
    ):
      motor_pairs += [
        (f"{aname} gain alpha", m.actuator_gainprm[a, 0] * m.actuator_gear[a, 0], motor.gain),
        (f"{aname} back-EMF", -m.actuator_biasprm[a, 2], motor.back_emf_damping),
      ]
  worst, where = _worst(motor_pairs)
  out.append(
    within("1b", "motor: armature, damping, gain, back-EMF, limit", worst, tol["exact"], "rel", where)
  )

  worst, where = 0.0, ""
  d = robot.make_data()
  for phi in YAW_ANGLES:
    for psi in PITCH_ANGLES:
      Mq, T = probes.constrained_mass_matrix(robot, d, psi, phi)
      e = _rel_max(T.T @ Mq @ T, analytic.mass_matrix(ap, psi))
      if e >= worst:
        worst, where = e, f"psi = {psi:g}, phi = {phi:g}"
  out.append(
    within(
      "1c",
      "mass matrix on the rolling constraint = D(q)",
      worst,
      tol["exact"],
      "rel",
      f"{len(PITCH_ANGLES) * len(YAW_ANGLES)} poses; worst at {where}",
    )
  )
  return out


# --- line 2: the contact-free twin --------------------------------------------


def twin_maps(ctx: Context, tol: Mapping[str, float]) -> list[Check]:
  """One-step maps and mass matrix of the twin built from ``ctx.mp`` against ``ctx.ap``.

  implicitfast always, and the settings' integrator if it differs.
  """
  mp, ap, options = ctx.mp, ctx.ap, ctx.options
  out = []
  integrators = [Integrator.IMPLICITFAST.value]
  if options.integrator not in integrators:
    integrators.append(options.integrator)
  for k, integ in enumerate(integrators):
    tw = twin.build_twin(mp, timestep=options.timestep, integrator=integ)
    A, B = twin.transition(tw, eps=probes.FD_EPS)
    Ad, Bd = twin.analytic_step(ap, options.timestep, integ)
    err = max(_rel_max(A, Ad), _rel_max(B, Bd))
    how = "mjd_transitionFD" if integ != Integrator.RK4.value else "centered differences of mj_step"
    out.append(
      within(
        f"2{'ab'[k]}",
        f"one-step A, B ({integ}, dt {options.timestep:g} s)",
        err,
        tol["fd"],
        "rel",
        f"{how}, eps {probes.FD_EPS:g}; |dA|/|A| {_rel_max(A, Ad):.1e}, |dB|/|B| {_rel_max(B, Bd):.1e}",
      )
    )
  tw = twin.build_twin(mp, timestep=options.timestep)
  errs = [(_rel_max(twin.mass_matrix(tw, psi), analytic.mass_matrix(ap, psi)), psi) for psi in PITCH_ANGLES]
  worst, where = max(errs)
  out.append(
    within(
      f"2{'abc'[len(integrators)]}",
      "twin mass matrix = D(q)",
      worst,
      tol["exact"],
      "rel",
      f"psi in {list(PITCH_ANGLES)}; worst at psi = {where:g}",
    )
  )
  return out


# --- line 3: linearisation of the contact model ------------------------------


def eigenvalue_errors(robot: RobotModel, ap: RobotParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """The analytic model's continuous-time eigenvalues at upright (6,: the four
  sagittal, then the two yaw ones), the contact model's matched to them, and
  their relative errors (:func:`match_eigenvalues`): lines 3a, 3b."""
  A_an, _, _ = analytic.linearize(ap)
  sag, yaw = [0, 1, 2, 3], [4, 5]
  ev_sag = np.linalg.eigvals(A_an[np.ix_(sag, sag)])
  ev_yaw = np.linalg.eigvals(A_an[np.ix_(yaw, yaw)])
  ev_all = np.concatenate([ev_sag, ev_yaw])
  floor = float(np.min(np.abs(ev_all[np.abs(ev_all) > 1e-9])))
  ev_mj = np.linalg.eigvals(probes.contact_jacobian(robot))
  matched, errs = match_eigenvalues(ev_all, ev_mj, floor)
  return ev_all, matched, errs


def linearization(ctx: Context, tol: Mapping[str, float]) -> list[Check]:
  """Eigenvalues and the map over one control period at upright rest."""
  robot, ap, Ts = ctx.robot, ctx.ap, CONTROL_PERIOD
  sag, yaw = [0, 1, 2, 3], [4, 5]
  ev_all, matched, errs = eigenvalue_errors(robot, ap)
  out = []
  for k, (name, idx) in enumerate((("sagittal", slice(0, 4)), ("yaw", slice(4, 6)))):
    i = int(np.argmax(errs[idx]))
    ref, got = ev_all[idx][i], matched[idx][i]
    listing = ", ".join(f"{_fmt_complex(a)}:{_fmt_complex(b)}" for a, b in zip(ev_all[idx], matched[idx]))
    out.append(
      within(
        f"3{'ab'[k]}",
        f"{name} eigenvalues (continuous time)",
        errs[idx][i],
        tol["linear"],
        "rel",
        f"analytic:MuJoCo 1/s {listing}; worst {_fmt_complex(ref)} vs {_fmt_complex(got)}",
      )
    )
  # the map over one control period, reduced to the analytic states
  N = sim.compute_n_steps(Ts, robot.timestep)
  AN, BN, how = probes.period_map(robot, N)
  E, P = probes.state_maps(robot)
  Ad, Bd, _ = analytic.discretize(ap, Ts)
  A_red, B_red = P @ AN @ E, P @ BN
  scaleA = np.max(np.abs(Ad))
  coupling = max(np.max(np.abs(A_red[np.ix_(sag, yaw)])), np.max(np.abs(A_red[np.ix_(yaw, sag)])))
  errs = {
    "sagittal": _rel_max(A_red[np.ix_(sag, sag)], Ad[np.ix_(sag, sag)]),
    "yaw": _rel_max(A_red[np.ix_(yaw, yaw)], Ad[np.ix_(yaw, yaw)]),
    "coupling": float(coupling / scaleA),
  }
  out.append(
    within(
      "3c",
      f"{N}-step map A over Ts = {Ts:g} s vs ZOH",
      max(errs.values()),
      tol["linear"],
      "rel",
      f"{how}; max |dA_ij| / max |A_ij| per block: " + ", ".join(f"{n} {e:.2e}" for n, e in errs.items()),
    )
  )
  errs = {"sagittal": _rel_max(B_red[sag], Bd[sag]), "yaw": _rel_max(B_red[yaw], Bd[yaw])}
  out.append(
    within(
      "3d",
      f"{N}-step map B over Ts = {Ts:g} s vs ZOH",
      max(errs.values()),
      tol["linear"],
      "rel",
      "max |dB_ij| / max |B_ij| per block: " + ", ".join(f"{n} {e:.2e}" for n, e in errs.items()),
    )
  )
  return out


# --- line 4: trajectories ------------------------------------------------------


def closed_loop(ctx: Context, tol: Mapping[str, float]) -> list[Check]:
  """Three rows per selected case; one n/a row per case that cannot run."""
  results, unavailable = ctx.runs()
  out = []
  for case in ctx.cases:
    if case.key in unavailable:
      out.append(
        Check(case.key, f"{case.name}", None, None, "", NA, f"not available: {unavailable[case.key]}")
      )
    else:
      out += trajectory_checks(results[case.key], tol)
  return out


def trajectory_checks(result: CaseResult, tol: Mapping[str, float]) -> list[Check]:
  """|d theta|, |d psi|, |d phi| of one case against the fidelity target.

  ``tol``: "psi" [rad] on the pitch; "peak" (relative to the signal's peak)
  on theta and phi, or "absent" [rad] for a signal whose peak stays below
  ABSENT_PEAK. A run that did not complete fails every row.
  """
  out = []
  for j, sig in enumerate(("theta", "psi", "phi")):
    err, peak = float(result.error[j]), float(result.peak[j])
    cid = f"{result.case.key}.{sig}"
    label = f"{result.case.name}: max |d{sig}|"
    if result.status:
      out.append(Check(cid, label, err, None, "rad", FAIL, result.status))
      continue
    if sig == "psi":
      out.append(
        within(
          cid,
          label,
          err,
          tol["psi"],
          "rad",
          f"peak {peak:.4g} rad; {100 * err / peak:.3g}% of peak" if peak > 0 else "",
        )
      )
    elif peak < ABSENT_PEAK:
      out.append(
        within(cid, label, err, tol["absent"], "rad", f"signal absent (peak {peak:.1e} rad): absolute bound")
      )
    else:
      out.append(
        within(
          cid, label + " / peak", err / peak, tol["peak"], "rel", f"{err:.3g} rad of peak {peak:.4g} rad"
        )
      )
  return out


# --- line 5: motor backends --------------------------------------------------


def backends(ctx: Context, tol: Mapping[str, float]) -> list[Check]:
  """The backend case under each motor backend, against the affine one."""
  mp, options, case = ctx.mp, ctx.options, case_by_key(BACKEND_CASE)

  def run(backend: str, integrator: str | None = None) -> RunRecord:
    opts = dataclasses.replace(options, motor_backend=backend, integrator=integrator or options.integrator)
    robot = RobotModel(mp, opts)
    return sim.run(robot, case.make_controller(mp), case.scenario)

  affine = run(MotorBackend.AFFINE.value)
  out = [
    within(
      "5a",
      f"dcmotor vs affine ({options.integrator})",
      max_difference(run("dcmotor"), affine),
      tol["backend"],
      "rad",
      f"{case.name}: max over theta, psi, phi",
    )
  ]
  callback = run(MotorBackend.CALLBACK.value)
  implicit = options.integrator in (Integrator.IMPLICITFAST.value, Integrator.IMPLICIT.value)
  if implicit:
    # MuJoCo cannot differentiate a Python callback: implicit integrators
    # then treat its back-EMF explicitly. Same law, same integration: Euler.
    eul = Integrator.EULER.value
    out.append(
      within(
        "5b",
        "callback vs affine (euler: both explicit)",
        max_difference(run("callback", eul), run("affine", eul)),
        tol["backend"],
        "rad",
        f"{case.name}; at {options.integrator} MuJoCo integrates a callback's back-EMF explicitly, see 5c",
      )
    )
    out.append(
      Check(
        "5c",
        f"callback vs affine ({options.integrator})",
        max_difference(callback, affine),
        None,
        "rad",
        INFO,
        "explicit vs implicit back-EMF: not a model difference",
      )
    )
  else:
    out.append(
      within(
        "5b",
        f"callback vs affine ({options.integrator})",
        max_difference(callback, affine),
        tol["backend"],
        "rad",
        f"{case.name}: max over theta, psi, phi",
      )
    )
  return out


# --- line 6: fidelity target ---------------------------------------------------


def fidelity(ctx: Context, tol: Mapping[str, float]) -> list[Check]:
  """Worst (a), (b) figures against the target, plus the settings and cost."""
  results, unavailable = ctx.runs()
  options = ctx.options
  fid = [c.key for c in ctx.cases if c.fidelity]
  keys = [k for k in fid if k in results]
  note = "".join(f"; {k} n/a" for k in fid if k in unavailable)
  if not keys:
    return [Check("6", "fidelity target", None, None, "", NA, "no trajectory case ran")]
  bad = [k for k in keys if results[k].status]
  out = []
  psi = max((float(results[k].error[1]), k) for k in keys)
  out.append(within("6a", "worst max |dpsi| on (a), (b)", psi[0], tol["psi"], "rad", f"at {psi[1]}{note}"))
  for sig, cid, idx in (("theta", "6b", 0), ("phi", "6c", 2)):  # idx: in CaseResult.error
    rel = [
      (float(results[k].error[idx] / results[k].peak[idx]), k)
      for k in keys
      if results[k].peak[idx] >= ABSENT_PEAK
    ]
    if rel:
      worst = max(rel)
      out.append(
        within(
          cid, f"worst max |d{sig}| / peak on (a), (b)", worst[0], tol["peak"], "rel", f"at {worst[1]}{note}"
        )
      )
  if bad:
    for c in out:
      c.status, c.detail = FAIL, f"runs did not complete: {', '.join(bad)}"
  out.append(
    Check(
      "6d",
      "cost: mj_step",
      probes.step_cost_us(RobotModel(options=options)),
      None,
      "us/step",
      INFO,
      f"{options.integrator}, dt {options.timestep:g} s, contact timeconst "
      f"{options.contact_timeconst:g} s (indicative: shared machine)",
    )
  )
  return out


# --- line 7: plots -------------------------------------------------------------


def overlay_plots(ctx: Context, tol: Mapping[str, float]) -> list[Check]:
  """One PNG per trajectory case that ran (no row when ``ctx.out`` is None)."""
  if ctx.out is None:
    return []
  from twsbr_mj.sim import plots  # matplotlib: only when plotting

  results, _ = ctx.runs()
  for key, res in results.items():
    title = f"{key} {res.case.name}: max |d| = " + ", ".join(f"{v:.2e}" for v in res.error) + " rad"
    path = plots.overlay_figure(
      res.t, res.x_analytic, res.x_mujoco, ctx.out / f"validate_{key.replace('.', '_')}.png", title=title
    )
    ctx.plots.append(str(path))
  return [Check("7", "overlay plots", float(len(ctx.plots)), None, "files", INFO, ", ".join(ctx.plots))]


# --- line 8: pitch estimation through the NXT's sensors ----------------------------

ESTIMATION_SCENARIO = "pulse"
ESTIMATION_SEED = 0
TOL_PSI_EST_RMS = 2e-3  # rad: pitch estimation error RMS after 1 s (the sensing target)
TOL_PSI_EST_MAX = 1e-2  # rad: its maximum


def pitch_estimation(ctx: Context, tol: Mapping[str, float]) -> list[Check]:
  """The LQR on ``pulse`` on MuJoCo through the ``nxt`` sensors (seed 0), the
  Kalman filter built on the analytic model: the pitch it estimated against
  MuJoCo's at the control instants after 1 s."""
  from twsbr_mj import sensing
  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.estimators.kalman import KalmanFilter
  from twsbr_mj.sensing.quality import SETTLE, estimation_error
  from twsbr_mj.sim import scenarios

  profile = sensing.load("nxt")
  kf = KalmanFilter(ctx.ap, profile)
  rec = sim.run(
    ctx.robot,
    LQRController(ctx.ap, Ts=CONTROL_PERIOD),
    scenarios.load(ESTIMATION_SCENARIO),
    sensing=profile,
    estimator=kf,
    seed=ESTIMATION_SEED,
  )
  where = f"LQR on {ESTIMATION_SCENARIO}, nxt + kf, seed {ESTIMATION_SEED}, t >= {SETTLE:g} s"
  if rec.status is not sim.EpisodeStatus.COMPLETED:
    return [
      Check(
        "8a", "error RMS after 1 s", None, None, "rad", FAIL, f"{where}: {rec.status.value} {rec.message}"
      )
    ]
  e = estimation_error(rec)
  return [
    within("8a", "error RMS after 1 s", e["psi_est_rms"], tol["rms"], "rad", where),
    within("8b", "error max after 1 s", e["psi_est_max"], tol["max"], "rad", where),
    Check(
      "8c",
      "gyro offset time constant",
      kf.bias_time_constant(),
      None,
      "s",
      INFO,
      "slowest pole of the filter's error dynamics",
    ),
  ]


# --- the registry ----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CheckGroup:
  """One entry of the registry: a numbered line of the table.

  Attributes:
    id: "1", "2", ...: the prefix of its rows' ids.
    title: what the line checks; the table prints it before each row's name
      unless ``titled`` is False (rows that name themselves, e.g. by case).
    run: (context, tolerances) -> its rows.
    tolerances: name -> bound that ``run`` compares against (its rows give
      the unit); empty for a line of information rows.
    description: one sentence: what is compared with what.
  """

  id: str
  title: str
  run: Callable[[Context, Mapping[str, float]], list[Check]]
  tolerances: Mapping[str, float]
  description: str
  titled: bool = True

  def __call__(self, ctx: Context) -> list[Check]:
    return self.run(ctx, self.tolerances)


def _group(id_, title, run, tolerances, description, **kw) -> CheckGroup:
  # read-only, so that no caller can loosen a tolerance for everyone
  return CheckGroup(id_, title, run, types.MappingProxyType(dict(tolerances)), description, **kw)


REGISTRY: tuple[CheckGroup, ...] = (
  _group(
    "1",
    "mass properties",
    mass_properties,
    {"exact": TOL_EXACT},
    "the compiled MuJoCo bodies, the motor constants and the mass matrix projected on "
    "the rolling constraint equal the analytic model's",
  ),
  _group(
    "2",
    "contact-free twin",
    twin_maps,
    {"fd": TOL_TWIN, "exact": TOL_EXACT},
    "the twin's one-step A, B from mjd_transitionFD equal the analytic model stepped by "
    "the same integrator; its mass matrix equals D(q) at several pitch angles",
  ),
  _group(
    "3",
    "linearisation at upright",
    linearization,
    {"linear": TOL_LINEAR},
    "continuous-time eigenvalues of the sagittal and yaw modes of the contact model, and "
    "its map over one control period reduced to the six analytic states, against the "
    "analytic linear model",
  ),
  _group(
    "4",
    "trajectories",
    closed_loop,
    {"psi": TOL_PSI, "peak": TOL_PEAK, "absent": TOL_ABSENT},
    "closed-loop runs, MuJoCo against the analytic model integrated by DOP853 under the "
    "same controller and held voltages: tilt with LQR, the paper's pulse with LQR and "
    "MPC, driving while turning",
    titled=False,
  ),
  _group(
    "5",
    "motor backends",
    backends,
    {"backend": TOL_BACKEND},
    "the affine, callback and native dcmotor backends give the same trajectories",
  ),
  _group(
    "6",
    "fidelity target",
    fidelity,
    {"psi": TOL_PSI, "peak": TOL_PEAK},
    "the simulation settings meet the fidelity target on the tilt and pulse cases; the cost of one mj_step",
  ),
  _group(
    "7",
    "overlay plots",
    overlay_plots,
    {},
    "PNG overlays of each trajectory case, MuJoCo on the analytic model",
  ),
  _group(
    "8",
    "pitch estimation",
    pitch_estimation,
    {"rms": TOL_PSI_EST_RMS, "max": TOL_PSI_EST_MAX},
    "the Kalman filter on the analytic model, fed MuJoCo's encoders and gyro through the "
    "nxt sensing profile, against MuJoCo's pitch while the LQR drives the pulse case",
  ),
)


def entry(id_: str) -> CheckGroup | None:
  """The registry entry with this id (None if there is none)."""
  return next((g for g in REGISTRY if g.id == id_), None)


def select(lines: Iterable[str] | None = None, *, name: str = "lines") -> list[CheckGroup]:
  """The registry entries with these ids, in table order (None: all).

  An unknown id raises InputError naming ``name``.
  """
  if lines is None:
    return list(REGISTRY)
  wanted = {choice(name, str(x), [g.id for g in REGISTRY]) for x in lines}
  return [g for g in REGISTRY if g.id in wanted]
