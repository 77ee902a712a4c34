"""The log reader and recover under coverage-guided fuzzing (atheris), as a test.

Runs ``tests/fuzz/fuzz_log.py`` for a fixed budget on mutated real logs; the
invariant is inside the target (a result, or a one-line InputError, never
another exception; libFuzzer's -timeout catches hangs). The budget is
``TWSBR_FUZZ_SECONDS`` (default 30 s; CI sets it, at most 60 s). The number
of inputs tried is printed and written to ``$TWSBR_FUZZ_REPORT`` if set.
"""

import os
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # make test-fast leaves it out

pytest.importorskip("atheris")  # the test extra installs it; without it, say so

TARGET = Path(__file__).resolve().parents[1] / "fuzz" / "fuzz_log.py"
BUDGET = int(os.environ.get("TWSBR_FUZZ_SECONDS", "30"))


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, libfuzzer):
  folder = tmp_path_factory.mktemp("corpus")
  libfuzzer.seeds(TARGET, folder)
  assert len(list(folder.iterdir())) == 3
  return folder


def test_reader_and_recover_survive_fuzzing(corpus, capsys, libfuzzer):
  code, log, runs = libfuzzer.run(TARGET, corpus, BUDGET)
  assert code == 0 and runs is not None, log[-3000:]
  with capsys.disabled():
    print(f"\nfuzz_log: {runs} inputs tried in {BUDGET} s, no crash, no hang")
  libfuzzer.report("fuzz_log", runs, BUDGET)
  assert runs >= 100


def test_the_harness_reports_a_crash(corpus, libfuzzer):
  """A planted bug (an unexpected exception) must fail the fuzz run: the
  harness can fail."""
  code, log, _ = libfuzzer.run(TARGET, corpus, 20, env={"TWSBR_FUZZ_PLANT_BUG": "1"})
  assert code != 0
  assert "planted bug" in log
