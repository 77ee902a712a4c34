"""Closed-loop trajectory cases: MuJoCo against the analytic model, same controller.

Each :class:`Case` is a scenario and a controller factory. :func:`run_case`
runs it on the MuJoCo robot and on the analytic model integrated accurately
(DOP853, rtol 1e-10) under the same controller object and held voltages, and
:func:`compare_episodes` turns the two runs into the figures ``twsbr
validate`` (lines 4-7) and ``benchmarks.fidelity`` judge: the largest
difference and the peak of theta, psi and phi.

:func:`compare_episodes` and :func:`max_difference` are the only code of the
validation that reads run records (:class:`twsbr_mj.sim.record.RunRecord`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from twsbr_mj.controllers.base import DEFAULT_TS
from twsbr_mj.controllers.diffdrive import DifferentialDrive
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.robot import analytic
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios
from twsbr_mj.sim.plants import AnalyticPlant
from twsbr_mj.sim.record import RunRecord

CONTROL_PERIOD = DEFAULT_TS  # s, the paper's Ts
TURN_AMPLITUDE = 5.0  # V on each wheel, opposite signs
TURN_FREQUENCY = 2.0  # rad/s


@dataclasses.dataclass(frozen=True)
class Case:
  """A trajectory case: a scenario and a controller factory.

  Attributes:
    key: the row prefix in the table, e.g. "4a", "4b.lqr".
    name: what the case is, for people.
    scenario: what the robot is asked to do.
    make_controller: RobotParams -> a fresh controller (None: not available).
    unavailable: why the controller cannot be built (then make_controller is None).
    fidelity: the case counts for the fidelity target of the simulation
      settings (validate line 6, ``benchmarks.fidelity``).
  """

  key: str
  name: str
  scenario: scenarios.Scenario
  make_controller: Callable[[RobotParams], object] | None
  unavailable: str = ""
  fidelity: bool = False


def _mpc_factory():
  # MPC needs OSQP; without it the case is reported as not available, not failed
  try:
    from twsbr_mj.controllers.mpc import MPCController
  except ImportError as e:
    return None, f"twsbr_mj.controllers.mpc is not importable ({e})"
  return (lambda p: MPCController(p, Ts=CONTROL_PERIOD)), ""


TURN_SCENARIO = scenarios.Scenario(
  name="drive_turn",
  duration=5.0,
  references=(scenarios.Reference(signal="position", shape="step", amplitude=0.2, start=0.5),),
  description="drive 0.2 m forward from t = 0.5 s while a differential voltage "
  f"+-{TURN_AMPLITUDE:g} sin({TURN_FREQUENCY:g} t) V turns the robot",
)


def trajectory_cases() -> list[Case]:
  """(a) tilt + LQR, (b) pulse + LQR and + MPC, (c) driving while turning.

  (a) and (b) are the fidelity cases; (c) is where the non-holonomic terms
  matter (psi, theta' and phi' non-zero together).
  """
  lqr = lambda p: LQRController(p, Ts=CONTROL_PERIOD)  # noqa: E731
  mpc, why = _mpc_factory()
  turning = lambda p: DifferentialDrive(  # noqa: E731
    LQRController(p, Ts=CONTROL_PERIOD), amplitude=TURN_AMPLITUDE, frequency=TURN_FREQUENCY
  )
  return [
    Case("4a", "tilt recovery, LQR", scenarios.BUILTIN["tilt"], lqr, fidelity=True),
    Case("4b.lqr", "paper pulse, LQR", scenarios.BUILTIN["pulse"], lqr, fidelity=True),
    Case("4b.mpc", "paper pulse, MPC", scenarios.BUILTIN["pulse"], mpc, why, fidelity=True),
    Case("4c", "driving while turning, LQR + differential", TURN_SCENARIO, turning),
  ]


def case_by_key(key: str) -> Case:
  """The case of :func:`trajectory_cases` with this key (KeyError if none)."""
  for c in trajectory_cases():
    if c.key == key:
      return c
  raise KeyError(key)


@dataclasses.dataclass
class CaseResult:
  case: Case
  t: np.ndarray  # (n,) common time grid [s]
  x_mujoco: np.ndarray  # (n, 6)
  x_analytic: np.ndarray  # (n, 6)
  status: str  # "" if both runs completed, else what went wrong
  error: np.ndarray  # (3,) max |d theta|, |d psi|, |d phi| [rad]
  peak: np.ndarray  # (3,) max |theta|, |psi|, |phi| of the analytic run [rad]


def run_case(
  case: Case, robot: RobotModel, ap: RobotParams, *, reference: RunRecord | None = None
) -> CaseResult:
  """Run ``case`` on the MuJoCo robot and on the analytic model of ``ap``.

  ``reference``: an analytic run of the case already made (the benchmark
  reuses one across settings).
  """
  controller = case.make_controller(robot.params)
  em = sim.run(robot, controller, case.scenario)
  if reference is None:
    reference = sim.run(robot, controller, case.scenario, plant=AnalyticPlant(ap, robot.timestep))
  return compare_episodes(case, em, reference)


# --- the figures of a run: the only readers of RunRecord here ---------------


def compare_episodes(case: Case, em: RunRecord, ea: RunRecord) -> CaseResult:
  """Align two episodes on their common physics-rate time points and compare.

  The analytic episode ``ea`` may be sampled more finely than the MuJoCo one
  ``em`` (its step must divide the MuJoCo step).
  """
  ratio = em.dt / ea.dt
  k = int(round(ratio))
  if k < 1 or abs(k - ratio) > 1e-9 * ratio:
    raise ValueError(f"the MuJoCo step {em.dt!r} s is not a multiple of the analytic step {ea.dt!r} s")
  xa = ea.x[::k]
  n = min(xa.shape[0], em.x.shape[0])
  problems = [
    f"{kind} run {e.status.value}: {e.message}"
    for kind, e in (("MuJoCo", em), ("analytic", ea))
    if e.status is not sim.EpisodeStatus.COMPLETED
  ]
  t = em.t[:n]
  xm, xa = em.x[:n], xa[:n]
  idx = list(analytic.OUTPUT_INDEX)
  err = np.max(np.abs(xm[:, idx] - xa[:, idx]), axis=0)
  peak = np.max(np.abs(xa[:, idx]), axis=0)
  return CaseResult(case, t, xm, xa, "; ".join(problems), err, peak)


def max_difference(a: RunRecord, b: RunRecord) -> float:
  """max over time of |d theta|, |d psi|, |d phi| [rad] between two runs on the
  same time grid; inf if they have different lengths (one stopped early)."""
  idx = list(analytic.OUTPUT_INDEX)
  ya, yb = a.x[:, idx], b.x[:, idx]
  if ya.shape[0] != yb.shape[0]:
    return float("inf")
  return float(np.max(np.abs(ya - yb)))
