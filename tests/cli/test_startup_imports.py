"""What a run imports (issue 24): importing the plant, or a whole ``twsbr run``,
imports neither python-control (1 s: scipy.signal, matplotlib) nor matplotlib,
nor the SciPy subpackages a MuJoCo run has no use for. Each case is a fresh
interpreter reporting its own sys.modules."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UNWANTED = ("control", "matplotlib", "scipy.signal", "scipy.optimize", "scipy.integrate", "scipy.stats")

_REPORT = "import json, sys\nprint(json.dumps([m for m in {unwanted!r} if m in sys.modules]))\n"


def _imported(code: str) -> list[str]:
  """The UNWANTED modules a fresh interpreter holds after running ``code`` (stdout silenced)."""
  script = (
    "import os, sys\n_out = sys.stdout\nsys.stdout = open(os.devnull, 'w')\n"
    + code
    + "\nsys.stdout = _out\n"
    + _REPORT.format(unwanted=UNWANTED)
  )
  env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "MPLBACKEND": "Agg"}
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


def test_twsbr_run_imports_no_design_or_plotting_library():
  code = (
    "from twsbr_mj.cli import main\n"
    "try:\n  main(['run', '--scenario', 'tilt'])\nexcept SystemExit as e:\n  assert not e.code, e.code\n"
  )
  assert _imported(code) == []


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
