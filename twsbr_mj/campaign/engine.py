"""The campaign driver on Dask distributed.

:func:`run` runs every episode of a spec that has no row yet in the output
folder, on a ``distributed.LocalCluster`` it starts (processes, one thread
each: ``--workers N``, default the machine's cores) or on an existing
cluster (``scheduler="tcp://host:port"``: any Dask deployment). Episodes go
in batches of consecutive indices, one task each (:func:`.episode.run_batch`;
the spec travels once per task as plain data); at most ``window`` tasks are
in flight, so the driver holds a bounded number of futures and rows
whatever the campaign's size. Rows are written as they arrive
(:class:`.dataset.RowWriter`).

Workers started by a Dask nanny (LocalCluster, ``dask worker``) get
OMP/MKL/OPENBLAS_NUM_THREADS=1 from Dask's ``distributed.nanny.pre-spawn-environ``
before NumPy loads: one core per worker, no BLAS oversubscription.

A worker that dies mid-task (killed, out of memory) loses nothing: the
scheduler reruns its tasks elsewhere. A task that kills every worker it
runs on (``distributed.scheduler.allowed-failures``) becomes rows with status
``error`` naming the failure, and the campaign goes on.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

from twsbr_mj.campaign import dataset
from twsbr_mj.campaign.episode import identity_row, run_batch
from twsbr_mj.campaign.factors import CampaignError
from twsbr_mj.campaign.spec import CampaignSpec

MIN_TASKS_PER_WORKER = 16  # (task_size) a task's share of a worker's work: at most 1/16
DEFAULT_BATCH = 12  # episodes per task, run in lock step (twsbr_mj.sim.lockstep): ~a robot's episodes
WINDOW_PER_WORKER = 4  # tasks in flight per worker thread: keeps every worker fed
POLL_SECONDS = 0.5  # how often a stop request is checked while tasks run
# The local cluster's workers run without Dask's statistical profiler (a stack
# sample of every task every 10 ms: CPU taken from the episodes on a small
# machine; benchmarks/campaign_scaling.py measures it). A cluster you start
# yourself keeps its own configuration.
LOCAL_WORKER_CONFIG = {"distributed.worker.profile.enabled": False}
CONNECT_TIMEOUT = "20s"  # --scheduler: how long the client tries to reach it
PROBE_SECONDS = 5.0


@dataclasses.dataclass
class Outcome:
  """What a campaign run did: ``status`` "complete" or "interrupted"."""

  status: str
  out: Path
  episodes: int  # in the campaign
  ran: int  # episodes run by this call
  skipped: int  # episodes that already had a row (resume)
  falls: int  # among those run now
  errors: int  # rows with status error/invalid among those run now
  wall_s: float  # this call, cluster start to last row written
  episode_s: float  # the summed wall time of the episodes run now
  workers: int
  tasks: int

  def as_dict(self) -> dict:
    d = dataclasses.asdict(self)
    d["out"] = str(self.out)
    return d


def task_size(preferred: int, n_todo: int, n_workers: int) -> int:
  """Episodes per task: ``preferred`` (the spec's, else :data:`DEFAULT_BATCH`),
  cut so that every worker gets at least :data:`MIN_TASKS_PER_WORKER` tasks
  (a short campaign in tasks of 12 ends on one worker's last task while the
  others wait). An explicit ``--batch`` is taken as it is."""
  return max(1, min(preferred, n_todo // (n_workers * MIN_TASKS_PER_WORKER)))


def batches(todo, size: int):
  """Consecutive runs of the indices ``todo`` (sorted), cut every ``size``
  (a generator: the driver holds only the tasks in flight)."""
  cur: list[int] = []
  for k in todo:
    k = int(k)
    if cur and (k != cur[-1] + 1 or len(cur) >= size):
      yield cur
      cur = []
    cur.append(k)
  if cur:
    yield cur


def _probe(scheduler: str) -> None:
  """A tcp:// address nobody listens on is refused at once (the client would
  retry for its whole timeout)."""
  from urllib.parse import urlsplit

  if not scheduler.startswith("tcp://"):
    return
  try:
    u = urlsplit(scheduler)
    host, port = u.hostname, u.port
  except ValueError:
    return  # the client names it
  if not host or port is None:
    return
  try:
    with socket.create_connection((host, port), timeout=PROBE_SECONDS):
      pass
  except ConnectionRefusedError as e:
    raise CampaignError(f"--scheduler {scheduler!r}: cannot connect: {e.strerror or e}") from None
  except OSError:
    pass  # a name that does not resolve, a filtered port: the client's timeout says it


def connect(scheduler: str):
  """A client of the Dask scheduler at ``scheduler``; CampaignError (one line)
  if it cannot be reached or is no address."""
  from distributed import Client

  _probe(scheduler)
  try:
    return Client(scheduler, timeout=CONNECT_TIMEOUT)
  except (OSError, ValueError, TypeError) as e:
    raise CampaignError(f"--scheduler {scheduler!r}: {' '.join(str(e).split())}") from None


def local_cluster(workers: int | None):
  """(client, cluster): a LocalCluster of ``workers`` processes (default: the
  cores), one thread each, started as `twsbr campaign` starts it."""
  from distributed import Client, LocalCluster

  n = workers or os.cpu_count() or 1
  import dask

  with warnings.catch_warnings(), dask.config.set(LOCAL_WORKER_CONFIG):
    # the scheduler's HTTP endpoint moves to a free port when 8787 is taken: not our concern
    warnings.filterwarnings("ignore", message="Port .* is already in use")
    cluster = LocalCluster(
      n_workers=n,
      threads_per_worker=1,
      processes=True,
      dashboard_address=None,
      silence_logs=logging.ERROR,
      preload=["twsbr_mj.campaign.worker_setup"],
    )
  return Client(cluster), cluster


def _failed_rows(spec: CampaignSpec, episodes, why: str) -> list[dict]:
  rows = [identity_row(spec, k) for k in episodes]
  for row in rows:
    row.update(status="error", message=why, worker="")
  return rows


def run(
  spec: CampaignSpec,
  out: Path,
  *,
  workers: int | None = None,
  scheduler: str | None = None,
  batch: int | None = None,
  on_progress: Callable[[int, int, int], None] | None = None,
  flush_seconds: float = 5.0,
  stop: Callable[[], bool] | None = None,
  on_start: Callable[[], None] | None = None,
  on_note: Callable[[str], None] | None = None,
) -> Outcome:
  """Run ``spec``'s missing episodes into ``out`` and finalise it.

  Args:
    workers: LocalCluster size (default: the machine's cores); not with
      ``scheduler``.
    scheduler: address of an existing Dask scheduler.
    batch: episodes per task (default :func:`task_size` of the spec's ``batch``,
      else of :data:`DEFAULT_BATCH`).
    on_progress: optional ``f(done, total, falls)``, called as rows arrive.
    flush_seconds: the longest a finished row waits in memory.
    stop: optional callable; once it returns True (checked as each task
      ends) no task is submitted, the rows that arrived are written and the
      run ends "interrupted" (:class:`twsbr_mj.sim.interrupt.StopOnSignal`).
      A task that fails after that is dropped, not written as an error
      (Ctrl-C reaches the local workers too): a rerun runs it.
    on_start: called once the folder is checked, the scheduler reached, the
      folder locked and repaired (:func:`.dataset.repair`), before any
      episode runs (the CLI's status line).
    on_note: where the one-line notes of the folder's repair go (a part set
      aside, duplicate rows dropped; :func:`.dataset.repair`); default stderr.

  One run per folder: the folder is locked for the whole run
  (:class:`.dataset.FolderLock`) and a second run is refused (CampaignError)
  naming the holder's pid and host, before it connects to anything.
  """
  t0 = time.perf_counter()
  out = Path(out)
  # nothing is written to the folder before these checks: a folder for another
  # spec, a folder another run holds, a scheduler that cannot be reached
  dataset.check_folder(out, spec)
  client = connect(scheduler) if scheduler else None
  cluster = None
  try:
    with dataset.FolderLock(out):
      outcome, client, cluster = _run_locked(
        spec, out, t0, client, workers, batch, on_progress, flush_seconds, stop, on_start, on_note
      )
      return outcome
  finally:
    _close(client, cluster)


def _note(line: str) -> None:
  print(line, file=sys.stderr, flush=True)


def _run_locked(spec, out, t0, client, workers, batch, on_progress, flush_seconds, stop, on_start, on_note):
  """:func:`run` once the folder is locked; returns (outcome, client, cluster)."""
  started = on_start or (lambda: None)
  dataset.open_folder(out, spec)
  dataset.clean_temporaries(out)
  total = spec.n_episodes
  cluster = None
  if dataset.is_complete(out):
    dataset.read_rows(out, columns=["episode"])  # a damaged episodes.parquet: one line naming it
    started()
    dataset.finalise(out, spec)  # removes parts a kill during the last removal left
    outcome = Outcome(
      status="complete",
      out=out,
      episodes=total,
      ran=0,
      skipped=total,
      falls=0,
      errors=0,
      wall_s=time.perf_counter() - t0,
      episode_s=0.0,
      workers=0,
      tasks=0,
    )
    return outcome, client, cluster
  notes = dataset.repair(out, spec)  # damaged parts set aside, duplicate rows dropped
  started()
  for line in notes:
    (on_note or _note)(line)
  mask = dataset.done_mask(out, total)
  writer = dataset.RowWriter(out, spec, flush_seconds=flush_seconds)
  writer.mark_done(mask)
  import numpy as np

  todo = np.flatnonzero(~mask)
  tally = _Tally(total=total, done=int(mask.sum()), on_progress=on_progress)
  tally.report()
  status, tasks, n_workers = "complete", None, 0
  try:
    if todo.size:
      if client is None:
        client, cluster = local_cluster(workers)
      n_workers = max(1, sum(client.nthreads().values()))
      tasks = _Tasks(client, spec)
      size = batch or task_size(spec.batch or DEFAULT_BATCH, todo.size, n_workers)
      status = _stream(tasks, batches(todo, size), writer, tally, n_workers, stop)
    if not writer.written.all():  # stopped between the last task and the next submission
      status = "interrupted"
  except KeyboardInterrupt:
    status = "interrupted"
  finally:
    writer.flush()
    _close(client, cluster)
    client = cluster = None
  if status == "complete":
    dataset.finalise(out, spec)
  outcome = Outcome(
    status=status,
    out=out,
    episodes=total,
    ran=tally.ran,
    skipped=int(mask.sum()),
    falls=tally.falls,
    errors=tally.errors,
    wall_s=time.perf_counter() - t0,
    episode_s=tally.episode_s,
    workers=n_workers,
    tasks=0 if tasks is None else tasks.submitted,
  )
  return outcome, client, cluster


@dataclasses.dataclass
class _Tally:
  """The rows written so far, for the outcome and the progress bar."""

  total: int
  done: int
  on_progress: Callable[[int, int, int], None] | None
  ran: int = 0
  falls: int = 0
  errors: int = 0
  episode_s: float = 0.0

  def add(self, rows: list[dict]) -> None:
    self.ran += len(rows)
    self.done += len(rows)
    for r in rows:
      self.falls += r["status"] == "fell"
      self.errors += r["status"] in ("error", "invalid")
      self.episode_s += r["wall_s"] if r["wall_s"] == r["wall_s"] else 0.0  # NaN: not timed
    self.report()

  def report(self) -> None:
    if self.on_progress:
      self.on_progress(self.done, self.total, self.falls)


class _Tasks:
  """Submits batches of episodes to the cluster and remembers which a future holds."""

  def __init__(self, client, spec: CampaignSpec):
    self.client, self.spec = client, spec
    self.identity, self.digest = spec.identity(), spec.digest()
    self.owner: dict = {}
    self.submitted = 0

  def submit(self, eps):
    self.submitted += 1
    key = f"twsbr-episodes-{self.digest}-{eps[0]}-{eps[-1]}"
    f = self.client.submit(run_batch, self.identity, self.digest, eps, pure=False, key=key)
    self.owner[f.key] = eps
    return f

  def rows(self, fut, *, stopping: bool) -> list[dict]:
    """The rows of a finished task; a task that killed its workers gives rows
    with the cause (none once a stop was asked: a rerun runs them)."""
    eps = self.owner.pop(fut.key)
    try:
      rows = fut.result()
    except Exception as e:  # noqa: BLE001 - a task that killed its workers: rows with the cause
      rows = [] if stopping else _failed_rows(self.spec, eps, f"task failed: {type(e).__name__}: {e}")
    fut.release()
    return rows


def _stream(tasks: _Tasks, pending, writer, tally: _Tally, n_workers: int, stop) -> str:
  """Keep WINDOW_PER_WORKER tasks per worker in flight until none is left or a
  stop is asked; write each task's rows as it ends. "complete" or "interrupted"."""
  from distributed import wait

  stopping = (lambda: False) if stop is None else stop
  inflight = {tasks.submit(eps) for eps in _take(pending, WINDOW_PER_WORKER * n_workers)}
  while inflight:
    if stopping():
      return "interrupted"
    try:  # a timeout, so that a stop request is seen while every worker is busy or gone
      finished, _ = wait(inflight, timeout=POLL_SECONDS, return_when="FIRST_COMPLETED")
    except TimeoutError:
      continue
    for fut in finished:
      inflight.discard(fut)
      tally.add(writer.add(tasks.rows(fut, stopping=stopping())))
      if stopping():
        continue
      nxt = next(pending, None)
      if nxt is not None:
        inflight.add(tasks.submit(nxt))
  return "complete"


def _close(client, cluster) -> None:
  """Close the client and the local cluster; after a stop or a lost scheduler
  closing may fail, and the rows are safe by then."""
  if client is None:
    return
  try:
    client.close(timeout=10)
  except Exception:  # noqa: BLE001 - the rows are written
    pass
  finally:
    if cluster is not None:
      try:
        cluster.close(timeout=10)
      except Exception:  # noqa: BLE001
        pass


def _take(it, n: int) -> list:
  out = []
  for _ in range(n):
    x = next(it, None)
    if x is None:
      break
    out.append(x)
  return out
