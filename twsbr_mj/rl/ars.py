"""Augmented random search (Mania, Guy and Recht 2018, ARS V2-t) for a linear policy, in NumPy.

The policy is a = M @ ((obs - mu) / sigma) (:class:`~twsbr_mj.controllers.policy.LinearPolicy`,
M (2, n)) on ``twsbr/Balance-v0``'s observation. One iteration:

1. draw N directions delta_i (2, n) ~ N(0, I);
2. roll out M + nu delta_i and M - nu delta_i (the same environment seeds for
   both: common random numbers, the same randomised robot) with the normaliser
   (mu, sigma) of the iteration, giving returns r+_i, r-_i; a policy's return
   is the sum over the training scenarios;
3. keep the b directions with the largest max(r+_i, r-_i) ("-t": top b) and step
   M += alpha / (b sigma_R) sum_top (r+_i - r-_i) delta_i, sigma_R the standard
   deviation of those 2b returns;
4. update (mu, sigma) with every observation the rollouts saw (V2); an entry
   that never varied keeps sigma = 1.

Everything random is keyed by (seed, iteration): the directions by
``default_rng([seed, it])``, the environments by ``[seed, it, i]``; the
rollouts run on the campaign engine's Dask cluster (or in this process with
``workers=0``) and are assembled in index order, so a run is the same for any
number of workers and a resumed run (:class:`Checkpoint`) is the run it would
have been.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from twsbr_mj.controllers.policy import N_STATE, REF_STATE, LinearPolicy, observation_size
from twsbr_mj.core.errors import InputError
from twsbr_mj.rl.settings import DEFAULT_FACTORS, FEATURES, NORMALISE, ARSSettings, TrainingError

STD_FLOOR = 1e-8  # an observation entry whose std is below this is not normalised (sigma = 1)
POLICY_FILE, CURVE_FILE, CHECKPOINT_FILE, CURVE_PNG = (
  "policy.npz",
  "curve.json",
  "checkpoint.npz",
  "curve.png",
)


@dataclasses.dataclass
class Normaliser:
  """Running mean and variance of the observations (n,), merged in a fixed order."""

  count: float
  mean: np.ndarray
  m2: np.ndarray

  @classmethod
  def empty(cls, n: int) -> Normaliser:
    return cls(0.0, np.zeros(n), np.zeros(n))

  def merge(self, count: float, total: np.ndarray, squares: np.ndarray) -> None:
    """Add ``count`` observations given by their sum (n,) and sum of squares (n,)."""
    if count <= 0:
      return
    mean_b = total / count
    m2_b = np.maximum(squares - count * mean_b * mean_b, 0.0)
    n = self.count + count
    delta = mean_b - self.mean
    self.mean = self.mean + delta * (count / n)
    self.m2 = self.m2 + m2_b + delta * delta * (self.count * count / n)
    self.count = n

  def varied(self) -> np.ndarray:
    """(n,) bool: the entries whose standard deviation so far is above :data:`STD_FLOOR`."""
    if self.count < 2:
      return np.zeros(self.mean.shape, dtype=bool)
    return np.sqrt(self.m2 / self.count) >= STD_FLOOR

  def std(self) -> np.ndarray:
    if self.count < 2:
      return np.ones_like(self.mean)
    s = np.sqrt(self.m2 / self.count)
    return np.where(s < STD_FLOOR, 1.0, s)

  def centre(self) -> np.ndarray:
    return self.mean.copy() if self.count >= 2 else np.zeros_like(self.mean)


# --- the rollouts (run on the workers) ---

_ENVS: dict[str, Any] = {}


def _env(env_kwargs: dict):
  """The worker's environment for ``env_kwargs`` (built once per process)."""
  key = json.dumps(env_kwargs, sort_keys=True, default=str)
  env = _ENVS.get(key)
  if env is None:
    from twsbr_mj.rl.balance import BalanceEnv

    for old in _ENVS.values():
      old.close()
    _ENVS.clear()
    env = _ENVS[key] = BalanceEnv(**env_kwargs)
  return env


def episode_return(
  env, policy: Callable, *, seed: int, scenario: str, stats: list | None = None, T: np.ndarray | None = None
) -> float:
  """The return of ``policy`` (features -> a) over one episode of ``env`` reset with
  ``seed`` on ``scenario``; the features are ``T @ obs`` (T (n, n), None: obs);
  ``stats`` [count, sum (n,), squares (n,)] gathers the features the policy saw."""
  obs, _ = env.reset(seed=seed, options={"scenario": scenario})
  total = 0.0
  while True:
    if T is not None:
      obs = T @ obs
    if stats is not None:
      stats[0] += 1
      stats[1] += obs
      stats[2] += obs * obs
    obs, r, terminated, truncated, _ = env.step(policy(obs))
    total += r
    if terminated or truncated:
      return total


def rollout_task(
  env_kwargs: dict,
  scenarios: Sequence[str],
  mean: np.ndarray,
  std: np.ndarray,
  policies: Sequence[np.ndarray],
  seeds: Sequence[Sequence[int]],
  T: np.ndarray | None = None,
) -> dict[str, Any]:
  """The returns of the linear policies M in ``policies`` (each (2, n)) with the
  normaliser (mean, std): policy j on every scenario, the episode on scenario s
  reset with seed ``seeds[j][s]``. A Dask task (plain arrays in and out)."""
  env = _env(env_kwargs)
  n = mean.shape[0]
  stats = [0, np.zeros(n), np.zeros(n)]
  returns = []
  t0 = time.perf_counter()
  for M, seeds_j in zip(policies, seeds):

    def policy(obs, M=M):
      return M @ ((obs - mean) / std)

    returns.append(
      sum(
        episode_return(env, policy, seed=int(s), scenario=sc, stats=stats, T=T)
        for sc, s in zip(scenarios, seeds_j)
      )
    )
  return {
    "returns": returns,
    "count": stats[0],
    "sum": stats[1],
    "squares": stats[2],
    "wall_s": time.perf_counter() - t0,
  }


# --- where the rollouts run ---


class LocalRunner:
  """Runs the tasks in this process, one after the other (``workers=0``)."""

  workers = 0

  def map(self, tasks: list[tuple]) -> list[dict]:
    return [rollout_task(*t) for t in tasks]

  def close(self) -> None:
    pass


class DaskRunner:
  """Runs the tasks on the campaign engine's cluster: a local one of ``workers``
  processes (:func:`twsbr_mj.campaign.engine.local_cluster`) or ``scheduler``."""

  def __init__(self, *, workers: int | None = None, scheduler: str | None = None):
    from twsbr_mj.campaign import engine

    if scheduler:
      self.client, self.cluster = engine.connect(scheduler), None
    else:
      self.client, self.cluster = engine.local_cluster(workers)
    self.workers = len(self.client.scheduler_info().get("workers", {})) or (workers or 0)

  def map(self, tasks: list[tuple]) -> list[dict]:
    futures = [self.client.submit(rollout_task, *t, pure=False) for t in tasks]
    return self.client.gather(futures)

  def close(self) -> None:
    try:
      self.client.close(timeout=10)
    finally:
      if self.cluster is not None:
        self.cluster.close(timeout=10)


# --- training ---


@dataclasses.dataclass
class Checkpoint:
  """What a resumed run needs: M, the normaliser, the iterations done, the curve."""

  M: np.ndarray
  normaliser: Normaliser
  iteration: int
  curve: list[dict]
  settings: dict

  def save(self, path: Path) -> None:
    from twsbr_mj.core import outputs

    with outputs.writing("--out", path, force=True, mode="wb") as f:  # atomic, regular files only
      np.savez(
        f,
        M=self.M,
        count=self.normaliser.count,
        mean=self.normaliser.mean,
        m2=self.normaliser.m2,
        iteration=self.iteration,
        curve=json.dumps(self.curve),
        settings=json.dumps(self.settings, sort_keys=True, default=str),
      )

  @classmethod
  def load(cls, path: Path) -> Checkpoint:
    try:
      with np.load(path, allow_pickle=False) as z:
        return cls(
          M=z["M"],
          normaliser=Normaliser(float(z["count"]), z["mean"], z["m2"]),
          iteration=int(z["iteration"]),
          curve=json.loads(str(z["curve"])),
          settings=json.loads(str(z["settings"])),
        )
    except (OSError, ValueError, KeyError) as e:
      raise TrainingError(f"checkpoint {str(path)!r}: unreadable ({' '.join(str(e).split())})") from None


@dataclasses.dataclass
class Result:
  """What :func:`train` produced: the policy, the curve (one dict per iteration), the files."""

  policy: LinearPolicy
  curve: list[dict]
  files: dict[str, str]
  wall_s: float
  workers: int


def _coords(norm: Normaliser, mode: str) -> tuple[np.ndarray, np.ndarray]:
  """(mean, std) the policy's observation is normalised with (:data:`NORMALISE`)."""
  if mode == "v2":
    return norm.centre(), norm.std()
  zeros = np.zeros_like(norm.mean)
  if mode == "scale":
    return zeros, norm.std()
  return zeros, np.ones_like(norm.mean)


def _seeds(seed: int, it: int, i: int, n_scen: int) -> list[int]:
  return [int(s) for s in np.random.default_rng([seed, it, i]).integers(2**31, size=n_scen)]


def _eval_seeds(seed: int, k: int, n_scen: int) -> list[int]:
  # seeds of the evaluation episodes: fixed for the whole run (the curve compares like with like)
  return [int(s) for s in np.random.default_rng([seed, 2**32 - 1, k]).integers(2**31, size=n_scen)]


def _tasks(s: ARSSettings, mean, std, policies, seeds, T) -> list[tuple]:
  out = []
  for j in range(0, len(policies), s.batch * 2):
    out.append(
      (s.env, list(s.scenarios), mean, std, policies[j : j + s.batch * 2], seeds[j : j + s.batch * 2], T)
    )
  return out


def features(kind: str, preview: int) -> np.ndarray | None:
  """The matrix T (n, n) taking Balance-v0's observation [x, y_r, ...] to the features
  the policy is searched on (:data:`FEATURES`): "error" replaces x by the tracking error
  x - x_r(y_r(t_k)) (the reference rows stay); "raw": None (the observation itself)."""
  if kind == "raw":
    return None
  n = observation_size(preview)
  T = np.eye(n)
  for j, i in enumerate(REF_STATE):
    T[i, N_STATE + j] = -1.0
  return T


def export(
  M: np.ndarray, mean: np.ndarray, std: np.ndarray, T: np.ndarray | None, *, preview: int, Ts: float
):
  """The LinearPolicy on the observation applying a = M ((T obs - mean) / std):
  a = (M / std) T (obs - T^-1 mean)."""
  if T is None:
    return LinearPolicy(M, mean=mean, std=std, preview=preview, Ts=Ts)
  return LinearPolicy((M / std) @ T, mean=np.linalg.solve(T, mean), preview=preview, Ts=Ts)


def train(
  settings: ARSSettings,
  *,
  out: Path | None = None,
  init: LinearPolicy | None = None,
  resume: bool = False,
  runner=None,
  on_iteration: Callable[[dict], None] | None = None,
) -> Result:
  """Run ARS (module docstring) and return the :class:`Result`.

  out: folder for ``policy.npz``, ``curve.json``, ``checkpoint.npz`` (written
  every iteration) and, with matplotlib, ``curve.png``; None writes nothing.
  init: the starting policy (default M = 0, mu = 0, sigma = 1). resume: start
  from ``out/checkpoint.npz`` (its settings must be these). runner:
  :class:`LocalRunner` (default) or :class:`DaskRunner`.
  on_iteration: called with each curve entry (the progress bar).
  """
  s = settings
  n = observation_size(s.preview)
  runner = runner if runner is not None else LocalRunner()
  M = np.zeros((2, n))
  if init is not None and init.M.shape != (2, n):
    raise TrainingError(
      f"init policy: M has shape {init.M.shape}, the environment's observation needs (2, {n})"
    )
  norm = Normaliser.empty(n)
  T = features(s.features, s.preview)
  curve: list[dict] = []
  start = 0
  ck_path = None if out is None else Path(out) / CHECKPOINT_FILE
  if resume and ck_path is not None and ck_path.exists():
    ck = Checkpoint.load(ck_path)
    mine = json.loads(json.dumps(s.as_dict(), sort_keys=True, default=str))
    theirs = dict(ck.settings)
    theirs["iterations"] = mine["iterations"]  # more iterations: a longer run of the same training
    if theirs != mine:
      diff = next(k for k in mine if mine.get(k) != theirs.get(k))
      raise TrainingError(
        f"--resume: the checkpoint was trained with {diff} = {ck.settings.get(diff)!r}, not {mine[diff]!r}"
      )
    M, norm, start, curve = ck.M, ck.normaliser, ck.iteration, ck.curve
  elif init is not None:
    if s.normalise != "v2" and np.any(init.mean != 0):
      raise TrainingError(
        f"init policy: its observation mean is not 0, which normalise = {s.normalise!r} keeps"
      )
    # the initial policy in feature coordinates, a = (M_i / std_i) T^-1 (z - T mean_i), its
    # normalisation as if seen (count 2, std 1: used from the first iteration)
    Tm = np.eye(n) if T is None else T
    M = (np.asarray(init.M, dtype=float) / np.asarray(init.std, dtype=float)) @ np.linalg.inv(Tm)
    norm = Normaliser(2.0, Tm @ np.asarray(init.mean, dtype=float), np.full(n, 2.0))

  t0 = time.perf_counter()
  n_scen = len(s.scenarios)
  for it in range(start, s.iterations):
    t_it = time.perf_counter()
    mean, std = _coords(norm, s.normalise)
    rng = np.random.default_rng([s.seed, it])
    deltas = rng.standard_normal((s.directions, 2, n))
    policies, seeds = [], []
    for i, d in enumerate(deltas):
      sd = _seeds(s.seed, it, i, n_scen)
      policies += [M + s.noise * d, M - s.noise * d]
      seeds += [sd, sd]
    evaluate = (it + 1) % s.eval_every == 0 or it == s.iterations - 1 or it == start
    n_eval = s.eval_seeds if evaluate else 0
    # the evaluation of the current M rides along with the rollouts (its observations are not counted)
    rollouts = _tasks(s, mean, std, policies, seeds, T)
    evals = [
      (s.env, list(s.scenarios), mean, std, [M], [_eval_seeds(s.seed, k, n_scen)], T) for k in range(n_eval)
    ]
    results = runner.map(rollouts + evals)
    returns = np.array([r for res in results[: len(rollouts)] for r in res["returns"]]).reshape(-1, 2)
    r_plus, r_minus = returns[:, 0], returns[:, 1]
    order = np.argsort(-np.maximum(r_plus, r_minus), kind="stable")[: s.top]
    sigma_r = float(np.std(np.concatenate([r_plus[order], r_minus[order]])))
    step = np.tensordot(r_plus[order] - r_minus[order], deltas[order], axes=1)
    for res in results[: len(rollouts)]:
      norm.merge(res["count"], res["sum"], res["squares"])
    # an observation entry that never varied (a reference the scenarios never move) had no
    # effect on any return: its column of the step is noise, and is left out
    step[:, ~norm.varied()] = 0.0
    if sigma_r > 0:
      M = M + s.step_size / (s.top * sigma_r) * step
    if s.normalise == "scale":  # the same policy in the new statistics' coordinates
      M = M * (_coords(norm, "scale")[1] / std)
    entry = {
      "iteration": it + 1,
      "episodes": (it + 1) * s.directions * 2 * n_scen,
      "mean_return": float(np.mean(returns)),
      "max_return": float(np.max(returns)),
      "sigma_r": sigma_r,
      "eval_return": float(np.mean([r for res in results[len(rollouts) :] for r in res["returns"]]))
      if n_eval
      else None,
      "wall_s": time.perf_counter() - t_it,
      "rollout_s": float(sum(res["wall_s"] for res in results)),
    }
    curve.append(entry)
    if on_iteration is not None:
      on_iteration(entry)
    if ck_path is not None:
      Checkpoint(M, norm, it + 1, curve, json.loads(json.dumps(s.as_dict(), default=str))).save(ck_path)
  mean, std = _coords(norm, s.normalise)
  policy = export(M, mean, std, T, preview=s.preview, Ts=s.Ts)
  files: dict[str, str] = {}
  if out is not None:
    out = Path(out)
    files["policy"] = str(policy.save(out / POLICY_FILE))
    doc = {"settings": s.as_dict(), "algorithm": "ARS V2-t (Mania, Guy, Recht 2018)", "curve": curve}
    from twsbr_mj.core.jsonio import write_json

    write_json(out / CURVE_FILE, doc)  # atomic, non-finite returns as null
    files["curve"] = str(out / CURVE_FILE)
    png = plot_curve(curve, out / CURVE_PNG)
    if png is not None:
      files["curve_png"] = str(png)
  return Result(policy, curve, files, time.perf_counter() - t0, runner.workers)


def plot_curve(curve: Sequence[dict], path: Path) -> Path | None:
  """The learning curve (mean and evaluation return per iteration) as a PNG; None without matplotlib."""
  try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
  except ImportError:
    return None
  fig, ax = plt.subplots(figsize=(6, 3.5))
  it = [c["iteration"] for c in curve]
  ax.plot(it, [c["mean_return"] for c in curve], label="mean of the perturbed rollouts")
  ev = [(c["iteration"], c["eval_return"]) for c in curve if c["eval_return"] is not None]
  if ev:
    ax.plot(*zip(*ev), "o-", label="policy (evaluation)")
  ax.set_xlabel("iteration")
  ax.set_ylabel("return")
  ax.set_yscale("symlog")
  ax.grid(True, alpha=0.3)
  ax.legend()
  fig.tight_layout()
  from twsbr_mj.sim.plots import save_figure

  try:
    save_figure(fig, path)  # atomic; a full disk is one line naming --out
  finally:
    plt.close(fig)
  return path


__all__ = [
  "DEFAULT_FACTORS",
  "FEATURES",
  "InputError",
  "NORMALISE",
  "ARSSettings",
  "Checkpoint",
  "DaskRunner",
  "LocalRunner",
  "Normaliser",
  "Result",
  "TrainingError",
  "rollout_task",
  "train",
]
