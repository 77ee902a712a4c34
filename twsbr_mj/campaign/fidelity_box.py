"""``twsbr validate --range``: the fidelity checks across a campaign's factor box.

A campaign samples robots from a box of parameters (its ``[factors]`` on
``robot.*``); the analytic model and MuJoCo must agree on every one of them,
not only on the nominal robot. :func:`box_robots` lists the robots checked:

* every corner of the box (2^k for k sampled robot factors), each factor at
  the end of its support (a normal distribution without bounds: its
  0.135 % and 99.865 % quantiles, +-3 std);
* the first ``samples`` robots the campaign itself draws (the same values
  its episodes get: :func:`twsbr_mj.campaign.episode.sample_values`).

:func:`run` checks them on the campaign engine's Dask cluster (a local one
of ``workers`` processes, or ``scheduler``), one :func:`check_robots` task per
few robots, and returns a :class:`BoxReport`: one row per robot and check,
the worst robot per check, and each check's sensitivity to each factor
(:func:`sensitivity`). Factors that are not robot parameters (initial
states, disturbances) do not change the plant and are left out, and said so.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

from twsbr_mj.campaign import factors as fx
from twsbr_mj.campaign.factors import CampaignError
from twsbr_mj.campaign.spec import CampaignSpec

# the quantiles that stand for the ends of an unbounded (normal) factor: +-3 std
TAIL_QUANTILES = (0.00135, 0.99865)
ROBOTS_PER_TASK = 2
MAX_CORNER_FACTORS = 10  # 1024 corners; more is a campaign nobody can check corner by corner


@dataclasses.dataclass(frozen=True)
class BoxRobot:
  """One robot of the box.

  Attributes:
    index: its position in the list (0, 1, ...).
    kind: "corner" or "sample".
    label: "corner -+--++" (one sign per factor, in the spec's order) or
      "sample 17" (the campaign's sample index).
    values: robot field (e.g. "M") -> value, in the factors' units.
  """

  index: int
  kind: str
  label: str
  values: dict[str, float]


def robot_factors(spec: CampaignSpec) -> tuple[list[str], list[str]]:
  """(the spec's factors that set a robot parameter, the others)."""
  robot: list[str] = []
  other: list[str] = []
  for name in spec.factors:
    (robot if fx.parse_target(name).kind == "robot" else other).append(name)
  return robot, other


def _ends(dist: fx.Distribution, nominal: float) -> tuple[float, float]:
  lo, hi = dist.support(nominal)
  if math.isinf(lo) or math.isinf(hi):
    lo, hi = (dist.draw(q, nominal) for q in TAIL_QUANTILES)
  return lo, hi


def box_robots(
  spec: CampaignSpec, *, samples: int
) -> tuple[list[str], dict[str, tuple[float, float]], list[BoxRobot]]:
  """(the robot factors, robot field -> (low, high) of the box, the robots to
  check: the corners, then the campaign's first ``samples`` robots). CampaignError if the spec samples no
  robot parameter or too many for its corners."""
  from twsbr_mj.campaign.episode import sample_values
  from twsbr_mj.robot.params import RobotParams

  names, _ = robot_factors(spec)
  if not names:
    raise CampaignError(
      f"campaign {spec.name!r} samples no robot parameter (no robot.* factor): "
      "every robot it runs is the nominal one"
    )
  if len(names) > MAX_CORNER_FACTORS:
    raise CampaignError(
      f"campaign {spec.name!r} samples {len(names)} robot parameters: {2 ** len(names)} corners; "
      f"at most {MAX_CORNER_FACTORS} factors are checked corner by corner"
    )
  base = RobotParams()
  cell = spec.cells[0]
  fields = [fx.parse_target(n).field for n in names]
  # a robot factor's nominal value is the robot's own parameter (never None)
  ends = {f: _ends(spec.factors[n], float(getattr(base, f))) for n, f in zip(names, fields)}
  robots: list[BoxRobot] = []
  for signs in itertools.product((0, 1), repeat=len(names)):
    values = {f: ends[f][s] for f, s in zip(fields, signs)}
    label = "corner " + "".join("-+"[s] for s in signs)
    robots.append(BoxRobot(len(robots), "corner", label, values))
  for k in range(samples):
    drawn = sample_values(spec, k, cell)
    values = {f: float(drawn[n]) for n, f in zip(names, fields)}
    robots.append(BoxRobot(len(robots), "sample", f"sample {k}", values))
  return names, ends, robots


def check_robots(
  robots: Sequence[BoxRobot], lines: Sequence[str] | None, options: dict[str, Any] | None
) -> list[dict[str, Any]]:
  """The check rows of ``robots`` (a Dask task): :func:`twsbr_mj.fidelity.validate.validate`
  on each, no plots. A robot that cannot be built is one row of status "error"."""
  from twsbr_mj.core.errors import InputError
  from twsbr_mj.fidelity.validate import validate
  from twsbr_mj.robot.mjmodel import SimOptions
  from twsbr_mj.robot.params import RobotParams

  sim_options = SimOptions(**options) if options else None
  rows: list[dict[str, Any]] = []
  for r in robots:
    head = {"robot": r.index, "kind": r.kind, "label": r.label, **r.values}
    t0 = time.perf_counter()
    try:
      report = validate(params=RobotParams().replace(**r.values), options=sim_options, out=None, lines=lines)
    except InputError as e:
      rows.append({**head, "check": "", "name": "", "status": "error", "detail": str(e), "elapsed_s": 0.0})
      continue
    elapsed = time.perf_counter() - t0
    for c in report.checks:
      rows.append(
        {
          **head,
          "check": c.id,
          "name": c.name,
          "value": c.value,
          "tolerance": c.tolerance,
          "unit": c.unit,
          "status": c.status,
          "detail": c.detail,
          "elapsed_s": elapsed,
        }
      )
  return rows


def sensitivity(rows: Sequence[dict[str, Any]], fields: Sequence[str], ends: dict[str, tuple[float, float]]):
  """Per factor, the change in log10 of a check's error from the box's middle
  to the factor's upper end, all other factors fixed: the coefficients of a
  least-squares fit of log10(value) on the factors scaled to [-1, 1] over the
  robots (None when fewer robots than factors + 2 have a positive value)."""
  import numpy as np

  pts = [(r, r["value"]) for r in rows if r.get("value") is not None and r["value"] > 0]
  if len(pts) < len(fields) + 2:
    return None
  X = np.array(
    [[(r[f] - sum(ends[f]) / 2) / ((ends[f][1] - ends[f][0]) / 2) for f in fields] for r, _ in pts]
  )
  y = np.log10([v for _, v in pts])
  coef, *_ = np.linalg.lstsq(np.column_stack([np.ones(len(pts)), X]), y, rcond=None)
  return {f: float(b) for f, b in zip(fields, coef[1:])}


@dataclasses.dataclass
class BoxReport:
  """What :func:`run` found.

  Attributes:
    spec: the campaign's name.
    factors: the robot factors (spec names, e.g. "robot.M").
    ends: robot field -> (low, high) of the box.
    robots: the robots checked.
    rows: one per robot and check (:func:`check_robots`).
    left_out: the spec's factors that set no robot parameter.
    wall_s: wall time [s]; workers: the cluster's workers.
    physics: the SimOptions fields every robot was simulated with.
  """

  spec: str
  factors: list[str]
  ends: dict[str, tuple[float, float]]
  robots: list[BoxRobot]
  rows: list[dict[str, Any]]
  left_out: list[str]
  wall_s: float = 0.0
  workers: int = 0
  physics: dict[str, Any] = dataclasses.field(default_factory=dict)

  @property
  def errors(self) -> list[dict[str, Any]]:
    return [r for r in self.rows if r["status"] == "error"]

  def checks(self) -> list[dict[str, Any]]:
    """Per check with a tolerance, in table order: its worst robot, how many
    fail, and its sensitivity per factor."""
    from twsbr_mj.fidelity.checks import FAIL

    fields = list(self.ends)
    by_id: dict[str, list[dict[str, Any]]] = {}
    for r in self.rows:
      if r["check"] and r.get("tolerance") is not None:
        by_id.setdefault(r["check"], []).append(r)
    out = []
    for cid, rows in by_id.items():
      finite = [r for r in rows if r["value"] is not None and math.isfinite(r["value"])]
      worst = max(finite, key=lambda r: r["value"]) if finite else rows[0]
      out.append(
        {
          "check": cid,
          "name": rows[0]["name"],
          "tolerance": rows[0]["tolerance"],
          "unit": rows[0]["unit"],
          "robots": len(rows),
          "failed": sum(r["status"] == FAIL for r in rows),
          "worst": worst["value"],
          "worst_robot": {"robot": worst["robot"], "label": worst["label"], **{f: worst[f] for f in fields}},
          "sensitivity": sensitivity(rows, fields, self.ends),
        }
      )
    return out

  @property
  def passed(self) -> bool:
    return not self.errors and all(c["failed"] == 0 for c in self.checks())

  @property
  def exit_code(self) -> int:
    return 0 if self.passed else 1

  def as_dict(self) -> dict[str, Any]:
    return {
      "passed": self.passed,
      "campaign": self.spec,
      "factors": self.factors,
      "box": {f: list(v) for f, v in self.ends.items()},
      "left_out": self.left_out,
      "robots": len(self.robots),
      "corners": sum(r.kind == "corner" for r in self.robots),
      "samples": sum(r.kind == "sample" for r in self.robots),
      "wall_s": self.wall_s,
      "workers": self.workers,
      "physics": self.physics,
      "checks": self.checks(),
      "errors": [{"label": r["label"], "detail": r["detail"]} for r in self.errors],
    }


def run(
  spec: CampaignSpec,
  *,
  samples: int,
  lines: Sequence[str] | None = None,
  options: dict[str, Any] | None = None,
  workers: int | None = None,
  scheduler: str | None = None,
  on_progress: Callable[[int, int], None] | None = None,
) -> BoxReport:
  """Check every robot of ``spec``'s box (:func:`box_robots`) on a Dask
  cluster (a local one of ``workers`` processes, or the one at
  ``scheduler``); ``options``: SimOptions fields for every robot;
  ``on_progress(done, total)`` after each task."""
  from twsbr_mj.campaign import engine

  names, ends, robots = box_robots(spec, samples=samples)
  left_out = [n for n in spec.factors if n not in names]  # what leaves the plant as it is
  t0 = time.perf_counter()
  if scheduler:
    client, cluster = engine.connect(scheduler), None
  else:
    client, cluster = engine.local_cluster(workers)
  try:
    from distributed import as_completed

    n_workers = len(client.scheduler_info().get("workers", {}))
    tasks = [robots[i : i + ROBOTS_PER_TASK] for i in range(0, len(robots), ROBOTS_PER_TASK)]
    lines_list = None if lines is None else list(lines)
    futures = [client.submit(check_robots, t, lines_list, options, pure=False) for t in tasks]
    rows: list[dict[str, Any]] = []
    for done, fut in enumerate(as_completed(futures), 1):
      rows += fut.result()
      if on_progress is not None:
        on_progress(done, len(futures))
  finally:
    client.close()
    if cluster is not None:
      cluster.close()
  rows.sort(key=lambda r: r["robot"])
  physics = dict(spec.physics, **(options or {}))
  wall = time.perf_counter() - t0
  return BoxReport(spec.name, names, ends, robots, rows, left_out, wall, n_workers, physics)
