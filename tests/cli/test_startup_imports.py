"""What a run imports (issue 24): importing the plant, or a whole ``twsbr run``,
imports neither python-control (1 s: scipy.signal, matplotlib) nor matplotlib,
nor the SciPy subpackages a MuJoCo run has no use for. Each case is a fresh
interpreter reporting its own sys.modules.

With the designs a previous process stored (twsbr_mj.core.diskcache), a run and
a campaign worker's spec rebuild import no scipy.linalg either (0.3 s), and the
robust gain no scipy.optimize; what the disk returns is what computing returns,
to the bit, in the same memory order."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twsbr_mj.controllers import dare, lqr, robust_gain
from twsbr_mj.core import diskcache, lazy_linalg
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

ROOT = Path(__file__).resolve().parents[2]
UNWANTED = ("control", "matplotlib", "scipy.signal", "scipy.optimize", "scipy.integrate", "scipy.stats")
# what a process whose designs come from the disk leaves out besides
CACHED_OUT = UNWANTED + ("scipy.linalg",)

_REPORT = "import json, sys\nprint(json.dumps([m for m in {unwanted!r} if m in sys.modules]))\n"


def _imported(code: str, unwanted: tuple[str, ...] = UNWANTED, cache: Path | str | None = None) -> list[str]:
  """The ``unwanted`` modules a fresh interpreter holds after running ``code``
  (stdout silenced), with the design cache in ``cache`` (None: the user's; "off")."""
  script = (
    "import os, sys\n_out = sys.stdout\nsys.stdout = open(os.devnull, 'w')\n"
    + code
    + "\nsys.stdout = _out\n"
    + _REPORT.format(unwanted=unwanted)
  )
  env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"}
  if cache is not None:
    env[diskcache.ENV] = str(cache)
  r = subprocess.run(
    [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=ROOT, env=env
  )
  assert r.returncode == 0, r.stderr[-2000:]
  return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
  "what",
  [
    "from twsbr_mj.sim import plants",
    "from twsbr_mj.robot import analytic, mjmodel",
    "from twsbr_mj.sim import plants\nplants.MuJoCoPlant(plants.RobotModel())",
  ],
)
def test_importing_the_plant_imports_no_design_or_plotting_library(what):
  assert _imported(what) == []


RUN = (
  "from twsbr_mj.cli import main\n"
  "try:\n  main(['run', '--scenario', 'tilt'])\nexcept SystemExit as e:\n  assert not e.code, e.code\n"
)


def test_twsbr_run_imports_no_design_or_plotting_library():
  assert _imported(RUN) == []


def test_with_its_designs_on_disk_twsbr_run_imports_no_scipy_linalg(tmp_path):
  # the first run designs (SciPy) and stores; the next finds the ZOH model and the dlqr gain
  assert "scipy.linalg" in _imported(RUN, CACHED_OUT, cache=tmp_path)
  assert _imported(RUN, CACHED_OUT, cache=tmp_path) == []
  assert "scipy.linalg" in _imported(RUN, CACHED_OUT, cache="off")  # the cache turned off: computed


def test_a_campaign_episode_imports_no_design_or_plotting_library():
  code = (
    "from twsbr_mj.campaign import episode, spec\n"
    "s = spec.from_dict({'name': 'x', 'samples': 1, 'seed': 0, 'scenarios': ['tilt'],\n"
    "  'controller': [{'key': 'lqr', 'kind': 'lqr'}], 'factors': {}})\n"
    "row = episode.run_episode(s, 0)\nassert row['status'] == 'completed', row\n"
  )
  # the row's fidelity verdict (twsbr_mj.fidelity.verdict) integrates the analytic model and
  # its checks use scipy.optimize: a campaign worker needs those two, and nothing else here
  assert [m for m in _imported(code) if m not in ("scipy.optimize", "scipy.integrate")] == []


def test_a_twsbr_run_process_imports_mujoco_without_opengl_and_leaves_no_trace():
  # glfw's import starts a Python subprocess (its library's version): a run draws nothing
  code = (
    "sys.argv = ['twsbr', 'run', '--scenario', 'tilt']  # as the console script runs it\n"
    "from twsbr_mj.cli import main\nassert main() == 0\n"
    "assert 'MUJOCO_GL' not in os.environ  # set for the import only: no child inherits it\n"
  )
  assert _imported(code, ("glfw", "mujoco.glfw")) == []
  # main(argv) in a caller's own process leaves MuJoCo's OpenGL as the process has it
  from twsbr_mj import cli

  assert not cli._gl_off("run", ["run"]) and not cli._gl_off("bench", None)


def test_a_campaign_workers_preload_imports_mujoco_without_opengl():
  code = (
    "import twsbr_mj.campaign.worker_setup as w\nw.dask_setup(None)  # as Dask's preload does\n"
    "from twsbr_mj.campaign import episode\nfrom twsbr_mj.robot.mjmodel import RobotModel\nRobotModel()\n"
  )
  assert _imported(code, ("glfw", "mujoco.glfw")) == []


WORKER = (
  "from twsbr_mj.campaign import episode, spec\n"
  "s = spec.from_dict({'name': 'x', 'samples': 150, 'seed': 0, 'scenarios': ['tilt'],\n"
  "  'controller': [{'key': 'lqr', 'kind': 'lqr'}, {'key': 'rob', 'kind': 'robust'}],\n"
  "  'factors': {'robot.M': {'dist': 'relative', 'spread': 0.1}}})\n"
  "episode.spec_for(s.identity(), s.digest())\n"
)


def test_with_its_designs_on_disk_a_workers_spec_rebuild_imports_no_scipy_linalg_or_optimize(tmp_path):
  # the driver's spec check designs every controller (the robust gain: seconds, scipy.optimize)
  # and stores them; a worker's first task rebuilds the spec and finds them all
  first = _imported(WORKER, CACHED_OUT, cache=tmp_path)
  assert {"scipy.linalg", "scipy.optimize"} <= set(first)
  assert _imported(WORKER, CACHED_OUT, cache=tmp_path) == []


def _identical(fresh, stored):
  assert len(fresh) == len(stored)
  for a, b in zip(fresh, stored):
    a, b = np.asarray(a), np.asarray(b)
    assert (a.dtype, a.shape) == (b.dtype, b.shape)
    assert (a.flags.c_contiguous, a.flags.f_contiguous) == (b.flags.c_contiguous, b.flags.f_contiguous)
    assert a.tobytes() == b.tobytes()


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
  """A fresh design cache, every name looked up again (as in a new process)."""
  monkeypatch.setenv(diskcache.ENV, str(tmp_path))
  monkeypatch.setattr(diskcache, "_missed", set())
  return tmp_path


def _stored_then_read(fn, monkeypatch, *, stored: bool):
  """fn() as a process's first call (a miss: computed and stored), then as a new
  process's (read back: SciPy must not be called when the entry was ``stored``)."""
  diskcache._missed.clear()
  first = fn()
  diskcache._missed.clear()
  with monkeypatch.context() as m:
    if stored:
      refuse = lambda *a, **k: pytest.fail("computed, not read from the disk")  # noqa: E731
      m.setattr(dare, "_scipy", refuse)
      m.setattr(lazy_linalg, "_scipy_expm", refuse)
    return first, fn()


def _solution(s: dare.DARESolution) -> tuple:
  return s.P, s.K, s.basis, s.n_uncontrollable, s.radius


def test_what_the_disk_returns_is_what_computing_returns_to_the_bit(cache_dir, monkeypatch):
  rng = np.random.default_rng(5)
  p = RobotParams(M=0.7)
  A, B, _ = analytic.linearize(p)
  Q, R = lqr.design_weights("bryson")
  M = rng.normal(size=(5, 5))
  F = np.asfortranarray(rng.normal(size=(4, 4)))
  Ad, Bd, _ = analytic.discretize(p, 0.1)
  # name -> (the call, whether it is stored: lqr's eigenvalues are a strided view of
  # NumPy's, which the file would not give back in the same layout)
  cases = {
    "zoh": (lambda: analytic.discretize(p, 0.1), True),
    "expm": (lambda: (lazy_linalg.expm(M),), True),
    "expm, Fortran order": (lambda: (lazy_linalg.expm(F),), True),
    "dlqr": (lambda: dare.dlqr(Ad, Bd, Q, R), True),
    "dlqe": (lambda: dare.dlqe(Ad, np.eye(6), analytic.output_matrix(), Q, np.eye(3)), True),
    "lqr": (lambda: dare.lqr(A, B, Q, R), False),
    "controllable_dare": (lambda: _solution(dare.controllable_dare(Ad, Bd, Q, R)), True),
  }
  for name, (fn, stored) in cases.items():
    monkeypatch.setenv(diskcache.ENV, "off")
    fresh = fn()
    monkeypatch.setenv(diskcache.ENV, str(cache_dir))
    first, read_back = _stored_then_read(fn, monkeypatch, stored=stored)
    _identical(fresh, first)
    _identical(fresh, read_back)


def test_the_robust_gain_from_disk_is_the_designed_one(cache_dir, monkeypatch):
  settings = robust_gain.RobustGainSettings(n_random=5, maxiter=60)
  params = RobotParams(H=0.15)
  monkeypatch.setenv(diskcache.ENV, "off")
  fresh = robust_gain.design_robust_gain(params, settings)
  monkeypatch.setenv(diskcache.ENV, str(cache_dir))
  for _ in range(2):  # designed and stored, then read
    robust_gain._CACHE.clear()
    got = robust_gain.design_robust_gain(params, settings)
    _identical((fresh.K, fresh.k), (got.K, got.k))
    scalars = lambda g: (g.worst_rho, g.nominal_rho, g.n_robots)  # noqa: E731
    assert scalars(got) == scalars(fresh)
  assert len(list(cache_dir.glob("*.npz"))) >= 1
  robust_gain._CACHE.clear()


def test_a_damaged_entry_is_recomputed_and_an_unwritable_cache_is_no_error(cache_dir, monkeypatch):
  M = np.arange(9.0).reshape(3, 3) / 10
  calls = []
  compute = lambda: calls.append(1) or (M * 2,)  # noqa: E731
  (a,) = diskcache.arrays("test.double", (M,), compute, first_calls=False)
  (entry,) = cache_dir.glob("*.npz")
  entry.write_bytes(b"not a zip file")
  (b,) = diskcache.arrays("test.double", (M,), compute, first_calls=False)
  assert len(calls) == 2 and a.tobytes() == b.tobytes()
  blocked = cache_dir / "a file"
  blocked.write_text("")
  monkeypatch.setenv(diskcache.ENV, str(blocked / "sub"))
  (c,) = diskcache.arrays("test.double", (M,), compute, first_calls=False)
  assert len(calls) == 3 and c.tobytes() == a.tobytes()


def test_inputs_that_differ_in_any_bit_or_type_are_different_entries(cache_dir):
  x = np.array([0.1, 0.2])
  keys = {
    diskcache._key("n", (x,)),
    diskcache._key("n", (x.astype(np.float32),)),
    diskcache._key("n", (x.reshape(2, 1),)),
    diskcache._key("n", (np.nextafter(x, 1),)),
    diskcache._key("n", (0.1,)),
    diskcache._key("n", (1,)),
    diskcache._key("n", (True,)),
    diskcache._key("n", (None,)),
    diskcache._key("n", ((1, 2),)),
    diskcache._key("n", ((1,), 2)),
    diskcache._key("m", (x,)),
  }
  assert len(keys) == 11
  assert diskcache._key("n", (x.copy(),)) == diskcache._key("n", (x,))


def test_a_computation_that_warns_is_not_stored_and_its_warning_reaches_the_caller(cache_dir):
  import warnings

  def noisy():
    warnings.warn("ill-conditioned", RuntimeWarning, stacklevel=1)
    return (np.ones(2),)

  with pytest.warns(RuntimeWarning, match="ill-conditioned"):
    diskcache.arrays("test.noisy", (1.0,), noisy, first_calls=False)
  assert list(cache_dir.glob("*.npz")) == []


def test_the_cache_keeps_at_most_max_entries_the_least_recently_used_out_first(cache_dir, monkeypatch):
  import os

  monkeypatch.setattr(diskcache, "MAX_ENTRIES", 3)
  store = lambda i: diskcache.arrays("test.n", (i,), lambda: (np.array(i),), first_calls=False)  # noqa: E731
  entry = lambda i: cache_dir / f"{diskcache._key('test.n', (i,))}.npz"  # noqa: E731
  for i in range(3):
    store(i)
    os.utime(entry(i), (i, i))  # distinct ages whatever the clock's resolution
  store(0)  # a hit: now the most recently used
  store(3)
  assert sorted(p.name for p in cache_dir.glob("*.npz")) == sorted(entry(i).name for i in (0, 2, 3))
