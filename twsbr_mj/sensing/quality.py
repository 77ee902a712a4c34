"""How well the estimate a controller saw matched the true state (from the record alone).

The controller sees ``rec.xc[k]`` at ``rec.tc[k]``; the true state at that
instant is physics row ``k * n_steps``. The figures are taken after a
settling window (the estimator starts from the prior; a gyro offset takes
about a second to be learnt, docs/sensing.md).
"""

from __future__ import annotations

import numpy as np

SETTLE = 1.0  # s: the estimation-error figures start here


def estimation_error(rec, *, settle: float = SETTLE) -> dict:
  """Pitch and full-state estimation errors at the control instants from
  ``settle`` [s] on: {"psi_est_rms", "psi_est_max", "psi_est_bias" (the mean
  of estimate - true) [rad], "dpsi_est_rms"
  [rad/s], "theta_est_rms" [rad], "samples"}; None values for an ideal run
  (the controller saw the state) or when no instant is past ``settle``."""
  keys = ("psi_est_rms", "psi_est_max", "psi_est_bias", "dpsi_est_rms", "theta_est_rms")
  if not rec.settings.n_meas:
    return {**{k: None for k in keys}, "samples": 0}
  n = rec.settings.n_steps
  k = np.arange(rec.n_ctrl)
  k = k[(k * n < rec.n_phys) & (rec.tc >= settle - 1e-9)]
  if k.size == 0:
    return {**{k_: None for k_ in keys}, "samples": 0}
  err = rec.xc[k] - rec.x[k * n]
  rms = np.sqrt(np.mean(err**2, axis=0))
  return {
    "psi_est_rms": float(rms[1]),
    "psi_est_max": float(np.abs(err[:, 1]).max()),
    "psi_est_bias": float(np.mean(err[:, 1])),
    "dpsi_est_rms": float(rms[3]),
    "theta_est_rms": float(rms[0]),
    "samples": int(k.size),
  }


def loop_label(loop: dict) -> str:
  """A short label of a run's sensing loop (the keyword arguments of
  :func:`twsbr_mj.sim.runner.run`): "nxt+kf", "nxt+complementary, delay 0.1 s", "ideal, delay 0.02 s"."""
  profile, est, delay = loop.get("sensing"), loop.get("estimator"), loop.get("delay", 0.0)
  name = "ideal" if profile is None else profile.name
  if est is not None:
    name += "+" + str(getattr(est, "name", type(est).__name__))
  return name + (f", delay {delay:g} s" if delay else "")


ESTIMATION_COLUMNS = [
  ("label", "controller", "s"),
  ("plant", "plant", "s"),
  ("status", "status", "s"),
  ("psi_est_rms", "psi est. RMS [rad]", ".2e"),
  ("psi_est_max", "psi est. max [rad]", ".2e"),
  ("dpsi_est_rms", "dpsi est. RMS [rad/s]", ".2e"),
  ("theta_est_rms", "theta est. RMS [rad]", ".2e"),
]


def format_estimation_table(rows: list[dict]) -> str:
  """The estimation errors of bench rows (after the :data:`SETTLE` window)."""
  from twsbr_mj.core.tables import format_table

  return f"estimation error at the control instants after {SETTLE:g} s:\n" + format_table(
    rows, ESTIMATION_COLUMNS
  )
