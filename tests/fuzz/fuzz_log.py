"""Coverage-guided fuzz target (atheris/libFuzzer) for the log reader and recover.

Input: the bytes of a file handed to :func:`twsbr_mj.log.reader.read_log` and
:func:`twsbr_mj.log.recover.recover`. The seed corpus is real logs (written by
``make_seeds``); libFuzzer mutates them. The invariant: each call returns a
result or raises :class:`twsbr_mj.core.errors.InputError` (a one-line error); any
other exception is a crash, and libFuzzer's ``-timeout`` catches a hang.

Run: ``python tests/fuzz/fuzz_log.py CORPUS_DIR -max_total_time=60 -timeout=10``
(``python tests/fuzz/fuzz_log.py --seeds CORPUS_DIR`` writes the seeds).
"""

import os
import sys
import tempfile

import atheris

with atheris.instrument_imports(include=["twsbr_mj", "mcap", "mcap_protobuf"]):
  from twsbr_mj.core.errors import InputError
  from twsbr_mj.log.reader import read_log
  from twsbr_mj.log.recover import recover

_DIR = tempfile.mkdtemp(prefix="twsbr-fuzz-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
_IN = os.path.join(_DIR, "input.mcap.part")
_OUT = os.path.join(_DIR, "out.mcap")


# TWSBR_FUZZ_PLANT_BUG=1: a deliberate bug (a ValueError for inputs over 1 kB)
# that the harness must report as a crash: the test that the fuzzing can fail
_PLANTED = os.environ.get("TWSBR_FUZZ_PLANT_BUG") == "1"


def one_input(data: bytes) -> None:
  if _PLANTED and len(data) > 1024:
    raise ValueError("planted bug")
  with open(_IN, "wb") as f:
    f.write(data)
  try:
    data_read = read_log(_IN)
    # a result must be consistent: the record's columns have their declared rows
    rec = data_read.record
    assert rec.x.shape == (rec.n_phys, 6) and rec.tc.shape == (rec.n_ctrl,)
  except InputError:
    pass
  try:
    recover(_IN, _OUT, force=True)
  except InputError:
    pass


def make_seeds(folder: str) -> None:
  """Real logs of short runs as the seed corpus: a complete one, a .part cut
  mid-chunk, one of the analytic plant, a fallen one."""
  from twsbr_mj.controllers.lqr import LQRController
  from twsbr_mj.log.writer import McapLogger
  from twsbr_mj.robot.mjmodel import RobotModel
  from twsbr_mj.sim import runner as sim
  from twsbr_mj.sim import scenarios

  os.makedirs(folder, exist_ok=True)
  robot = RobotModel()
  ctrl = LQRController(robot.params)
  cases = {
    "complete": (scenarios.load("pulse").with_changes(duration=0.3), None),
    "analytic": (scenarios.load("tilt").with_changes(duration=0.2), sim.make_plant(robot, "analytic")),
  }
  for name, (sc, plant) in cases.items():
    path = os.path.join(folder, f"{name}.mcap")
    if os.path.exists(path):
      os.unlink(path)
    with McapLogger(path, robot=robot, flush_every=0.1, compression=None) as lg:
      sim.run(robot, ctrl, sc, plant=plant, observers=[lg])
  whole = open(os.path.join(folder, "complete.mcap"), "rb").read()
  with open(os.path.join(folder, "cut.mcap.part"), "wb") as f:
    f.write(whole[: len(whole) * 2 // 3])


if __name__ == "__main__":
  if len(sys.argv) == 3 and sys.argv[1] == "--seeds":
    make_seeds(sys.argv[2])
    sys.exit(0)
  atheris.Setup(sys.argv, one_input)
  atheris.Fuzz()
