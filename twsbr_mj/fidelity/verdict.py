"""A robot's fidelity verdict from the cheap checks, for every campaign row.

A campaign compares controllers on robots it samples; where the plant
differs from the model the controllers are designed on, a fall may be the
plant's, not the controller's. :func:`verdict` runs, on one robot, the two
cheapest checks of ``twsbr validate``: the eigenvalues at upright (lines 3a,
3b) and a short trajectory (the tilt recovery of line 4a, cut to
:data:`QUICK_TILT_S`), against the same tolerances. About 60 ms per robot;
the campaign engine computes it once per robot and worker
(:func:`cached_verdict`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import TYPE_CHECKING, cast

from twsbr_mj.fidelity.checks import TOL_LINEAR, TOL_PSI, eigenvalue_errors
from twsbr_mj.robot.mjmodel import RobotModel, SimOptions
from twsbr_mj.robot.params import RobotParams

if TYPE_CHECKING:
  from twsbr_mj.controllers.base import Controller

QUICK_TILT_S = 1.0  # s: the first second of the tilt recovery holds its largest pitch error
# the analytic reference's tolerances: validate's 1e-10 costs 4x more for figures that
# differ by < 1e-7 rad, three decades below TOL_PSI (test_verdict_agrees_with_validate)
REFERENCE_RTOL, REFERENCE_ATOL = 1e-7, 1e-9


@dataclasses.dataclass(frozen=True)
class Verdict:
  """The cheap checks on one robot.

  Attributes:
    eig_rel: the largest relative eigenvalue difference, sagittal and yaw (3a, 3b).
    psi_rad: max |dpsi| [rad] of the first :data:`QUICK_TILT_S` of the tilt
      recovery with LQR (4a), MuJoCo against the analytic model.
    ok: both within validate's tolerances (TOL_LINEAR, TOL_PSI) and both runs
      completed.
  """

  eig_rel: float
  psi_rad: float
  ok: bool


def verdict(params: RobotParams, options: SimOptions | None = None) -> Verdict:
  """:class:`Verdict` of the MuJoCo robot of ``params`` (and ``options``)
  against the analytic model of the same parameters."""
  from twsbr_mj.fidelity.trajectories import case_by_key, compare_episodes
  from twsbr_mj.sim import runner as sim
  from twsbr_mj.sim.plants import AnalyticPlant

  robot = RobotModel(params, options)
  _, _, errs = eigenvalue_errors(robot, params)
  case = case_by_key("4a")
  short = dataclasses.replace(case, scenario=dataclasses.replace(case.scenario, duration=QUICK_TILT_S))
  assert short.make_controller is not None  # the LQR is always available
  controller = cast("Controller", short.make_controller(params))
  em = sim.run(robot, controller, short.scenario)
  plant = AnalyticPlant(params, robot.timestep, rtol=REFERENCE_RTOL, atol=REFERENCE_ATOL)
  result = compare_episodes(short, em, sim.run(robot, controller, short.scenario, plant=plant))
  eig, psi = float(max(errs)), float(result.error[1])
  return Verdict(eig, psi, not result.status and eig <= TOL_LINEAR and psi <= TOL_PSI)


@functools.lru_cache(maxsize=512)
def cached_verdict(params: RobotParams, options: SimOptions | None = None) -> Verdict:
  """:func:`verdict`, remembered per (params, options) in this process (a
  campaign worker sees each robot once per controller and scenario)."""
  return verdict(params, options)
