"""The campaign rows' fidelity verdict: validate's cheap checks, on one robot.

Held to ``twsbr validate`` itself: its eigenvalue error is lines 3a/3b's, its
pitch error that of line 4a (whose largest error falls in the first second,
for the nominal robot and the box's worst corner), and its verdict fails the
corner validate fails: under the previous physics default (implicitfast at
0.5 ms, pyramidal cone), which the current one (RK4 at 2 ms, elliptic cone)
passes.
"""

import pytest

from twsbr_mj.fidelity.validate import validate
from twsbr_mj.fidelity.verdict import cached_verdict, verdict
from twsbr_mj.robot.mjmodel import SimOptions
from twsbr_mj.robot.params import RobotParams

CORNER = {"M": 0.48, "H": 0.1728, "R_m": 5.352, "K_t": 0.3804, "R": 0.032, "m": 0.024}  # -+-+--
PREVIOUS = SimOptions(
  integrator="implicitfast", timestep=0.0005, contact_timeconst=0.001, contact_cone="pyramidal"
)


@pytest.mark.slow  # validate's lines 3 and 4 on three robots
@pytest.mark.parametrize(
  "values, options, ok",
  [({}, None, True), (CORNER, None, True), (CORNER, PREVIOUS, False)],
  ids=["nominal", "corner", "corner-previous-default"],
)
def test_verdict_agrees_with_validate(values, options, ok):
  p = RobotParams().replace(**values)
  v = verdict(p, options)
  report = {c.id: c for c in validate(params=p, options=options, out=None, lines=["3", "4"]).checks}
  assert v.eig_rel == max(report["3a"].value, report["3b"].value)
  assert v.psi_rad == pytest.approx(report["4a.psi"].value, abs=1e-7)
  assert v.ok is ok
  assert (report["3a"].status, report["3b"].status, report["4a.psi"].status) != ("pass",) * 3 or ok


def test_cached_verdict_is_computed_once_per_robot():
  p = RobotParams().replace(M=0.55)
  cached_verdict.cache_clear()
  a = cached_verdict(p)
  b = cached_verdict(RobotParams().replace(M=0.55))
  assert a is b and cached_verdict.cache_info().misses == 1
