"""`twsbr report` draws any log name: one its font lacks (an emoji) warns no more."""

import subprocess
import sys

import pytest

from twsbr_mj.sim.plots import drawable


@pytest.mark.slow
def test_a_name_with_an_emoji_is_plotted_without_a_warning(tmp_path):
  log = tmp_path / "run\N{ROCKET}.mcap"
  run = [sys.executable, "-m", "twsbr_mj.cli"]
  r = subprocess.run([*run, "run", "--scenario", "tilt", "--log", str(log)], capture_output=True, text=True)
  assert r.returncode == 0, r.stderr
  # before: "UserWarning: Glyph 128640 (\N{ROCKET}) missing from font(s) DejaVu Sans." on stderr
  r = subprocess.run(
    [sys.executable, "-W", "error", *run[1:], "report", str(log)], capture_output=True, text=True
  )
  assert r.returncode == 0 and r.stderr == "", r.stderr
  assert (tmp_path / "run\N{ROCKET}_report" / "run\N{ROCKET}_response.png").stat().st_size > 10_000


def test_drawable_keeps_what_the_font_has_and_marks_the_rest():
  assert drawable("psi \N{GREEK SMALL LETTER PSI} [rad]") == "psi \N{GREEK SMALL LETTER PSI} [rad]"
  assert drawable("run\N{ROCKET}") == "run\N{REPLACEMENT CHARACTER}"
  assert drawable("a\udcff") == "a\N{REPLACEMENT CHARACTER}"  # a non-UTF-8 byte of a file name


@pytest.mark.slow
def test_a_full_disk_while_plotting_is_one_line_and_keeps_the_previous_plots(tmp_path):
  """The plots and the metrics JSON are written to a temporary file and renamed:
  a write that fails (here: a file-size limit, as a full disk) is one line
  naming the file, and what an earlier report wrote stays whole."""
  import resource

  log = tmp_path / "r.mcap"
  run = [sys.executable, "-m", "twsbr_mj.cli"]
  assert (
    subprocess.run([*run, "run", "--scenario", "tilt", "--log", str(log)], capture_output=True).returncode
    == 0
  )
  assert subprocess.run([*run, "report", str(log)], capture_output=True).returncode == 0
  png = tmp_path / "r_report" / "r_response.png"
  before = png.read_bytes()

  def limit():
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

  r = subprocess.run([*run, "report", str(log)], capture_output=True, text=True, preexec_fn=limit)
  assert r.returncode == 2, r.stderr
  lines = r.stderr.strip().splitlines()
  assert len(lines) == 1 and "r_response.png" in lines[0] and "Traceback" not in r.stderr, r.stderr
  assert png.read_bytes() == before
  assert not [p for p in png.parent.iterdir() if p.name.startswith(".")]  # no temporary file left
