"""The controllers through the NXT's sensors, an estimator and a delay.

For the LQR and the paper-preset MPC (p = 10, m = 2, |u| <= 5 V) on ``tilt``,
``pulse`` and paper case 1, on MuJoCo, each with: ideal sensing (the exact
state), ``nxt`` sensing with the Kalman filter, ``nxt`` with the
complementary filter, and a computation delay of 0.02 s and of one whole
period (0.1 s) with ideal and with nxt + KF sensing. Prints status, max|psi|,
RMS e_theta, RMS e_phi and the pitch estimation error (RMS and max at the
control instants after 1 s), the estimation error of LQR on ``pulse`` over
seeds 0..4, and the Kalman filter's process-noise setting (``accel_noise``)
against the estimation error on ``pulse`` and ``push``. The README's
*Sensing* tables and docs/sensing.md are this output.

``python -m benchmarks.sensing [--smoke]``
"""

from __future__ import annotations

import sys

import numpy as np

from benchmarks import _harness
from twsbr_mj import estimators, sensing
from twsbr_mj.controllers.lqr import LQRController
from twsbr_mj.controllers.mpc import MPCController
from twsbr_mj.core.tables import format_table
from twsbr_mj.paper.study import CASES, metric_options
from twsbr_mj.robot.mjmodel import RobotModel
from twsbr_mj.sensing.quality import estimation_error, loop_label
from twsbr_mj.sim import runner as sim
from twsbr_mj.sim import scenarios

NAME = "sensing"
DELAYS = (0.02, 0.1)
SEEDS = range(5)
ACCEL_NOISES = (0.1, 0.5, 2.0)  # rad/s^2/sqrt(Hz): the KF's process noise, default 0.5


def loops(params) -> list[dict]:
  """The sensing loops compared (keyword arguments of sim.run)."""
  nxt = sensing.load("nxt")
  kf = lambda: estimators.make("kf", params, nxt)  # noqa: E731
  out = [
    {},
    {"sensing": nxt, "estimator": kf(), "seed": 0},
    {"sensing": nxt, "estimator": estimators.make("complementary", params, nxt), "seed": 0},
  ]
  for d in DELAYS:
    out += [{"delay": d}, {"sensing": nxt, "estimator": kf(), "seed": 0, "delay": d}]
  return out


def controllers(params):
  return [
    ("LQR", lambda: LQRController(params)),
    ("MPC (paper, |u|<=5V)", lambda: MPCController(params, **_harness.paper_mpc_settings())),
  ]


def one(robot, make, scenario, loop) -> dict:
  ctrl = make()
  rec = sim.run(robot, ctrl, scenario, metrics=metric_options(ctrl), **loop)
  m = rec.metrics()
  row = {
    "status": m["status"] if m["status"] != "fell" else f"fell {m['end_time']:.2f}s",
    "max_abs_psi": m["max_abs_psi"],
    "max_abs_u_cmd": m["max_abs_u_cmd"],
  }
  if m["status"] == "completed":
    row.update(rms_theta=m["rms_theta"], rms_phi=m["rms_phi"])
  row.update(estimation_error(rec))
  return row


def run(*, smoke: bool) -> dict:
  robot = RobotModel()
  params = robot.params
  scs = (
    [scenarios.load("tilt")] if smoke else [scenarios.load("tilt"), scenarios.load("pulse"), CASES["case1"]]
  )
  ls = loops(params)[:2] if smoke else loops(params)
  rows = []
  for cname, make in controllers(params)[:1] if smoke else controllers(params):
    for sc in scs:
      for loop in ls:
        row = {"controller": cname, "scenario": sc.name, "loop": loop_label(loop) if loop else "ideal"}
        row.update(one(robot, make, sc, loop))
        rows.append(row)
  table = format_table(
    rows,
    [
      ("controller", "controller", "s"),
      ("scenario", "scenario", "s"),
      ("loop", "sensing", "s"),
      ("status", "status", "s"),
      ("max_abs_psi", "max|psi| [rad]", ".4f"),
      ("max_abs_u_cmd", "max|u_cmd| [V]", ".2f"),
      ("rms_theta", "RMS e_th [rad]", ".3f"),
      ("rms_phi", "RMS e_phi [rad]", ".3f"),
      ("psi_est_rms", "psi est. RMS [rad]", ".2e"),
      ("psi_est_max", "psi est. max [rad]", ".2e"),
    ],
  )
  seeds = []
  if not smoke:
    nxt = sensing.load("nxt")
    for est in ("kf", "complementary"):
      for s in SEEDS:
        e = one(
          robot,
          lambda: LQRController(params),
          scenarios.load("pulse"),
          {"sensing": nxt, "estimator": estimators.make(est, params, nxt), "seed": s},
        )
        seeds.append({"estimator": est, "seed": s, **e})
      rms = np.array([r["psi_est_rms"] for r in seeds if r["estimator"] == est])
      mx = np.array([r["psi_est_max"] for r in seeds if r["estimator"] == est])
      table += (
        f"\nLQR on pulse, nxt + {est}, seeds {SEEDS.start}..{SEEDS.stop - 1}: pitch "
        f"estimation error RMS {rms.min():.2e}..{rms.max():.2e} rad (median "
        f"{np.median(rms):.2e}), max {mx.min():.2e}..{mx.max():.2e} rad"
      )
  tuning = []
  if not smoke:
    from twsbr_mj.estimators.kalman import KalmanFilter

    nxt = sensing.load("nxt")
    for q in ACCEL_NOISES:
      kf = KalmanFilter(params, nxt, accel_noise=q)
      row = {"accel_noise": q, "tau_s": kf.bias_time_constant()}
      for sname in ("pulse", "push"):
        e = one(
          robot,
          lambda: LQRController(params),
          scenarios.load(sname),
          {"sensing": nxt, "estimator": kf, "seed": 0},
        )
        row.update(
          {f"{sname}_status": e["status"], f"{sname}_rms": e["psi_est_rms"], f"{sname}_max": e["psi_est_max"]}
        )
      tuning.append(row)
    table += "\n\nKalman filter process noise (LQR, nxt, seed 0; pitch estimation error after 1 s):\n"
    table += format_table(
      tuning,
      [
        ("accel_noise", "accel_noise [rad/s^2/sqrt(Hz)]", "g"),
        ("tau_s", "offset tau [s]", ".2f"),
        ("pulse_rms", "pulse RMS [rad]", ".2e"),
        ("pulse_max", "pulse max [rad]", ".2e"),
        ("push_rms", "push RMS [rad]", ".2e"),
        ("push_max", "push max [rad]", ".2e"),
      ],
    )
  kf = estimators.make("kf", params, sensing.load("nxt"))
  table += f"\nKalman filter: gyro offset time constant {kf.bias_time_constant():.2f} s"
  return {
    "rows": rows,
    "seeds": seeds,
    "tuning": tuning,
    "bias_time_constant_s": kf.bias_time_constant(),
    "table": table,
  }


if __name__ == "__main__":
  sys.exit(_harness.main(NAME, run))
