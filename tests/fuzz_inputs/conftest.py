"""Fixtures of the property tests of this folder, and ``strategies`` made
importable: pytest runs with ``--import-mode=importlib`` (pyproject.toml),
which leaves ``sys.path`` alone, so this folder is put on it here, before the
test files are imported, and they ``from strategies import ...``.

* ``workdir``: the working directory of every in-process call, one per file;
* ``short_scenario``: a 0.5 s scenario file, one per file.
"""

import sys
from pathlib import Path

import pytest

HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
  sys.path.insert(0, HERE)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  """The working directory of every in-process call (MuJoCo would write its
  MUJOCO_LOG.TXT here)."""
  return tmp_path_factory.mktemp("cwd")


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory):
  """A 0.5 s scenario file, tilted at the start: short runs that pass validation."""
  path = tmp_path_factory.mktemp("short") / "short.toml"
  path.write_text('name = "short"\nduration = 0.5\n[initial]\npsi = 0.1\n')
  return path
