"""Campaigns on real Dask clusters, started as users start them, and killed.

* a LocalCluster of processes (``twsbr campaign --workers N``) with 1 and 2
  workers, and a cluster of a separately started ``dask scheduler`` and two
  ``dask worker`` processes (``--scheduler tcp://...``): rows identical to
  each other and to the same episodes run serially in this process;
* a worker process SIGKILLed mid-campaign, and the driver SIGKILLed
  mid-campaign then rerun: complete, every episode exactly once, rows
  identical to the uninterrupted reference (read back with DuckDB too);
* ``twsbr campaign replay``: the episode rerun bit-identically, its MCAP log
  read back by the log reader with the row's metrics.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from twsbr_mj.campaign import dataset, episode, replay
from twsbr_mj.campaign import spec as specs

pytestmark = pytest.mark.cluster

BIN = Path(sys.executable).parent
SPEC = """
name = "cluster_test"
samples = {samples}
seed = 11
batch = 2
[[scenario]]
name = "tilt3"
duration = {duration}
initial = {{psi = 0.05}}
[[controller]]
key = "lqr"
kind = "lqr"
[[controller]]
key = "mpc_u"
kind = "mpc"
u_limit = 5.0
[factors]
"robot.M" = {{dist = "relative", spread = 0.2}}
"robot.H" = {{dist = "relative", spread = 0.2}}
"initial.psi" = {{dist = "uniform", low = -0.1, high = 0.1}}
"""


def _write_spec(folder: Path, samples: int, duration: float) -> Path:
  path = folder / f"spec_{samples}_{duration:g}.toml"
  path.write_text(SPEC.format(samples=samples, duration=duration))
  return path


def _spec_and_rows(factory, name: str, samples: int, duration: float):
  """A campaign spec file, the spec, and its rows run serially in this process."""
  path = _write_spec(factory.mktemp(name), samples, duration)
  spec = specs.load(path)
  return path, spec, episode.run_batch(spec.identity(), spec.digest(), range(spec.n_episodes))


@pytest.fixture(scope="module")
def small(tmp_path_factory):
  """A 16-episode campaign (1 s episodes)."""
  return _spec_and_rows(tmp_path_factory, "small", 8, 1.0)


@pytest.fixture(scope="module")
def long(tmp_path_factory):
  """A 48-episode campaign (2 s episodes) long enough to kill things in."""
  return _spec_and_rows(tmp_path_factory, "long", 24, 2.0)


def _campaign(*args, **kw):
  return subprocess.run(
    [str(BIN / "twsbr"), "campaign", *args, "--quiet", "--no-report"],
    capture_output=True,
    text=True,
    timeout=300,
    **kw,
  )


def _assert_same_rows(out: Path, reference: list[dict]):
  table = dataset.read_rows(out)
  got = table.to_pylist()
  assert [r["episode"] for r in got] == list(range(len(reference)))  # each once, none lost
  diffs = [d for a, b in zip(reference, got) for d in replay.compare(a, b)]
  assert diffs == []


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
  """``dask scheduler`` and two ``dask worker`` processes on loopback."""
  port = _free_port()
  addr = f"tcp://127.0.0.1:{port}"
  logs = tmp_path_factory.mktemp("dask")
  procs = [
    subprocess.Popen(
      [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
      stdout=open(logs / "scheduler.log", "w"),
      stderr=subprocess.STDOUT,
      start_new_session=True,
    )
  ]
  from distributed import Client

  client = None
  try:
    deadline = time.monotonic() + 60
    while client is None:
      try:
        client = Client(addr, timeout="2s")
      except OSError:
        if time.monotonic() > deadline:
          raise
        time.sleep(0.5)
    for i in range(2):
      procs.append(
        subprocess.Popen(
          [str(BIN / "dask"), "worker", addr, "--nthreads", "1", "--no-dashboard", "--name", f"w{i}"],
          stdout=open(logs / f"worker{i}.log", "w"),
          stderr=subprocess.STDOUT,
          start_new_session=True,
        )
      )
    client.wait_for_workers(2, timeout=90)
    yield addr, client
  finally:
    if client is not None:
      client.close()
    for p in procs[::-1]:
      try:
        os.killpg(p.pid, signal.SIGTERM)
      except ProcessLookupError:
        pass
    for p in procs:
      try:
        p.wait(timeout=20)
      except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def local_runs(small, tmp_path_factory):
  """The small campaign on LocalClusters of 1 and 2 worker processes (the CLI)."""
  path, spec, rows = small
  folder = tmp_path_factory.mktemp("local")
  results = {}
  for n in (1, 2):
    r = _campaign(str(path), "--out", str(folder / f"w{n}"), "--workers", str(n))
    results[n] = (folder / f"w{n}", r)
  return results


def test_local_cluster_1_and_2_workers_give_the_serial_rows(small, local_runs):
  path, spec, rows = small
  for n, (out, r) in local_runs.items():
    assert r.returncode == 0, r.stderr
    assert f"on {n} workers" in r.stderr
    _assert_same_rows(out, rows)
    workers = set(dataset.read_rows(out).column("worker").to_pylist())
    assert len(workers) <= n and str(os.getpid()) not in {w.split(":")[1] for w in workers}


def test_separate_scheduler_and_workers_give_the_serial_rows(small, dask_cluster, tmp_path):
  path, spec, rows = small
  addr, client = dask_cluster
  # the workers' nanny pins BLAS to one thread before NumPy loads
  env = client.run(lambda: os.environ.get("OPENBLAS_NUM_THREADS"))
  assert set(env.values()) == {"1"}
  r = _campaign(str(path), "--out", str(tmp_path / "remote"), "--scheduler", addr)
  assert r.returncode == 0, r.stderr
  _assert_same_rows(tmp_path / "remote", rows)
  workers = {w.split(":")[1] for w in dataset.read_rows(tmp_path / "remote").column("worker").to_pylist()}
  assert workers <= {str(p) for p in client.run(os.getpid).values()}


def _wait_for_parts(out: Path, n: int, proc, timeout: float = 120):
  deadline = time.monotonic() + timeout
  while len(dataset.part_files(out)) < n:
    assert proc.poll() is None, proc.communicate()
    assert time.monotonic() < deadline, "no parts written"
    time.sleep(0.05)


def test_a_worker_killed_mid_campaign_loses_nothing(long, dask_cluster, tmp_path):
  path, spec, rows = long
  addr, client = dask_cluster
  out = tmp_path / "killed_worker"
  proc = subprocess.Popen(
    [
      str(BIN / "twsbr"),
      "campaign",
      str(path),
      "--out",
      str(out),
      "--scheduler",
      addr,
      "--quiet",
      "--no-report",
      "--flush-seconds",
      "0.2",
    ],
    stdout=subprocess.PIPE,
    stderr=subprocess.PIPE,
    text=True,
  )
  _wait_for_parts(out, 1, proc)
  victim_addr, victim = sorted(client.run(os.getpid).items())[0]
  busy = client.processing()
  os.kill(victim, signal.SIGKILL)  # the worker process, mid-task: its nanny starts a new one
  _, err = proc.communicate(timeout=300)
  assert proc.returncode == 0, err
  assert "complete" in err
  _assert_same_rows(out, rows)
  assert busy.get(victim_addr), "the killed worker had no task"
  client.wait_for_workers(2, timeout=90)


def test_ctrl_c_then_a_driver_kill_then_a_rerun_lose_and_repeat_nothing(long, dask_cluster, tmp_path):
  """Ctrl-C (SIGINT to the whole process group, as a terminal sends it: the
  local cluster's workers get it too) stops cleanly with exit 130; the rerun,
  on the separately started cluster, is SIGKILLed (the driver only); the
  third run completes (resuming does not depend on where the rows were made)."""
  duckdb = pytest.importorskip("duckdb")
  path, spec, rows = long
  addr, client = dask_cluster
  out = tmp_path / "killed_driver"
  base = [
    str(BIN / "twsbr"),
    "campaign",
    str(path),
    "--out",
    str(out),
    "--quiet",
    "--no-report",
    "--flush-seconds",
    "0.2",
  ]
  cmd = {"SIGINT": base + ["--workers", "2"], "SIGKILL": base + ["--scheduler", addr]}
  done = []
  for how in ("SIGINT", "SIGKILL"):
    proc = subprocess.Popen(
      cmd[how], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
      _wait_for_parts(out, len(dataset.part_files(out)) + 1, proc)
      if how == "SIGINT":
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 130, err
        assert "interrupted by SIGINT; rerun the same command to resume" in err
        assert "Traceback" not in err
      else:
        os.kill(proc.pid, signal.SIGKILL)  # the driver only
        proc.communicate(timeout=60)
    finally:
      time.sleep(0.5)
      try:
        os.killpg(proc.pid, signal.SIGKILL)  # the local cluster's orphaned processes, if any
      except ProcessLookupError:
        pass
    mask = dataset.done_mask(out, spec.n_episodes)
    done.append(int(mask.sum()))
    assert not dataset.is_complete(out)
    statuses = set(dataset.read_rows(out).column("status").to_pylist())
    assert statuses <= {"completed", "fell"}, statuses  # no error rows from the interruption
  assert 0 < done[0] < done[1] < spec.n_episodes, done
  r = subprocess.run(cmd["SIGKILL"], capture_output=True, text=True, timeout=300)
  assert r.returncode == 0, r.stderr
  assert f"ran {spec.n_episodes - done[1]} episodes ({done[1]} already done)" in r.stderr
  _assert_same_rows(out, rows)
  n, distinct = (
    duckdb.connect()
    .execute(f"SELECT count(*), count(DISTINCT episode) FROM '{out / 'episodes.parquet'}'")
    .fetchone()
  )
  assert n == distinct == spec.n_episodes
  assert dataset.part_files(out) == []


def test_replay_is_bit_identical_and_logs(small, local_runs, tmp_path):
  import shutil

  from twsbr_mj.log.reader import read_record

  path, spec, rows = small
  out = tmp_path / "c"
  shutil.copytree(local_runs[2][0], out)  # replayed in this process, on no cluster
  k = 5
  log = tmp_path / "e5.mcap"
  rp = subprocess.run(
    [str(BIN / "twsbr"), "campaign", "replay", str(out), "--episode", str(k), "--log", str(log)],
    capture_output=True,
    text=True,
    timeout=120,
  )
  assert rp.returncode == 0, rp.stdout + rp.stderr
  assert "identical to the dataset row" in rp.stdout
  rec = read_record(log)
  m = rec.metrics()
  row = rows[k]
  assert m["max_abs_psi"] == row["max_abs_psi"] and m["max_abs_u_cmd"] == row["max_abs_u_cmd"]
  assert rec.status.value == row["status"]
  # a tampered row is caught
  import pyarrow as pa
  import pyarrow.parquet as pq

  t = pq.read_table(out / "episodes.parquet")
  col = t.column("max_abs_psi").to_pylist()
  col[t.column("episode").to_pylist().index(k)] += 1e-12
  t = t.set_column(t.schema.get_field_index("max_abs_psi"), "max_abs_psi", pa.array(col))
  pq.write_table(t, out / "episodes.parquet")
  rp = subprocess.run(
    [str(BIN / "twsbr"), "campaign", "replay", str(out), "--episode", str(k)],
    capture_output=True,
    text=True,
    timeout=120,
  )
  assert rp.returncode == 1 and "max_abs_psi: stored" in rp.stderr
