"""One episode of a campaign again, bit-identically, with an MCAP log.

``twsbr campaign replay DIR --episode K --log f.mcap`` rebuilds the spec
from ``DIR/campaign.json``, reruns episode K exactly as a worker ran it
(:func:`twsbr_mj.campaign.episode.run_episode`: the same draws from (master
seed, sample), the same robot, controller and noise) with the MCAP logger
observing, and compares the new row's deterministic columns with the row in
the dataset (:func:`compare`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from twsbr_mj.campaign import dataset
from twsbr_mj.campaign.factors import CampaignError
from twsbr_mj.campaign.schema import FIELDS
from twsbr_mj.campaign.spec import from_identity
from twsbr_mj.core import outputs

OPTION = "--log"  # how the log is named in messages (twsbr campaign replay --log)


def stored_row(out: Path, episode: int) -> dict[str, Any] | None:
  """The dataset's row of ``episode`` (None if it has none yet)."""
  import pyarrow.compute as pc

  table = dataset.read_rows(out)
  hit = table.filter(pc.equal(table.column("episode"), episode))
  return hit.to_pylist()[0] if hit.num_rows else None


def _same(a, b) -> bool:
  if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
    return True
  return a == b and type(a) is type(b)


def compare(stored: dict[str, Any], new: dict[str, Any]) -> list[str]:
  """The deterministic columns and factors whose values differ, as
  'column: stored A, replayed B' (empty: bit-identical)."""
  skip = {f.name for f in FIELDS if not f.deterministic}
  return [
    f"{c}: stored {stored[c]!r}, replayed {new.get(c)!r}"
    for c in stored
    if c not in skip and not _same(stored[c], new.get(c))
  ]


def replay(out: Path, episode: int, *, log: Path | str | None = None, force: bool = False):
  """Rerun ``episode`` of the campaign in ``out``; returns (row, stored row
  or None, differences). ``log``: write the run to this MCAP file (``force``:
  it may replace a regular file; anything else in the way, an empty name or
  one too long is refused first, naming ``--log``). A log that cannot be
  written (a full disk) raises :class:`~twsbr_mj.log.lifecycle.LogWriteError`
  after the run, its ``.part`` kept."""
  from twsbr_mj.campaign.episode import run_episode

  if log is not None:
    from twsbr_mj.log.lifecycle import PART_SUFFIX

    outputs.check_file(OPTION, log, force=force, reserve=len(PART_SUFFIX))
  record = dataset.read_record(out)
  spec = from_identity(record["identity"])
  if not 0 <= episode < spec.n_episodes:
    raise CampaignError(f"--episode {episode}: the campaign has episodes 0..{spec.n_episodes - 1}")
  stored = stored_row(out, episode)
  loggers = []

  def observers_for(robot):
    if log is None:
      return ()
    from twsbr_mj.log.writer import McapLogger

    loggers.append(McapLogger(log, robot=robot, force=force, option=OPTION))
    return tuple(loggers)

  try:
    row = run_episode(spec, episode, observers_for=observers_for)
  finally:
    for logger in loggers:
      logger.close()
  for logger in loggers:
    if logger.write_error is not None:
      raise logger.write_error
  diffs = compare(stored, row) if stored is not None else []
  return row, stored, diffs
