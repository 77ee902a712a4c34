"""``twsbr report`` and ``twsbr recover`` (registered by :mod:`twsbr_mj.cli`).

The option definitions are light (argparse only): the handlers import the
reader, the report and mcap when they run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from twsbr_mj.cli.exits import EXIT_FAIL, EXIT_OK
from twsbr_mj.cli.options import Checked
from twsbr_mj.core.outputs import folder_option


def add_arguments(p: argparse.ArgumentParser) -> None:
  """``twsbr report``'s options."""
  p.add_argument("log", metavar="LOG.mcap", help="a log written by 'twsbr run --log' (or recovered)")
  p.add_argument(
    "--out",
    metavar="DIR",
    action=Checked,
    check=folder_option,
    help="folder for the plots and metrics JSON (default: LOG_report next to the log)",
  )
  p.add_argument("--no-plots", action="store_true", help="only recompute and print the metrics")
  p.add_argument("--json", action="store_true", help="print the recomputed metrics as one JSON object")


def run(args) -> int:
  """``twsbr report``: the log's metrics recomputed from it alone, and the standard plots.

  Exit 1 if the log is damaged (what is missing or corrupt named on stderr,
  the metrics of what is left still printed) or its metrics differ from the
  run's; 2 for what is no log, or a ``.part`` still being written.
  """
  import sys

  from twsbr_mj.core.jsonio import dumps
  from twsbr_mj.core.outputs import output_dir
  from twsbr_mj.core.tables import RUN_COLUMNS, format_table
  from twsbr_mj.log import report
  from twsbr_mj.log.lifecycle import is_locked
  from twsbr_mj.log.reader import LogError, read_log
  from twsbr_mj.log.recover import _writer_of

  path = Path(args.log)
  try:
    locked = is_locked(path)
  except OSError:  # a file system without locks: nothing can hold one
    locked = False
  if locked:
    raise LogError(
      f"{str(path)!r} is still being written by {_writer_of(path)}; wait until the run ends "
      f"(it then renames it to {path.name.removesuffix('.part')}) or stop that process first"
    )
  data = read_log(path)
  damage = report.damage(data)
  m = report.recompute(data)
  ok, worst, bad = report.compare(m, data.stored_metrics)
  stem = path.name.removesuffix(".part").removesuffix(".mcap")
  out = output_dir("--out", Path(args.out) if args.out else path.with_name(f"{stem}_report"))
  files = [] if args.no_plots else report.write_plots(data, out, stem=stem)
  files.append(report.write_metrics(m, data.stored_metrics, out, stem=stem))
  rec = data.record
  if args.json:
    print(
      dumps(
        {
          **m,
          "log": str(path),
          "matches_run": ok,
          "max_abs_diff": worst,
          "gaps": data.gaps,
          "damaged_viewer": data.damaged_viewer,
          "damaged": bool(damage),
          "damage": damage,
        }
      )
    )
  else:
    s = rec.settings
    print(
      f"{s.controller_name} on scenario {s.scenario_name!r} ({s.plant}): {rec.status.value}"
      + (f" - {rec.message}" if rec.message else "")
    )
    print(format_table([m], RUN_COLUMNS))
    if data.damaged_viewer:
      print(
        "the log's viewer messages are damaged at t = "
        + ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in data.damaged_viewer)
        + " (the run record is intact; 'twsbr recover' writes a repaired copy)"
      )
    if data.stored_metrics is None:
      print("metrics recomputed from the log; it holds no in-run metrics (the run did not finish)")
    elif ok:
      print(f"metrics recomputed from the log equal the in-run metrics (max |diff| {worst:.3g})")
    for f in files:
      print(f"wrote {f}")
  # one line on stderr, whatever went wrong (a damaged log's metrics differ too)
  problems = [f"the log is damaged: {'; '.join(damage)}"] if damage else []
  if data.stored_metrics is not None and not ok:
    problems.append(
      f"recomputed metrics differ from the in-run metrics: {', '.join(bad)} "
      f"(max |diff| {worst:.3g}" + ("; the log lost rows" if data.gaps else "") + ")"
    )
  if problems:
    print(f"twsbr report: {'; '.join(problems)}", file=sys.stderr)
    return EXIT_FAIL
  return EXIT_OK


def add_recover_arguments(p: argparse.ArgumentParser) -> None:
  """``twsbr recover``'s options (``--out``; ``-o`` / ``--output`` are the same option)."""
  p.add_argument("part", metavar="FILE.mcap.part", help="a log left unfinished by a killed run")
  p.add_argument(
    "--out",
    "-o",
    "--output",
    dest="output",
    metavar="FILE.mcap",
    help="where to write (default: the name without .part)",
  )
  p.add_argument("--force", action="store_true", help="replace the output file if it exists")


def run_recover(args) -> int:
  """``twsbr recover``: exit 1 when the run record lost rows or chunks were corrupt."""
  from twsbr_mj.log.recover import recover

  res = recover(args.part, args.output, force=args.force)
  s = res.stats
  span = "no messages" if res.first_time is None else f"t = {res.first_time:.3f} .. {res.last_time:.3f} s"
  print(
    f"recovered {res.messages} messages on {res.channels} channels ({span}), "
    f"{res.metadata} metadata records, {res.attachments} attachments from {s.chunks} "
    f"complete chunks"
  )
  damage = []
  if not s.footer:
    dropped = f"; the {s.truncated_bytes} bytes of its incomplete last record dropped"
    damage.append(f"the file was {s.cut_short()}" + (dropped if s.truncated_bytes else ""))
  if s.bad_chunks:
    damage.append(
      f"{s.bad_chunks} corrupt chunks skipped (viewer messages at "
      + ", ".join(f"{a / 1e9:.3f}-{b / 1e9:.3f} s" for a, b in s.bad_chunk_spans)
      + ")"
    )
  if s.bad_attachments:
    damage.append(f"{len(s.bad_attachments)} corrupt attachments skipped")
  if res.gaps:
    damage.append(
      "the run record lost rows at t = "
      + ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in res.gaps)
      + f" ({res.lost_s:.3f} s of the run)"
    )
  if res.record_end is not None:
    damage.append(f"the run record ends at t = {res.record_end:.3f} s")
  print("; ".join(damage) if damage else "the input was complete and undamaged")
  where = "is left in place" if res.input_kept else "no longer exists"
  print(f"wrote {res.output} (the input {args.part} {where})")
  return EXIT_FAIL if (res.gaps or s.bad_chunks or s.bad_attachments) else EXIT_OK
