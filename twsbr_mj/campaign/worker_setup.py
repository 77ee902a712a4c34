"""Dask preload for the workers of the local cluster ``twsbr campaign`` starts.

Ctrl-C in a terminal reaches every process of the group, the local workers
too. The driver owns the interrupt: it stops submitting, writes the rows
that arrived and closes the cluster (:func:`twsbr_mj.campaign.engine.run`).
So its workers ignore SIGINT instead of dying mid-task with a traceback each.

An episode draws nothing, so a worker imports MuJoCo without OpenGL
(``MUJOCO_GL=disable`` unless the environment chose a backend): with it on,
``import mujoco`` imports glfw, which starts a Python subprocess to read its
library's version (~50-80 ms of a worker's start, issue 24).

Workers of a cluster you started yourself are left as you started them.
"""

from __future__ import annotations

import os
import signal
import sys


def dask_setup(worker) -> None:  # noqa: ARG001 - the preload protocol passes the worker
  signal.signal(signal.SIGINT, signal.SIG_IGN)
  if "mujoco" not in sys.modules:  # read by MuJoCo's import only
    os.environ.setdefault("MUJOCO_GL", "disable")
