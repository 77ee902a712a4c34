"""The campaign dataset reader under coverage-guided fuzzing (atheris), as a test.

Runs ``tests/fuzz/fuzz_dataset.py`` for a fixed budget on mutated real files
of a tiny campaign (its parts and its ``episodes.parquet``, made without a
cluster); the invariant is inside the target (rows, or a one-line
CampaignError, never another exception; libFuzzer's -timeout catches hangs).
The budget is ``TWSBR_FUZZ_SECONDS`` (default 20 s). The number of inputs
tried is printed and written to ``$TWSBR_FUZZ_REPORT`` if set.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # make test-fast leaves it out

pytest.importorskip("atheris")  # the test extra installs it; without it, say so

ROOT = Path(__file__).resolve().parents[2]
TARGET = ROOT / "tests" / "fuzz" / "fuzz_dataset.py"
BUDGET = int(os.environ.get("TWSBR_FUZZ_SECONDS", "20"))


def _env(extra=None):
  path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
  return {**os.environ, "PYTHONPATH": path, **(extra or {})}


def _fuzz(corpus: Path, seconds: int, env=None) -> subprocess.CompletedProcess:
  # crash and timeout inputs go beside the corpus, not into the working directory
  artifacts = f"{corpus.parent / 'artifacts'}{os.sep}"
  os.makedirs(artifacts, exist_ok=True)
  return subprocess.run(
    [
      sys.executable,
      str(TARGET),
      str(corpus),
      f"-max_total_time={seconds}",
      "-timeout=10",
      "-rss_limit_mb=4096",
      "-print_final_stats=1",
      f"-artifact_prefix={artifacts}",
    ],
    capture_output=True,
    text=True,
    timeout=seconds + 120,
    env=_env(env),
  )


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
  folder = tmp_path_factory.mktemp("dataset") / "corpus"
  subprocess.run([sys.executable, str(TARGET), "--seeds", str(folder)], check=True, timeout=120, env=_env())
  names = sorted(p.name for p in folder.iterdir())
  assert {"part.parquet", "episodes.parquet", "cut.parquet", "one-row.parquet"} <= set(names), names
  return folder


def test_dataset_reader_survives_fuzzing(corpus, capsys):
  res = _fuzz(corpus, BUDGET)
  log = res.stdout + res.stderr
  assert res.returncode == 0, log[-3000:]
  runs = int(re.search(r"Done (\d+) runs in (\d+) second", log).group(1))
  with capsys.disabled():
    print(f"\nfuzz_dataset: {runs} inputs tried in {BUDGET} s, no crash, no hang")
  if os.environ.get("TWSBR_FUZZ_REPORT"):
    Path(os.environ["TWSBR_FUZZ_REPORT"]).write_text(json.dumps({"inputs": runs, "seconds": BUDGET}))
  assert runs >= 50


def test_the_harness_reports_a_crash(corpus):
  """A planted bug (an unexpected exception) must fail the fuzz run: the
  harness can fail."""
  res = _fuzz(corpus, 20, env={"TWSBR_FUZZ_PLANT_BUG": "1"})
  assert res.returncode != 0
  assert "planted bug" in res.stdout + res.stderr
