"""The files given to ``twsbr report`` and ``twsbr recover``: random bytes and
damaged real logs (invariant: strategies.py)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from strategies import Expect, _settings, check, invoke, path_name

from twsbr_mj import cli


@pytest.fixture(scope="module")
def real_log(tmp_path_factory, short_scenario):
  """One real log of the short scenario, to be mutated (an input, not a result)."""
  path = tmp_path_factory.mktemp("real") / "real.mcap"
  assert cli.main(["run", "--scenario", str(short_scenario), "--log", str(path)]) == 0
  return path.read_bytes()


@st.composite
def log_files(draw, real: bytes):
  kind = draw(st.sampled_from(["random", "magic", "cut", "flip", "flip_cut"]))
  if kind == "random":
    return draw(st.binary(max_size=300))
  if kind == "magic":
    return b"\x89MCAP0\r\n" + draw(st.binary(max_size=300))
  data = bytearray(real)
  if kind in ("flip", "flip_cut"):
    for _ in range(draw(st.integers(1, 8))):
      i = draw(st.integers(0, len(data) - 1))
      data[i] ^= draw(st.integers(1, 255))
  if kind in ("cut", "flip_cut"):
    data = data[: draw(st.integers(0, len(data)))]
  return bytes(data)


@_settings(40)
@given(st.data())
def test_report_and_recover_any_file(capfd, workdir, real_log, tmp_path_factory, data):
  """``twsbr report FILE --no-plots`` and ``twsbr recover FILE -o OUT`` of
  random bytes and of damaged real logs: 0, 1 (documented) or 2 naming the file."""
  blob = data.draw(log_files(real_log))
  folder = tmp_path_factory.mktemp("logfile")
  path = folder / data.draw(st.sampled_from(["x.mcap", "x.mcap.part", "x"]))
  path.write_bytes(blob)
  files = {path: blob}
  extra = ["--json"] if data.draw(st.booleans()) else []
  res = invoke(capfd, workdir, ["report", str(path), "--no-plots", *extra], files)
  check(res, Expect(varied=[path_name(path)], codes=(0, 1, 2)), command="report")
  out = folder / "out.mcap"
  res = invoke(capfd, workdir, ["recover", str(path), "-o", str(out)], files)
  check(res, Expect(varied=[path_name(path), path_name(out)], codes=(0, 1, 2)), command="recover")
  assert path.read_bytes() == blob, f"recover changed its input\n{res.explain()}"
  if res.code == 2:
    assert not out.exists(), f"a refused recover left its output\n{res.explain()}"
