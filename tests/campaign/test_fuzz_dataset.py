"""The campaign dataset reader under coverage-guided fuzzing (atheris), as a test.

Runs ``tests/fuzz/fuzz_dataset.py`` for a fixed budget on mutated real files
of a tiny campaign (its parts and its ``episodes.parquet``, made without a
cluster); the invariant is inside the target (rows, or a one-line
CampaignError, never another exception; libFuzzer's -timeout catches hangs).
The budget is ``TWSBR_FUZZ_SECONDS`` (default 20 s). The number of inputs
tried is printed and written to ``$TWSBR_FUZZ_REPORT`` if set.
"""

import os
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # make test-fast leaves it out

pytest.importorskip("atheris")  # the test extra installs it; without it, say so

ROOT = Path(__file__).resolve().parents[2]
TARGET = ROOT / "tests" / "fuzz" / "fuzz_dataset.py"
BUDGET = int(os.environ.get("TWSBR_FUZZ_SECONDS", "20"))


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, libfuzzer):
  folder = tmp_path_factory.mktemp("dataset") / "corpus"
  libfuzzer.seeds(TARGET, folder)
  names = sorted(p.name for p in folder.iterdir())
  assert {"part.parquet", "episodes.parquet", "cut.parquet", "one-row.parquet"} <= set(names), names
  return folder


def test_dataset_reader_survives_fuzzing(corpus, capsys, libfuzzer):
  code, log, runs = libfuzzer.run(TARGET, corpus, BUDGET)
  assert code == 0 and runs is not None, log[-3000:]
  with capsys.disabled():
    print(f"\nfuzz_dataset: {runs} inputs tried in {BUDGET} s, no crash, no hang")
  libfuzzer.report("fuzz_dataset", runs, BUDGET)
  assert runs >= 50


def test_the_harness_reports_a_crash(corpus, libfuzzer):
  """A planted bug (an unexpected exception) must fail the fuzz run: the
  harness can fail."""
  code, log, _ = libfuzzer.run(TARGET, corpus, 20, env={"TWSBR_FUZZ_PLANT_BUG": "1"})
  assert code != 0
  assert "planted bug" in log
