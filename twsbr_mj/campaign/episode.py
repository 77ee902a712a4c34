"""One campaign episode: (spec, index) -> one dataset row.

The robot of a sample is the nominal :class:`~twsbr_mj.robot.params.RobotParams`
with the sample's factors applied; the controllers and estimators are
designed on the *nominal* robot, as on a real robot whose true parameters are
unknown (that is what a robustness campaign measures). Everything an episode
draws comes from (master seed, sample index) (:mod:`.factors`), so the row's
deterministic columns (:data:`~.schema.DETERMINISTIC`) do not depend on
which worker runs it, in which batch or in which order.

Nothing an episode does raises: a sampled robot or scenario that is refused
is a row with status ``invalid``, a run that falls or diverges has the run's
status, and any other exception is a row with status ``error`` and the
exception as its message.
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from twsbr_mj.campaign import factors as fx
from twsbr_mj.campaign.schema import FIELD, FIELDS, METRIC_NAMES
from twsbr_mj.campaign.spec import CampaignSpec, from_identity
from twsbr_mj.core.errors import InputError
from twsbr_mj.robot.params import RobotParams

BOUND_TOL = 1e-6  # relative tolerance of the violation flags
# [bytes] the records of a task's episodes in lock step together at most: a task of long
# episodes runs in several groups, so a worker holds no more than one long run would
LOCKSTEP_MEMORY = 512 * 2**20
# a failed solve at |psi| beyond this [rad] is "at an unrecoverable state": DAQP reports the
# always-feasible soft QP infeasible only once the prediction grows as 2.1^N, after |psi| ~ 0.15
# (../shared/docs/ROBUST_NOTES.md); below it a failure is the solver's own
UNRECOVERABLE_PSI = 0.1
_DEFAULTS = {"int64": 0, "float64": math.nan, "string": "", "bool": False}


def sample_values(spec: CampaignSpec, sample: int, cell) -> dict[str, float]:
  """The factor values of ``sample`` in ``cell``: the sweep point's, then
  each sampled factor drawn from its own stream (name -> value)."""
  values = dict(cell.sweep)
  base = RobotParams()
  for name, dist in spec.factors.items():
    nom = fx.nominal(fx.parse_target(name), base, cell.scenario)
    values[name] = dist.draw(fx.quantile(spec.seed, sample, name), nom)
  return values


def blank_row() -> dict[str, Any]:
  """A row with every field at its empty value (NaN, 0, "", False)."""
  return {f.name: _DEFAULTS[f.type] for f in FIELDS}


def identity_row(spec: CampaignSpec, episode: int) -> dict[str, Any]:
  """A blank row of ``episode`` with what identifies it filled in: indices,
  labels, the noise seed, the factor values and the worker."""
  sample, cell, entry = spec.locate(episode)
  row = blank_row()
  row.update(
    episode=int(episode),
    sample=int(sample),
    cell=int(cell.index),
    cell_label=cell.label,
    controller=entry.key,
    scenario=cell.scenario.name,
    sensing=cell.sensing.label,
    noise_seed=fx.noise_seed(spec.seed, sample),
    worker=f"{socket.gethostname()}:{os.getpid()}",
  )
  row.update({n.replace(".", "_"): float(v) for n, v in sample_values(spec, sample, cell).items()})
  return row


def _float(v) -> float:
  return math.nan if v is None else float(v)


def _fill_metrics(row: dict, m: dict) -> None:
  cast = {"int64": int, "float64": float, "bool": bool}
  for name in METRIC_NAMES:
    if m.get(name) is not None:
      row[name] = cast[FIELD[name].type](m[name])
  row["compute_median_us"] = _float(m.get("compute_median_us"))
  row["compute_p99_us"] = _float(m.get("compute_p99_us"))


def _bounds(row: dict, controller) -> None:
  u_bound = getattr(controller, "u_limit", None)
  settings = controller.settings() if hasattr(controller, "settings") else {}
  psi_bound = settings.get("psi_limit")
  row["u_bound"] = _float(u_bound)
  row["psi_bound"] = _float(psi_bound)
  if u_bound is not None and math.isfinite(row["max_abs_u_cmd"]):
    row["violates_u"] = row["max_abs_u_cmd"] > u_bound * (1 + BOUND_TOL)
  if psi_bound is not None:
    row["violates_psi_ctrl"] = bool(row["max_abs_psi_ctrl"] > psi_bound * (1 + BOUND_TOL))
    row["violates_psi"] = bool(row["max_abs_psi"] > psi_bound * (1 + BOUND_TOL))


def _fidelity(row: dict, robot, plant: str) -> None:
  """The sampled robot's fidelity verdict (:mod:`twsbr_mj.fidelity.verdict`),
  once per robot in this worker; on the analytic plant the plant is the model."""
  if plant != "mujoco":
    row.update(fidelity_eig_rel=math.nan, fidelity_psi_rad=math.nan, fidelity_ok=True)
    return
  from twsbr_mj.fidelity.verdict import cached_verdict

  v = cached_verdict(robot.params, robot.options)
  row.update(fidelity_eig_rel=v.eig_rel, fidelity_psi_rad=v.psi_rad, fidelity_ok=v.ok)


def _explain(row: dict, rec, controller, params, delay: float) -> None:
  """The columns that explain a fall: the law's spectral radius on the sampled
  robot, and the solver failures split at :data:`UNRECOVERABLE_PSI`."""
  import numpy as np

  from twsbr_mj.controllers import linear_law
  from twsbr_mj.controllers.base import ControlStatus

  try:
    row["spectral_radius"] = linear_law.spectral_radius(controller, params, delay=delay)
  except (TypeError, ValueError, np.linalg.LinAlgError):  # no linear law known (a learned policy)
    row["spectral_radius"] = math.nan
  failed = np.asarray(rec.ctrl_status) == int(ControlStatus.FAILED)
  lost = np.abs(np.asarray(rec.xc)[:, 1]) >= UNRECOVERABLE_PSI
  row["solver_failures_unrecoverable"] = int(np.sum(failed & lost))
  row["solver_failures_real"] = int(np.sum(failed & ~lost))


@dataclasses.dataclass
class _Started:
  """An episode checked and ready to run: its row so far and its run plan."""

  row: dict[str, Any]
  plan: Any  # twsbr_mj.sim.runner.RunPlan
  params: RobotParams
  delay: float
  observers: Sequence
  spent: float  # [s] of the wall time so far that was this episode's


def _start(
  spec: CampaignSpec,
  episode: int,
  *,
  slot: int,
  observers_for: Callable[[Any], Sequence] | None,
  robot_cache: dict | None,
) -> _Started | dict[str, Any]:
  """Episode ``episode`` up to its checked run plan, or its finished row when
  it ends before running (``invalid``: a refused robot or run; ``error``)."""
  from twsbr_mj.controllers import catalog
  from twsbr_mj.robot.mjmodel import RobotModel
  from twsbr_mj.sim import runner as sim
  from twsbr_mj.sim.record import MetricOptions

  t0 = time.perf_counter()
  row = identity_row(spec, episode)
  sample, cell, entry = spec.locate(episode)
  values = sample_values(spec, sample, cell)
  try:
    try:
      params, scenario = fx.apply(values, RobotParams(), cell.scenario)
      robot = robot_cache.get(params) if robot_cache is not None else None
      if robot is None:
        robot = RobotModel(params, spec.sim_options)
        if robot_cache is not None:
          if len(robot_cache) > 8:  # episodes are sample-major: few robots per task
            robot_cache.clear()
          robot_cache[params] = robot
    except InputError as e:
      return _ended(_invalid(row, e), t0)
    nominal = RobotParams()
    # designed once per worker (the spec's check designed it already): reset by the run;
    # episodes under way at once each hold their own (slot)
    controller = catalog.build(entry.kind, nominal, entry.options, cache=True, slot=slot)
    se = cell.sensing
    loop: dict[str, Any] = {}
    if not se.profile.ideal or se.delay:
      from twsbr_mj import estimators

      loop = {
        "sensing": se.profile,
        "estimator": estimators.make(se.estimator, nominal, se.profile),
        "delay": se.delay,
        "seed": row["noise_seed"],
      }
    preview = getattr(controller, "preview", 0)
    plan = sim.plan(
      robot,
      controller,
      scenario,
      plant=sim.make_plant(robot, spec.plant),
      metrics=MetricOptions(u_limit=getattr(controller, "u_limit", None), lead=preview * controller.Ts),
      **loop,
    )
    observers = observers_for(robot) if observers_for else ()
  except InputError as e:  # e.g. a sampled robot the controller cannot be run on
    return _ended(_invalid(row, e), t0)
  except Exception as e:  # noqa: BLE001 - a campaign reports a broken episode, it does not crash
    return _ended(_broken(row, e), t0)
  return _Started(row, plan, params, se.delay, observers, time.perf_counter() - t0)


def _invalid(row: dict, e: InputError) -> dict:
  row.update(status="invalid", message=" ".join(str(e).splitlines()))
  return row


def _broken(row: dict, e: BaseException) -> dict:
  row.update(status="error", message=f"{type(e).__name__}: {' '.join(str(e).splitlines())}")
  return row


def _ended(row: dict, t0: float) -> dict:
  row["wall_s"] = time.perf_counter() - t0
  return row


def _finish(ep: _Started, rec) -> dict[str, Any]:
  """The row of a started episode from its run's record (or the exception its run raised)."""
  t0 = time.perf_counter()
  row, plan = ep.row, ep.plan
  try:
    if isinstance(rec, BaseException):
      raise rec
    m = rec.metrics()
    if rec.settings.n_meas:
      from twsbr_mj.sensing.quality import estimation_error

      m.update(estimation_error(rec))
    row.update(status=rec.status.value, message=rec.message, end_time=float(rec.end_time))
    _fill_metrics(row, m)
    _bounds(row, plan.controller)
    _explain(row, rec, plan.controller, ep.params, ep.delay)
    _fidelity(row, plan.robot, plan.plant.kind)
  except InputError as e:
    _invalid(row, e)
  except Exception as e:  # noqa: BLE001 - a campaign reports a broken episode, it does not crash
    _broken(row, e)
  # its own work, with its share of each lock-step rollout call (twsbr_mj.sim.lockstep)
  row["wall_s"] = ep.spent + time.perf_counter() - t0
  return row


def run_episodes(
  spec: CampaignSpec,
  episodes: Iterable[int],
  *,
  observers_for: Callable[[Any], Sequence] | None = None,
  robot_cache: dict | None = None,
) -> list[dict[str, Any]]:
  """The rows of ``episodes`` of ``spec``, their runs in lock step
  (:func:`twsbr_mj.sim.lockstep.execute_together`): equal, in every
  deterministic column, to :func:`run_episode` of each alone.

  ``observers_for``: optional ``f(robot) -> observers`` of each run (the
  MCAP logger of ``twsbr campaign replay``).
  ``robot_cache``: sample -> compiled robot, shared by the episodes (one
  compile per sample).
  """
  from twsbr_mj.sim import lockstep

  slots: dict[str, int] = {}
  items: list[_Started | dict[str, Any]] = []
  for k in episodes:
    key = spec.locate(k)[2].key
    items.append(
      _start(spec, int(k), slot=slots.get(key, 0), observers_for=observers_for, robot_cache=robot_cache)
    )
    slots[key] = slots.get(key, 0) + 1
  started = [it for it in items if isinstance(it, _Started)]
  finished: list[dict[str, Any]] = []
  for group in _groups(started):

    def on_time(i: int, seconds: float, group=group) -> None:
      group[i].spent += seconds

    records = lockstep.execute_together(
      [ep.plan for ep in group], observers=lambda i, group=group: group[i].observers, on_time=on_time
    )
    finished += [_finish(ep, rec) for ep, rec in zip(group, records)]
  done = iter(finished)
  return [next(done) if isinstance(it, _Started) else it for it in items]


def _groups(started: list[_Started]) -> list[list[_Started]]:
  """Consecutive groups of the started episodes whose records together
  need at most :data:`LOCKSTEP_MEMORY` (one episode alone may need more: its
  run checked its own size), each run in lock step, one group after another."""
  groups: list[list[_Started]] = []
  total = LOCKSTEP_MEMORY + 1
  for ep in started:
    if total + ep.plan.size > LOCKSTEP_MEMORY:
      groups.append([])
      total = 0
    groups[-1].append(ep)
    total += ep.plan.size
  return groups


def run_episode(
  spec: CampaignSpec,
  episode: int,
  *,
  observers_for: Callable[[Any], Sequence] | None = None,
  robot_cache: dict | None = None,
) -> dict[str, Any]:
  """Run episode ``episode`` of ``spec`` and return its row (:mod:`.schema`);
  the arguments are :func:`run_episodes`'."""
  return run_episodes(spec, [episode], observers_for=observers_for, robot_cache=robot_cache)[0]


_SPECS: dict[str, CampaignSpec] = {}


def spec_for(identity: dict, digest: str) -> CampaignSpec:
  """The spec of ``identity``, rebuilt once per process (workers)."""
  spec = _SPECS.get(digest)
  if spec is None:
    spec = from_identity(identity)
    _SPECS.clear()
    _SPECS[digest] = spec
  return spec


def run_batch(identity: dict, digest: str, episodes: Iterable[int]) -> list[dict[str, Any]]:
  """The rows of ``episodes`` (a Dask task): one robot compile per sample."""
  return run_episodes(spec_for(identity, digest), episodes, robot_cache={})
