"""The runner's closed loop, one control period at a time: what the environments step.

``twsbr run`` calls a controller once per period inside :func:`twsbr_mj.sim.runner.execute`.
A :class:`SteppedRun` runs that same function, unchanged, in a thread of its own
with a controller that hands each call's (t, x, ref) to the caller and waits for
the action: the environment's ``step`` is the runner's loop body, not a copy of it
(the same zero-order hold, disturbances, sensor sampling, delay, supply clipping
and fall check), so a policy gives the same trajectory in an environment and in
``twsbr run --controller policy``.

Protocol, per episode::

    run = SteppedRun(plan_factory)   # plan_factory(controller) -> runner.RunPlan
    call = run.start()               # the first controller call: Call(k=0, t, x, ref)
    call = run.send(u)               # u (2,) [V]: the next Call, or None once the run ended
    run.record                       # the RunRecord (filled up to the current period)
    run.close()                      # ends a run that is still going (status interrupted)
"""

from __future__ import annotations

import dataclasses
import queue
import threading
from collections.abc import Callable

import numpy as np

from twsbr_mj.controllers.base import ControlInfo
from twsbr_mj.sim import runner

# how long a step waits for the runner thread [s]: a period takes milliseconds
WAIT_SECONDS = 600.0


@dataclasses.dataclass(frozen=True)
class Call:
  """One controller call: period ``k``, time ``t`` [s], the state the controller
  sees ``x`` (6,) and the reference ``ref`` (preview + 1, 3)."""

  k: int
  t: float
  x: np.ndarray
  ref: np.ndarray


class _Abort(Exception):
  """Raised inside the runner's controller call to end a run early."""


class _BridgeController:
  """The controller :func:`runner.execute` calls: hands over, waits for the input."""

  name = "policy (gymnasium)"

  def __init__(self, Ts: float, preview: int, to_env: queue.Queue, to_run: queue.Queue):
    self.Ts, self.preview = Ts, preview
    self.u_limit = None
    self._to_env, self._to_run = to_env, to_run
    self._k = 0

  def reset(self) -> None:
    self._k = 0

  def settings(self) -> dict:
    return {"Ts": self.Ts, "preview": self.preview}

  def __call__(self, t: float, x: np.ndarray, ref: np.ndarray):
    self._to_env.put(Call(self._k, float(t), np.array(x, dtype=float), np.array(ref, dtype=float)))
    self._k += 1
    u = self._to_run.get()
    if u is None:
      raise _Abort("the environment ended the episode")
    return u, ControlInfo()


class _Watch:
  """The runner observer that keeps the record and says when the run ends."""

  def __init__(self, to_env: queue.Queue):
    self.record = None
    self._to_env = to_env

  def start(self, rec) -> None:
    self.record = rec

  def period(self, rec, period) -> None:
    pass

  def finish(self, rec) -> None:
    self._to_env.put(None)


class SteppedRun:
  """One run of :func:`runner.execute` driven period by period (module docstring).

  ``make_plan(controller)`` returns the checked :class:`runner.RunPlan`; the
  controller it is given has ``Ts`` and ``preview`` from the arguments here.
  """

  def __init__(self, make_plan: Callable[[object], runner.RunPlan], *, Ts: float, preview: int = 0):
    self._to_env: queue.Queue = queue.Queue()
    self._to_run: queue.Queue = queue.Queue()
    self.controller = _BridgeController(Ts, preview, self._to_env, self._to_run)
    self.plan = make_plan(self.controller)
    self._watch = _Watch(self._to_env)
    self._thread: threading.Thread | None = None
    self._error: BaseException | None = None
    self.done = False

  @property
  def record(self):
    return self._watch.record

  def _target(self) -> None:
    try:
      runner.execute(self.plan, observers=(self._watch,))
    except BaseException as e:  # noqa: BLE001 - re-raised in the caller's thread
      self._error = e
      self._to_env.put(None)

  def _next(self) -> Call | None:
    try:
      item = self._to_env.get(timeout=WAIT_SECONDS)
    except queue.Empty:
      raise RuntimeError(f"the runner thread gave nothing for {WAIT_SECONDS:g} s") from None
    if item is None:
      self.done = True
      if self._thread is not None:
        self._thread.join()
      if self._error is not None:
        raise self._error
    return item

  def start(self) -> Call | None:
    self._thread = threading.Thread(target=self._target, name="twsbr-stepped-run", daemon=True)
    self._thread.start()
    return self._next()

  def send(self, u: np.ndarray) -> Call | None:
    """Apply ``u`` (2,) [V] over the current period; the next call, or None at the end."""
    if self.done:
      raise RuntimeError("the run has ended")
    self._to_run.put(np.asarray(u, dtype=float))
    return self._next()

  def close(self) -> None:
    """End the run if it is still going (the runner records a controller error)."""
    if self._thread is not None and not self.done:
      self._to_run.put(None)
      while self._next() is not None:  # drain until the runner's finish
        self._to_run.put(None)
    self.done = True
