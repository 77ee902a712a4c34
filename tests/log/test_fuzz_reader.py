"""The log reader and recover under coverage-guided fuzzing (atheris), as a test.

Runs ``tests/fuzz/fuzz_log.py`` for a fixed budget on mutated real logs; the
invariant is inside the target (a result, or a one-line InputError, never
another exception; libFuzzer's -timeout catches hangs). The budget is
``TWSBR_FUZZ_SECONDS`` (default 30 s; CI sets it, at most 60 s). The number
of inputs tried is printed and written to ``$TWSBR_FUZZ_REPORT`` if set.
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

TARGET = Path(__file__).resolve().parents[1] / "fuzz" / "fuzz_log.py"
BUDGET = int(os.environ.get("TWSBR_FUZZ_SECONDS", "30"))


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
    env={**os.environ, **(env or {})},
  )


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
  folder = tmp_path_factory.mktemp("corpus")
  subprocess.run([sys.executable, str(TARGET), "--seeds", str(folder)], check=True, timeout=120)
  assert len(list(folder.iterdir())) == 3
  return folder


def test_reader_and_recover_survive_fuzzing(corpus, capsys):
  res = _fuzz(corpus, BUDGET)
  log = res.stdout + res.stderr
  assert res.returncode == 0, log[-3000:]
  runs = int(re.search(r"Done (\d+) runs in (\d+) second", log).group(1))
  with capsys.disabled():
    print(f"\nfuzz_log: {runs} inputs tried in {BUDGET} s, no crash, no hang")
  if os.environ.get("TWSBR_FUZZ_REPORT"):
    Path(os.environ["TWSBR_FUZZ_REPORT"]).write_text(json.dumps({"inputs": runs, "seconds": BUDGET}))
  assert runs >= 100


def test_the_harness_reports_a_crash(corpus):
  """A planted bug (an unexpected exception) must fail the fuzz run: the
  harness can fail."""
  res = _fuzz(corpus, 20, env={"TWSBR_FUZZ_PLANT_BUG": "1"})
  assert res.returncode != 0
  assert "planted bug" in res.stdout + res.stderr
