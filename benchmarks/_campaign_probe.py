"""Functions that benchmarks.campaign_scaling runs on Dask workers.

Standard library only at module level: unpickling one of these on a fresh
worker imports this module, and must not import what the probe measures.
"""

from __future__ import annotations

import os
import time

BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def blas_env() -> dict:
  """The worker's BLAS thread settings (None: unset)."""
  return {k: os.environ.get(k) for k in BLAS_ENV}


def episode_imports() -> float:
  """Seconds to import what a fresh worker's first campaign task imports:
  the task function's module, then what run_episode imports."""
  t0 = time.perf_counter()
  from twsbr_mj.campaign import episode  # noqa: F401 - unpickling run_batch
  from twsbr_mj.controllers import catalog  # noqa: F401
  from twsbr_mj.robot.mjmodel import RobotModel  # noqa: F401
  from twsbr_mj.sim import runner as sim  # noqa: F401 - run_episode's imports

  return time.perf_counter() - t0


def noop(i: int) -> int:
  return i
