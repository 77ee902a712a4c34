"""The MPC's memory estimate (twsbr_mj.controllers.mpc_memory) against what
the controller actually allocates, and the refusal of a horizon too long
for it: one line with the size, the limit and the remedy, before any work.

Measured: tracemalloc's peak while MPCController is built (NumPy's arrays:
the prediction, the condensed QPs, the solver's data maps). The estimate
also counts the solvers' C workspaces, which tracemalloc does not see; they
are small beside the dense QP data at these sizes. The horizons are long
enough (p >= 100) for the quadratic terms to dominate the fixed overhead.
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
import pytest

from twsbr_mj.controllers.mpc import MPCController
from twsbr_mj.controllers.mpc_settings import MPCSettings
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

P = RobotParams()
# the estimate is within this factor of the measured peak (it came within
# 0.95..1.2 at p = 400 on every case below)
FACTOR = 1.5
# the velocity form is refused by the conditioning guard beyond p ~ 20 with
# the robot's unstable model; its memory depends on the shapes only, so the
# measurement uses a stable model of the same size
_STABLE = (0.5 * np.eye(analytic.NX), analytic.discretize(P, 0.1)[1])

CASES = [
  dict(p=150, m=2),
  dict(p=150, m=150),
  dict(p=120, m=40, u_limit=5.0, du_limit=1.0, psi_limit=0.3),
  dict(p=120, m=40, u_limit=5.0, psi_limit=0.3, solver="osqp"),
  dict(p=150, m=150, formulation="prestabilised"),
  dict(p=150, m=20, formulation="prestabilised"),
  dict(p=120, m=120, formulation="prestabilised", u_limit=5.0, du_limit=1.0, solver="osqp"),
  dict(p=100, m=100, formulation="prestabilised", u_limit=5.0, du_limit=1.0, psi_limit=0.3),
]


def _measured_peak(**options) -> int:
  if options.get("formulation", "velocity") == "velocity":
    options["model"] = _STABLE
  MPCController(P, u_limit=5.0, psi_limit=0.3, solver=options.get("solver", "auto"))  # warm caches
  tracemalloc.start()
  try:
    MPCController(P, max_condition=1e300, **options)
    return tracemalloc.get_traced_memory()[1]
  finally:
    tracemalloc.stop()


@pytest.mark.parametrize("options", CASES, ids=lambda o: "-".join(f"{k}={v}" for k, v in o.items()))
def test_the_estimate_is_within_a_factor_of_the_measured_peak(options):
  estimated = MPCSettings(**options).memory_estimate().peak
  measured = _measured_peak(**options)
  assert measured / FACTOR <= estimated <= measured * FACTOR, (estimated, measured)


def test_the_estimate_grows_with_the_square_of_the_horizon():
  small = MPCSettings(p=1000, m=1000, formulation="prestabilised").memory_estimate().peak
  large = MPCSettings(p=2000, m=2000, formulation="prestabilised", max_memory=2**40).memory_estimate().peak
  assert 3.5 < large / small < 4.5


def test_the_default_limit_admits_the_usual_horizons():
  MPCSettings()  # the paper's p = 10, m = 2
  MPCSettings(p=30, m=30, formulation="prestabilised")
  MPCSettings(p=1000, m=1000, formulation="prestabilised")  # about 0.8 GiB


@pytest.mark.parametrize("formulation", ["velocity", "prestabilised"])
def test_a_horizon_too_long_is_refused_by_the_settings_before_any_work(formulation):
  t = time.perf_counter()
  with pytest.raises(InputError) as e:
    MPCSettings(p=10000, m=10000, formulation=formulation)
  assert time.perf_counter() - t < 1.0
  msg = str(e.value)
  assert "\n" not in msg and "p = 10000" in msg and "GiB" in msg and "--horizon" in msg
  # the limit is a setting
  with pytest.raises(InputError, match="limit 0.25 GiB"):
    MPCSettings(p=1000, m=1000, formulation=formulation, max_memory=2**28)


@pytest.mark.parametrize(
  "extra",
  [
    ["--formulation", "velocity"],
    ["--formulation", "velocity", "--control-horizon", "10000"],
    ["--formulation", "prestabilised"],
  ],
)
def test_the_cli_refuses_horizon_10000_with_one_line(extra, cli_run):
  t = time.perf_counter()
  code, out, err = cli_run(["run", "--controller", "mpc", "--scenario", "tilt", "--horizon", "10000", *extra])
  elapsed = time.perf_counter() - t
  assert code == 2, err
  assert "Traceback" not in err and out == ""
  lines = err.strip().splitlines()
  assert len(lines) == 1, err
  assert "p = 10000" in lines[0] and "GiB" in lines[0] and "--horizon" in lines[0]
  assert elapsed < 1.0
