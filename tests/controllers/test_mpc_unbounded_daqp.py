"""An MPC without any bound solved by DAQP (solver="daqp").

DAQP then gets a QP without constraint rows, whose minimiser is the closed
form -P^-1 q: the DAQP run must give the closed form's inputs (solver
"auto") to solver precision, and OSQP's within OSQP's tolerance, over a
whole closed-loop run, on both formulations.

The scenario: the discretised linear model x+ = Ad x + Bd u from a 0.1 rad
tilt, tracking a wheel-angle step of 1 rad from period 5, 60 periods.

Tolerances: DAQP factors P (LDL') and the closed form solves it by LU; both
are backward stable, so they differ by about cond(P) eps |u|: cond is
5.5e4 (velocity, p = 10, m = 2) and about 6.5 (prestabilised), eps 2.2e-16,
|u| a few volts: 1e-10 V at most per period; the closed loop is stable and
contracts such differences. 1e-8 V leaves two orders of margin. OSQP stops
at eps_abs = eps_rel = 1e-7 in its preconditioned variables, so its inputs
are compared at 1e-4 V.
"""

from __future__ import annotations

import numpy as np
import pytest

from twsbr_mj.controllers.base import ControlStatus
from twsbr_mj.controllers.mpc import MPCController
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

P = RobotParams()
TS = 0.1
PERIODS = 60
EXACT_TOL = 1e-8  # V: DAQP against the closed form (module docstring)
OSQP_TOL = 1e-4  # V: OSQP against either
FORMULATIONS = [dict(formulation="velocity"), dict(formulation="prestabilised", p=30, m=30)]


def _run(**options) -> np.ndarray:
  """The inputs (PERIODS, 2) of the closed loop on the linear model."""
  c = MPCController(P, **options)
  Ad, Bd = c.Ad, c.Bd
  x = np.zeros(analytic.NX)
  x[1] = 0.1  # psi: the initial tilt
  us = []
  for k in range(PERIODS):
    ref = np.zeros((c.preview + 1, analytic.NY))
    ref[:, 0] = [1.0 if k + i >= 5 else 0.0 for i in range(c.preview + 1)]
    u, info = c(k * TS, x, ref)
    assert info.status in (ControlStatus.OK, ControlStatus.INACCURATE), (k, info)
    us.append(np.array(u))
    x = Ad @ x + Bd @ u
  return np.array(us)


@pytest.mark.parametrize("options", FORMULATIONS, ids=lambda o: o["formulation"])
def test_daqp_without_bounds_gives_the_closed_form(options):
  closed = _run(**options)  # solver "auto": the closed form
  daqp = _run(solver="daqp", **options)
  osqp = _run(solver="osqp", **options)
  assert np.abs(closed).max() > 0.5  # the run does something
  np.testing.assert_allclose(daqp, closed, rtol=0, atol=EXACT_TOL)
  np.testing.assert_allclose(osqp, closed, rtol=0, atol=OSQP_TOL)
  np.testing.assert_allclose(osqp, daqp, rtol=0, atol=OSQP_TOL)


@pytest.mark.parametrize("formulation", ["velocity", "prestabilised"])
def test_the_cli_runs_an_unbounded_mpc_on_daqp(formulation, cli_run):
  import json

  argv = ["run", "--controller", "mpc", "--scenario", "tilt", "--json", "--formulation", formulation]
  code, out, err = cli_run([*argv, "--solver", "daqp"])
  assert code == 0, err
  daqp = json.loads(out)
  assert daqp["status"] == "completed", daqp
  code, out, err = cli_run(argv)
  assert code == 0, err
  closed = json.loads(out)
  assert daqp["max_abs_u"] == pytest.approx(closed["max_abs_u"], abs=1e-6)
  assert daqp["rms_theta"] == pytest.approx(closed["rms_theta"], abs=1e-6)
