"""``twsbr report`` and ``twsbr recover`` (registered by :mod:`twsbr_mj.cli`)."""

from __future__ import annotations

import argparse
from pathlib import Path

EXIT_OK, EXIT_FAIL = 0, 1


def _add_report(p: argparse.ArgumentParser) -> None:
  p.add_argument("log", metavar="LOG.mcap", help="a log written by 'twsbr run --log' (or recovered)")
  p.add_argument("--out", metavar="DIR",
                 help="folder for the plots and metrics JSON (default: LOG_report next to the log)")
  p.add_argument("--no-plots", action="store_true", help="only recompute and print the metrics")
  p.add_argument("--json", action="store_true", help="print the recomputed metrics as one JSON object")


def _cmd_report(args) -> int:
  from twsbr_mj.cli import RUN_COLUMNS, format_table
  from twsbr_mj.jsonio import dumps
  from twsbr_mj.log import report
  from twsbr_mj.log.reader import read_log

  path = Path(args.log)
  data = read_log(path)
  m = report.recompute(data)
  ok, worst, bad = report.compare(m, data.stored_metrics)
  stem = path.name.removesuffix(".part").removesuffix(".mcap")
  out = Path(args.out) if args.out else path.with_name(f"{stem}_report")
  files = [] if args.no_plots else report.write_plots(data, out, stem=stem)
  files.append(report.write_metrics(m, data.stored_metrics, out, stem=stem))
  ep = data.episode
  if args.json:
    print(dumps({**m, "log": str(path), "matches_run": ok, "max_abs_diff": worst}))
  else:
    print(f"{ep.meta.get('controller', '?')} on scenario {ep.meta.get('scenario', '?')!r} "
          f"({ep.meta.get('plant', '?')}): {ep.status.value}" + (f" - {ep.message}" if ep.message else ""))
    print(format_table([m], RUN_COLUMNS))
    if data.stored_metrics is None:
      print("metrics recomputed from the log; it holds no in-run metrics (the run did not finish)")
    elif ok:
      print(f"metrics recomputed from the log equal the in-run metrics (max |diff| {worst:.3g})")
    for f in files:
      print(f"wrote {f}")
  if data.stored_metrics is not None and not ok:
    import sys
    print(f"twsbr report: recomputed metrics differ from the in-run metrics: {', '.join(bad)} "
          f"(max |diff| {worst:.3g}; was the log written below the physics rate?)", file=sys.stderr)
    return EXIT_FAIL
  return EXIT_OK


def _add_recover(p: argparse.ArgumentParser) -> None:
  p.add_argument("part", metavar="FILE.mcap.part", help="a log left unfinished by a killed run")
  p.add_argument("-o", "--output", metavar="FILE.mcap",
                 help="where to write (default: the name without .part)")
  p.add_argument("--force", action="store_true", help="replace the output file if it exists")


def _cmd_recover(args) -> int:
  from twsbr_mj.log.recover import recover

  res = recover(args.part, args.output, force=args.force)
  s = res.stats
  span = ("no messages" if res.first_time is None
          else f"t = {res.first_time:.3f} .. {res.last_time:.3f} s")
  state = "the input was complete" if s.complete else f"{s.truncated_bytes} trailing bytes dropped"
  print(f"recovered {res.messages} messages on {res.channels} channels ({span}), "
        f"{res.metadata} metadata records, {res.attachments} attachments from {s.chunks} "
        f"complete chunks; {state}" + (f"; {s.bad_chunks} corrupt chunks skipped" if s.bad_chunks else ""))
  print(f"wrote {res.output} (the input {args.part} is left in place)")
  return EXIT_OK


CLI_COMMANDS = {
    "report": (_add_report, _cmd_report,
               "recompute the metrics of an MCAP log and write the standard plots"),
    "recover": (_add_recover, _cmd_recover,
                "turn the .part left by a killed run into a valid MCAP with every complete chunk"),
}
