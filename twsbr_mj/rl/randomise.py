"""Domain randomisation for the environments: a campaign's factor block, drawn per episode.

The factors are those of a campaign spec's ``[factors]`` table
(:mod:`twsbr_mj.campaign.factors`: ``robot.<field>``, ``initial.<state>``,
``push.*``, ``voltage.*``, ``reference.*``), given as

* a mapping name -> distribution table, ``{"robot.M": {"dist": "relative", "spread": 0.2}}``;
* or the name or path of a campaign spec, whose ``[factors]`` are taken.

Each reset draws every factor once from the environment's ``np_random``
(so ``reset(seed=s)`` fixes the robot as well as the start) by the inverse CDF
the campaigns use (:meth:`~twsbr_mj.campaign.factors.Distribution.draw`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from twsbr_mj.campaign import factors as fx
from twsbr_mj.campaign.factors import CampaignError, Distribution
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot.params import RobotParams
from twsbr_mj.sim.scenarios import Scenario

# draws of a factor set that the robot or the scenario refuses before giving up
MAX_REDRAWS = 20


def parse(source: Mapping[str, Any] | str | Path | None) -> dict[str, Distribution]:
  """The factors of ``source`` (module docstring) as name -> Distribution; {} for None."""
  if source is None:
    return {}
  if isinstance(source, (str, Path)):
    from twsbr_mj.campaign import spec

    return dict(spec.load(source).factors)
  if not isinstance(source, Mapping):
    raise CampaignError(f"factors must be a table of factor -> distribution or a campaign, got {source!r}")
  out = {}
  for name, table in source.items():
    target = fx.parse_target(name)
    dist = table if isinstance(table, Distribution) else fx.parse_distribution(f"factors.{name!r}", table)
    nominal = fx.nominal(target, RobotParams(), Scenario(name="nominal", duration=1.0))
    if nominal is not None:
      fx.check_support(f"factors.{name!r}", target, dist, nominal)
    out[name] = dist
  return out


def draw(
  factors: Mapping[str, Distribution], rng, params: RobotParams, scenario: Scenario
) -> tuple[RobotParams, Scenario, dict[str, float]]:
  """(params, scenario, values): one draw of every factor from ``rng``
  (a NumPy Generator) applied to ``params`` and ``scenario``; a factor the
  scenario has nothing for (a push factor, no push) is skipped."""
  if not factors:
    return params, scenario, {}
  last: InputError | None = None
  for _ in range(MAX_REDRAWS):
    values = {}
    for name, dist in factors.items():
      nominal = fx.nominal(fx.parse_target(name), params, scenario)
      u = float(rng.random())
      if nominal is not None:
        values[name] = dist.draw(u, nominal)
    try:
      p, s = fx.apply(values, params, scenario)
      return p, s, values
    except InputError as e:
      last = e
  raise CampaignError(f"factors: {MAX_REDRAWS} draws in a row were invalid, the last: {last}")
