"""``twsbr campaign``: run a campaign on Dask, report it, replay one episode.

::

  twsbr campaign [run] SPEC.toml|robustness|push|pulse|delay [--out DIR] [--smoke]
                 [--workers N | --scheduler tcp://HOST:PORT] [--batch N] [--quiet]
  twsbr campaign report DIR [--no-figures]
  twsbr campaign replay DIR --episode K [--log FILE.mcap] [--force]

(``run`` may be left out: ``twsbr campaign robustness`` runs it.) One parser
takes every option, so that an option given to the wrong sub-command is
refused in one line naming it.

Rerunning the first form with the same spec and ``--out`` resumes: episodes
that have a row are not run again. The report is written at the end of a
campaign (unless ``--no-report``) and by ``report``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twsbr_mj.cli.exits import EXIT_FAIL, EXIT_INTERRUPTED, EXIT_OK
from twsbr_mj.cli.options import Checked, add_cluster_arguments, check_cluster
from twsbr_mj.core import validators
from twsbr_mj.core.errors import UsageError
from twsbr_mj.core.outputs import folder_option

DEFAULT_OUT = Path("out/campaign")
ACTIONS = ("run", "report", "replay")


def _positive_int(name: str, value) -> int:
  return validators.positive_int(name, value, error=UsageError)


def _seconds(name: str, value) -> float:
  return validators.positive(name, value, unit="s", error=UsageError)


def _episode(name: str, value) -> int:
  return validators.positive_int(name, value, minimum=0, error=UsageError)


def add_arguments(p: argparse.ArgumentParser) -> None:
  p.usage = (
    "twsbr campaign [run] SPEC.toml|robustness|push|pulse|delay [--out DIR] [--smoke] "
    "[--workers N | --scheduler ADDRESS] [--batch N] [--quiet] [--no-report]\n"
    "       twsbr campaign report DIR [--no-figures]\n"
    "       twsbr campaign replay DIR --episode K [--log FILE.mcap] [--force]"
  )
  p.add_argument(
    "what",
    metavar="run|report|replay|SPEC",
    help="run SPEC (a campaign file or built-in name: robustness, push, pulse, delay; 'run' may be "
    "left out), or report / replay followed by the campaign's folder",
  )
  p.add_argument(
    "folder", nargs="?", metavar="SPEC|DIR", help="run: the spec; report, replay: the campaign folder"
  )
  p.add_argument(
    "--out",
    default=None,
    action=Checked,
    check=folder_option,
    help=f"output folder (default {DEFAULT_OUT}/NAME, NAME_smoke with --smoke)",
  )
  p.add_argument("--smoke", action="store_true", help="the spec's [smoke] size (CI)")
  add_cluster_arguments(p)
  p.add_argument(
    "--batch",
    type=int,
    default=None,
    action=Checked,
    check=_positive_int,
    help="episodes per Dask task (default: the spec's batch, else 4)",
  )
  p.add_argument("--quiet", action="store_true", help="no progress bar")
  p.add_argument(
    "--flush-seconds",
    type=float,
    default=5.0,
    action=Checked,
    check=_seconds,
    help="the longest a finished row waits in the driver's memory before it is written (default 5)",
  )
  p.add_argument("--no-report", action="store_true", help="do not write the report at the end")
  p.add_argument("--no-figures", action="store_true", help="report without PNG figures")
  p.add_argument(
    "--episode", type=int, default=None, action=Checked, check=_episode, help="replay: the episode index"
  )
  p.add_argument("--log", default=None, metavar="FILE.mcap", help="replay: write an MCAP log")
  p.add_argument("--force", action="store_true", help="replay: let --log replace a file")


def _refuse(args, options: dict[str, bool], what: str) -> None:
  given = [opt for opt, on in options.items() if on]
  if given:
    raise UsageError(
      f"{', '.join(given)} {'does' if len(given) == 1 else 'do'} not apply to twsbr campaign {what}"
    )


def _folder(args, what: str) -> Path:
  if not args.folder:
    raise UsageError(f"twsbr campaign {what} needs the campaign's folder: twsbr campaign {what} DIR")
  path = Path(args.folder)
  if not path.is_dir():
    raise UsageError(f"DIR {args.folder!r} is not a folder")
  return path


def _report(out: Path, *, figures: bool) -> None:
  from twsbr_mj.campaign.report import format_report, write_report

  summary, paths = write_report(out, figures=figures)
  print(format_report(summary))
  print(f"report: {out / 'report'} ({len(paths)} files)")


def run(args) -> int:
  """``twsbr campaign run|report|replay`` (in any case, as every name)."""
  if args.what.strip().lower() in ACTIONS:
    args.what = args.what.strip().lower()
  run_only = {
    "--smoke": args.smoke,
    "--workers": args.workers is not None,
    "--scheduler": args.scheduler is not None,
    "--batch": args.batch is not None,
    "--quiet": args.quiet,
    "--flush-seconds": args.flush_seconds != 5.0,
    "--no-report": args.no_report,
    "--out": args.out is not None,
  }
  replay_only = {"--episode": args.episode is not None, "--log": args.log is not None, "--force": args.force}
  if args.what == "report":
    _refuse(args, {**run_only, **replay_only}, "report")
    out = _folder(args, "report")
    from twsbr_mj.campaign import dataset

    dataset.read_record(out)  # a folder that is no campaign: one line
    _report(out, figures=not args.no_figures)
    return EXIT_OK
  if args.what == "replay":
    _refuse(args, {**run_only, "--no-figures": args.no_figures}, "replay")
    return _replay(args)
  if args.what == "run":
    if not args.folder:
      raise UsageError("twsbr campaign run needs a spec: twsbr campaign run SPEC.toml|NAME")
    args.what, args.folder = args.folder, None
  _refuse(args, replay_only, "run")
  if args.folder is not None:
    raise UsageError(f"unexpected argument {args.folder!r}: give the output folder with --out")
  check_cluster(args)
  return _run_spec(args)


def _run_spec(args) -> int:
  from twsbr_mj.campaign import spec as specs

  spec = specs.load(args.what, smoke=args.smoke)
  out = Path(args.out) if args.out else DEFAULT_OUT / (spec.name + ("_smoke" if args.smoke else ""))
  from twsbr_mj.campaign import engine
  from twsbr_mj.campaign.progress import Progress

  progress = Progress(enabled=False if args.quiet else None)
  where = args.scheduler or f"a local cluster of {args.workers or 'all'} workers"

  def started() -> None:  # the folder checked and locked, the scheduler reached
    print(
      f"campaign {spec.name!r}: {spec.n_episodes} episodes ({spec.samples} samples x "
      f"{len(spec.cells)} cells x {len(spec.controllers)} controllers) on {where}; rows in "
      f"{out}",
      file=sys.stderr,
      flush=True,
    )

  from twsbr_mj.sim.interrupt import StopOnSignal

  # engine.run refuses a folder for another spec, a folder another run holds
  # and a scheduler it cannot reach before it writes anything or calls started()
  try:
    with StopOnSignal() as stop:
      outcome = engine.run(
        spec,
        out,
        workers=args.workers,
        scheduler=args.scheduler,
        batch=args.batch,
        on_progress=progress,
        flush_seconds=args.flush_seconds,
        stop=stop,
        on_start=started,
      )
  except OSError as e:
    if not args.scheduler:
      raise
    raise UsageError(f"--scheduler {args.scheduler!r}: {e}") from None  # the scheduler was lost
  finally:
    progress.close()
  print(
    f"campaign {spec.name!r}: {outcome.status}; ran {outcome.ran} episodes "
    f"({outcome.skipped} already done), {outcome.falls} falls, {outcome.errors} "
    f"invalid/error; {outcome.wall_s:.1f} s on {outcome.workers} workers, the episodes took "
    f"{outcome.episode_s:.1f} s summed",
    file=sys.stderr,
  )
  if outcome.status != "complete":
    print(
      f"twsbr campaign: interrupted by {stop.name or 'a signal'}; rerun the same command to resume ({out})",
      file=sys.stderr,
    )
    return stop.exit_code or EXIT_INTERRUPTED
  if not args.no_report:
    _report(out, figures=not args.no_figures)
  return EXIT_OK


def _replay(args) -> int:
  out = _folder(args, "replay")
  if args.episode is None:
    raise UsageError("twsbr campaign replay needs --episode K")
  log = args.log  # checked by replay() before any work: an empty name, one too long, a non-file
  from twsbr_mj.campaign.replay import replay

  row, stored, diffs = replay(out, args.episode, log=log, force=args.force)
  print(
    f"episode {row['episode']}: {row['controller']} on {row['cell_label']} (sample "
    f"{row['sample']}): {row['status']}" + (f" - {row['message']}" if row["message"] else "")
  )
  print(f"max|psi| {row['max_abs_psi']:.6g} rad, max|u| {row['max_abs_u']:.6g} V")
  if log is not None:
    print(f"log: {log}")
  if stored is None:
    print("the dataset has no row for this episode yet: nothing to compare")
    return EXIT_OK
  if diffs:
    print("replay differs from the dataset row:\n  " + "\n  ".join(diffs), file=sys.stderr)
    return EXIT_FAIL
  print("identical to the dataset row (every deterministic column)")
  return EXIT_OK
