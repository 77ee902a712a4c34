"""Runs in lock step: every robot's period advanced in one ``mujoco.rollout`` call.

:func:`execute_together` runs several checked :class:`~twsbr_mj.sim.runner.RunPlan`
at once. At each control instant it calls every run's controller (the
runner's own loop, :func:`~twsbr_mj.sim.runner.closed_loop`), then advances
all the MuJoCo robots whose block has the same length in one rollout call,
one model per row (:meth:`Batcher.advance`). The per-call costs of a period
(the rollout call, converting its rows to states) are paid once per batch
instead of once per robot.

The records are bit-identical to :func:`~twsbr_mj.sim.runner.execute` of
each plan alone (tests/sim/test_lockstep.py): rollout sets each row's whole
physics state and zero warm-start before its first step, so a row does not
depend on the rows before it in the call. A row in which MuJoCo warned is
stepped again alone on its own data, so its error (MuJoCo's own words, the
cut at the reset) is the one-at-a-time engine's; MuJoCo calls its warning
handler on the first warning of each row (rollout clears the counters per
row), so no warning goes unseen. Other plants (analytic, a motor backend
run as a Python callback) advance alone inside the same loop.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any, cast

import mujoco
import numpy as np
from mujoco import rollout

from twsbr_mj.robot.mjmodel import MujocoWarnings
from twsbr_mj.sim.plants import Block, MuJoCoPlant
from twsbr_mj.sim.record import RunRecord
from twsbr_mj.sim.runner import RunPlan, closed_loop

Request = tuple[np.ndarray, "np.ndarray | None"]  # (ctrl (N, 2) [V], force (N, 3) [N] or None)


class Batcher:
  """Steps MuJoCo plants of one size signature together (:meth:`advance`),
  with one scratch ``MjData`` and reused buffers."""

  def __init__(self) -> None:
    self._rollout = rollout.Rollout(nthread=0)
    self._scratch: dict[tuple, mujoco.MjData] = {}
    self._buffers: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

  @staticmethod
  def signature(plant: MuJoCoPlant, n: int) -> tuple:
    """What rows of one rollout call must share: the model's sizes and the block length."""
    m = plant.model
    return (n, m.nq, m.nv, m.nu, m.na, m.nbody, m.ngeom, m.nsensordata, *plant.rollout_layout)

  def advance(self, plants: Sequence[MuJoCoPlant], requests: Sequence[Request]) -> list[Block]:
    """Each plant's :meth:`~twsbr_mj.sim.plants.MuJoCoPlant.advance` of its
    request, in one rollout call (all of one :meth:`signature`)."""
    if len(plants) == 1:
      return [plants[0].advance(*requests[0])]
    first = plants[0]
    n = requests[0][0].shape[0]
    key = (len(plants), *self.signature(first, n))
    control_spec, nstate, ncontrol = first.rollout_layout
    if key not in self._buffers:
      self._buffers[key] = (
        np.empty((len(plants), nstate)),
        np.empty((len(plants), n, ncontrol)),
        np.empty((len(plants), n, nstate)),
        np.empty((len(plants), n, first.model.nsensordata)),
      )
      self._scratch.setdefault(key[1:], mujoco.MjData(first.model))
    state0, control, state, sensors = self._buffers[key]
    for i, (plant, (ctrl, force)) in enumerate(zip(plants, requests)):
      control[i] = plant.fill(ctrl, force)[0][0]
      state0[i] = plant.start_state
    with MujocoWarnings() as mj:
      self._rollout.rollout(
        [p.model for p in plants],
        [self._scratch[key[1:]]],
        state0,
        control,
        control_spec=control_spec,
        nstep=n,
        state=state,
        sensordata=sensors,
        skip_checks=True,
      )
    if mj.messages:  # some row warned: every row again alone, on its own data
      return [p.advance(*r) for p, r in zip(plants, requests)]
    return [p.block(state[i], sensors[i]) for i, p in enumerate(plants)]


def execute_together(
  plans: Sequence[RunPlan],
  *,
  observers: Callable[[int], Sequence[Any]] | None = None,
  on_time: Callable[[int, float], None] | None = None,
) -> list[RunRecord | BaseException]:
  """The records of ``plans`` run in lock step, in order.

  ``observers``: optional ``f(i) -> observers`` of plan i's run.
  ``on_time``: optional ``f(i, seconds)``, told the wall time spent on plan
  i: its own loop's, plus its share (1 / rows) of each rollout call it was in.

  A run whose loop raises is that exception in the list; the others go on.
  """
  n = len(plans)
  out: list[RunRecord | BaseException | None] = [None] * n
  loops: dict[int, Any] = {}
  pending: dict[int, Request] = {}
  perf = time.perf_counter

  def spend(i: int, s: float) -> None:
    if on_time is not None:
      on_time(i, s)

  def resume(i: int, block: Block | None) -> None:
    t0 = perf()
    try:
      pending[i] = next(loops[i]) if block is None else loops[i].send(block)
    except StopIteration as done:
      out[i] = done.value
      del loops[i]
    except Exception as e:  # noqa: BLE001 - one broken run does not stop the others
      out[i] = e
      del loops[i]
    spend(i, perf() - t0)

  for i, p in enumerate(plans):
    loops[i] = closed_loop(p, observers=observers(i) if observers else ())
    resume(i, None)
  batcher = Batcher()
  while pending:
    requests, pending = pending, {}
    groups: dict[tuple, list[int]] = {}
    for i, (ctrl, _) in requests.items():
      plant = plans[i].plant
      if isinstance(plant, MuJoCoPlant) and plant.batchable:
        groups.setdefault(Batcher.signature(plant, ctrl.shape[0]), []).append(i)
      else:
        groups[("alone", i)] = [i]
    for key, members in groups.items():
      t0 = perf()
      try:
        if key[0] == "alone":
          blocks = [plans[members[0]].plant.advance(*requests[members[0]])]
        else:
          mujoco_plants = [cast(MuJoCoPlant, plans[i].plant) for i in members]
          blocks = batcher.advance(mujoco_plants, [requests[i] for i in members])
      except Exception as e:  # noqa: BLE001 - a plant that raises ends its runs, as execute would
        for i in members:
          out[i] = e
          loops.pop(i).close()
        continue
      share = (perf() - t0) / len(members)
      for i, block in zip(members, blocks):
        spend(i, share)
        resume(i, block)
  return [r if r is not None else RuntimeError("run did not finish") for r in out]
