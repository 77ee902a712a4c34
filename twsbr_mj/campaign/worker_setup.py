"""Dask preload for the workers of the local cluster ``twsbr campaign`` starts.

Ctrl-C in a terminal reaches every process of the group, the local workers
too. The driver owns the interrupt: it stops submitting, writes the rows
that arrived and closes the cluster (:func:`twsbr_mj.campaign.engine.run`).
So its workers ignore SIGINT instead of dying mid-task with a traceback each.
Workers of a cluster you started yourself are left as you started them.
"""

from __future__ import annotations

import signal


def dask_setup(worker) -> None:  # noqa: ARG001 - the preload protocol passes the worker
  signal.signal(signal.SIGINT, signal.SIG_IGN)
