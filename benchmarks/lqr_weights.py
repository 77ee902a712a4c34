"""Why q_psi = 1: the LQR pitch weight barely matters at r = 1e3.

For q_psi from 0 to 1e5 (Q = diag(800, q_psi, 1, 1, 1e4, 1), R = 1e3 I) prints
the continuous-design gains (the paper printed K_theta ~ -0.632, K_phi ~ -2.2),
the tilt recovery time on MuJoCo and the pulse scenario's figures for the
discrete (dlqr) design. ``python -m benchmarks.lqr_weights``
"""

from __future__ import annotations

import sys

import numpy as np

from benchmarks import _harness
from twsbr_mj.controllers import lqr
from twsbr_mj.core.tables import format_table
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

NAME = "lqr_weights"


def recovery_time(ep, band: float = 1e-3) -> float:
  """First time after which |psi| stays below ``band`` [s] (inf if never)."""
  outside = np.flatnonzero(np.abs(ep.x[:, 1]) > band)
  if outside.size == 0:
    return 0.0
  return float(ep.t[outside[-1] + 1]) if outside[-1] + 1 < ep.t.size else float("inf")


def run(*, smoke: bool) -> dict:
  robot = RobotModel()
  q_psis = [0.0, 1.0, 1e4] if smoke else [0.0, 1.0, 10.0, 100.0, 1e3, 1e4, 1e5]
  rows = []
  for q_psi in q_psis:
    Q = list(lqr.DEFAULT_Q_DIAG)
    Q[1] = q_psi
    cont = lqr.design_lqr(robot.params, Q=Q, continuous=True)
    ctrl = lqr.LQRController(robot.params, Q=Q)
    tilt = sim.run(robot, ctrl, scenarios.BUILTIN["tilt"])
    pulse = sim.run(robot, ctrl, scenarios.BUILTIN["pulse"]).metrics()
    rows.append(
      {
        "q_psi": q_psi,
        "Kc_theta": cont.K[0, 0],
        "Kc_phi": cont.K[0, 4],
        "tilt_recovery_s": recovery_time(tilt),
        "tilt_max_u": tilt.metrics()["max_abs_u"],
        "pulse_max_psi": pulse["max_abs_psi"],
        "pulse_max_u": pulse["max_abs_u"],
        "pulse_rms_theta": pulse["rms_theta"],
        "closed_loop_radius": float(np.abs(ctrl.design.E).max()),
      }
    )
  table = format_table(
    rows,
    [
      ("q_psi", "q_psi", "g"),
      ("Kc_theta", "Kc_theta", ".3f"),
      ("Kc_phi", "Kc_phi", ".3f"),
      ("tilt_recovery_s", "tilt |psi|<1e-3 [s]", ".3f"),
      ("tilt_max_u", "tilt max|u| [V]", ".2f"),
      ("pulse_max_psi", "pulse max|psi| [rad]", ".4f"),
      ("pulse_max_u", "pulse max|u| [V]", ".2f"),
      ("pulse_rms_theta", "pulse rms e_theta", ".3f"),
      ("closed_loop_radius", "max|eig| (dlqr)", ".3f"),
    ],
  )
  return {"rows": rows, "table": table}


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
