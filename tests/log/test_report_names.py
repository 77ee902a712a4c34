"""`twsbr report` draws any log name: one its font lacks (an emoji) warns no more."""

import subprocess
import sys

from twsbr_mj.sim.plots import drawable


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
