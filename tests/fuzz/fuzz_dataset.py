"""Coverage-guided fuzz target (atheris/libFuzzer) for the campaign dataset reader.

Input: the bytes of one Parquet file of a campaign folder, handed to the
reader three ways: as ``DIR/episodes.parquet`` of a complete campaign
(:func:`twsbr_mj.campaign.dataset.read_rows`, what ``twsbr campaign report``
and ``replay`` read), as one part beside an intact part of an unfinished
campaign (``read_rows`` again), and as that part when a run resumes
(:func:`~twsbr_mj.campaign.dataset.repair` then
:func:`~twsbr_mj.campaign.dataset.done_mask`). The seed corpus is real files
of a tiny campaign run without a cluster (``make_seeds``); libFuzzer mutates
them; an input that does not start with ``PAR1`` is a program instead
(:func:`_program`): it picks a seed and damages it where a random mutation
rarely reaches (a page's bytes under an intact footer, a cut at any offset, or
a well-formed file with a column dropped, retyped or nulled, or episodes
repeated or out of range). The invariant: each call returns rows (consistent: the campaign's
columns, every episode once, in order) or raises
:class:`twsbr_mj.campaign.factors.CampaignError` (a one-line error); any
other exception is a crash, and libFuzzer's ``-timeout`` catches a hang.

Run: ``python tests/fuzz/fuzz_dataset.py CORPUS_DIR -max_total_time=60 -timeout=10``
(``python tests/fuzz/fuzz_dataset.py --seeds CORPUS_DIR`` writes the seeds).
"""

import atexit
import os
import shutil
import sys
import tempfile

import atheris

with atheris.instrument_imports(include=["twsbr_mj"]):
  from twsbr_mj.campaign import dataset
  from twsbr_mj.campaign import spec as specs
  from twsbr_mj.campaign.factors import CampaignError

SPEC = {
  "name": "fuzz",
  "samples": 2,
  "seed": 3,
  "scenarios": [{"name": "tilt3", "duration": 0.1, "initial": {"psi": 0.05}}],
  "controller": [{"key": "lqr", "kind": "lqr"}, {"key": "lqr2", "kind": "lqr"}],
  "factors": {"robot.M": {"dist": "relative", "spread": 0.2}},
}
GOOD_PART = "part-000000000-good.parquet"  # episodes 0, 1
FUZZ_PART = "part-000000002-fuzz.parquet"

# TWSBR_FUZZ_PLANT_BUG=1: a deliberate bug (a ValueError for inputs over 1 kB)
# that the harness must report as a crash: the test that the fuzzing can fail
_PLANTED = os.environ.get("TWSBR_FUZZ_PLANT_BUG") == "1"


def _spec():
  return specs.from_dict(SPEC)


def _rows(spec, episodes):
  from twsbr_mj.campaign.episode import run_batch

  return run_batch(spec.identity(), spec.digest(), list(episodes))


def _write(out, spec, rows) -> None:
  dataset.open_folder(out, spec)
  w = dataset.RowWriter(out, spec)
  w.add(rows)
  w.flush()


def make_seeds(folder: str) -> None:
  """Real files of the tiny campaign: its episodes.parquet, a part of two
  episodes, a part of one, a part cut short; and the intact part the target
  puts beside the fuzzed one (``good-part.parquet``, not a seed: written to
  the folder's parent)."""
  spec = _spec()
  rows = _rows(spec, range(spec.n_episodes))
  os.makedirs(folder, exist_ok=True)
  with tempfile.TemporaryDirectory() as tmp:
    out = os.path.join(tmp, "c")
    _write(out, spec, rows[2:])
    (part,) = dataset.part_files(out)
    shutil.copy(part, os.path.join(folder, "part.parquet"))
    whole = part.read_bytes()
    with open(os.path.join(folder, "cut.parquet"), "wb") as f:
      f.write(whole[: len(whole) * 2 // 3])
    one = os.path.join(tmp, "one")
    _write(one, spec, rows[3:])
    shutil.copy(dataset.part_files(one)[0], os.path.join(folder, "one-row.parquet"))
    good = os.path.join(tmp, "good")
    _write(good, spec, rows[:2])
    shutil.copy(dataset.part_files(good)[0], os.path.join(os.path.dirname(folder), "good-part.parquet"))
    w = dataset.RowWriter(out, spec)
    w.add(rows[:2])
    w.flush()
    dataset.finalise(out, spec)
    shutil.copy(os.path.join(out, dataset.EPISODES), os.path.join(folder, "episodes.parquet"))
  for i in range(4):  # one program of each kind (_program)
    with open(os.path.join(folder, f"program-{i}"), "wb") as f:
      f.write(bytes([i % 3, i, 7, 200, 13, 99, 1, 2, 3, 4, 5, 6, 7, 8]))


def _seed_files(corpus: str) -> list[bytes]:
  return [
    open(os.path.join(corpus, n), "rb").read()
    for n in ("part.parquet", "one-row.parquet", "episodes.parquet")
    if os.path.exists(os.path.join(corpus, n))
  ]


def _table_program(fdp, base: bytes) -> bytes:
  """A well-formed Parquet file that is no sound part: ``base``'s table with
  one column dropped, retyped or nulled, or its episodes replaced."""
  import pyarrow as pa
  import pyarrow.parquet as pq

  table = pq.read_table(pa.BufferReader(base))
  i = fdp.ConsumeIntInRange(0, table.num_columns - 1)
  name = table.column_names[i]
  op = fdp.ConsumeIntInRange(0, 4)
  if op == 0:
    table = table.remove_column(i)
  elif op == 1:
    kind = [pa.string(), pa.float64(), pa.int32(), pa.bool_(), pa.large_string()][fdp.ConsumeIntInRange(0, 4)]
    try:
      table = table.set_column(i, name, table.column(i).cast(kind, safe=False))
    except (pa.ArrowException, ValueError):
      table = table.set_column(i, name, pa.nulls(table.num_rows, kind))
  elif op == 2:
    table = table.set_column(i, name, pa.nulls(table.num_rows, table.column(i).type))
  elif op == 3:
    eps = [fdp.ConsumeIntInRange(-3, 10) for _ in range(table.num_rows)]
    table = table.set_column(table.schema.get_field_index("episode"), "episode", pa.array(eps, pa.int64()))
  else:
    table = table.slice(0, 0) if fdp.ConsumeBool() else pa.concat_tables([table, table])
  sink = pa.BufferOutputStream()
  pq.write_table(table, sink, compression=["zstd", "none", "snappy"][fdp.ConsumeIntInRange(0, 2)])
  return sink.getvalue().to_pybytes()


def _program(data: bytes) -> bytes:
  """The bytes a program input stands for (module docstring)."""
  fdp = atheris.FuzzedDataProvider(data)
  base = _SEEDS[fdp.ConsumeIntInRange(0, len(_SEEDS) - 1)]
  op = fdp.ConsumeIntInRange(0, 3)
  if op == 0:  # a cut anywhere
    return base[: fdp.ConsumeIntInRange(0, len(base))]
  if op == 1:  # bytes of the pages changed, the footer intact
    footer = int.from_bytes(base[-8:-4], "little") + 8
    out = bytearray(base)
    for _ in range(fdp.ConsumeIntInRange(1, 8)):
      at = fdp.ConsumeIntInRange(4, max(4, len(base) - footer - 1))
      out[at] = fdp.ConsumeIntInRange(0, 255)
    return bytes(out)
  if op == 2:  # bytes of the footer changed
    out = bytearray(base)
    for _ in range(fdp.ConsumeIntInRange(1, 4)):
      at = fdp.ConsumeIntInRange(max(0, len(base) - 2000), len(base) - 9)
      out[at] = fdp.ConsumeIntInRange(0, 255)
    return bytes(out)
  return _table_program(fdp, base)


_DIR = tempfile.mkdtemp(prefix="twsbr-fuzz-dataset-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
atexit.register(shutil.rmtree, _DIR, True)
_SPEC = None
_GOOD = b""
_SEEDS: list[bytes] = []


def _setup(corpus: str) -> None:
  """The folders the target writes into: a complete campaign, an unfinished one."""
  global _SPEC, _GOOD, _SEEDS
  _SPEC = _spec()
  good = os.path.join(os.path.dirname(os.path.abspath(corpus)), "good-part.parquet")
  if not os.path.exists(good):
    make_seeds(corpus)
  _SEEDS = _seed_files(corpus)
  with open(good, "rb") as f:
    _GOOD = f.read()
  for name in ("complete", "partial", "resume"):
    dataset.open_folder(os.path.join(_DIR, name), _SPEC)


def _check(table) -> None:
  """A result must be consistent: the campaign's columns, each episode once, in order."""
  names = dataset.campaign_schema(os.path.join(_DIR, "complete"))[0].names
  assert table.column_names == names, table.column_names
  ep = table.column("episode").to_pylist()
  assert ep == sorted(set(ep)) and all(0 <= k < _SPEC.n_episodes for k in ep), ep


def _put(path: str, data: bytes) -> None:
  with open(path, "wb") as f:
    f.write(data)


def one_input(data: bytes) -> None:
  if _PLANTED and len(data) > 1024:
    raise ValueError("planted bug")
  if not data.startswith(b"PAR1"):
    data = _program(data)
  # 1. a complete campaign's episodes.parquet (twsbr campaign report, replay)
  _put(os.path.join(_DIR, "complete", dataset.EPISODES), data)
  try:
    _check(dataset.read_rows(os.path.join(_DIR, "complete")))
  except CampaignError:
    pass
  # 2. a part of an unfinished campaign, beside an intact one (report while it runs)
  parts = os.path.join(_DIR, "partial", dataset.PARTS)
  _put(os.path.join(parts, GOOD_PART), _GOOD)
  _put(os.path.join(parts, FUZZ_PART), data)
  try:
    _check(dataset.read_rows(os.path.join(_DIR, "partial")))
  except CampaignError:
    pass
  # 3. the same part when a run resumes: set aside or kept, duplicates dropped or refused
  out = os.path.join(_DIR, "resume")
  parts = os.path.join(out, dataset.PARTS)
  shutil.rmtree(parts)
  os.mkdir(parts)
  _put(os.path.join(parts, GOOD_PART), _GOOD)
  _put(os.path.join(parts, FUZZ_PART), data)
  try:
    notes = dataset.repair(out, _SPEC)
    assert all("\n" not in n for n in notes), notes
    mask = dataset.done_mask(out, _SPEC.n_episodes)
    assert mask[:2].all(), mask  # the intact part's episodes are never lost
    _check(dataset.read_rows(out))
  except CampaignError:
    pass


if __name__ == "__main__":
  if len(sys.argv) == 3 and sys.argv[1] == "--seeds":
    make_seeds(sys.argv[2])
    sys.exit(0)
  corpus = next((a for a in sys.argv[1:] if not a.startswith("-")), None)
  if corpus is None:
    sys.exit("usage: fuzz_dataset.py CORPUS_DIR [libFuzzer options] | --seeds CORPUS_DIR")
  _setup(corpus)
  atheris.Setup(sys.argv, one_input)
  atheris.Fuzz()
