"""A robust state-feedback gain: min-max closed-loop spectral radius over a parameter box.

Why: the dlqr gain and the MPC's unconstrained laws are designed on the
nominal robot, and a +-20 % box of robots (``twsbr campaign robustness``)
holds robots on which they are linearly unstable (../shared/docs/ROBUST_NOTES.md).
This gain is chosen to be stable on the whole box instead:

* **Sagittal model.** The sagittal states (theta, psi, theta', psi') of each
  robot's ZOH model at Ts, with the mean voltage as the single input
  (u_l = u_r = v: the input column is the sum of Bd's two columns).
* **Design set.** The 2^n corners of the box (64 for the six factors of the
  robustness campaign) plus ``n_random`` robots drawn uniformly inside it
  with ``seed`` (default :data:`DEFAULT_SEED`, a seed no built-in campaign uses).
* **Objective.** min over the sagittal gain k (4,) of max_i rho(A_i - b_i k),
  by Nelder-Mead from the dlqr sagittal gain (the objective is not smooth).
* **Full gain.** K (2, 6): both rows carry k on the sagittal states; the yaw
  columns are dlqr's (the yaw loop decouples at upright).

:func:`design_robust_gain` caches its result per (robot, settings), in the
process and on disk (:mod:`twsbr_mj.core.diskcache`), so a campaign's workers
find the design its driver made when it checked the spec.
:class:`RobustFeedback` is the gain as a plain state-feedback controller
(kind ``robust``).
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Mapping

import numpy as np

from twsbr_mj.controllers.base import DEFAULT_TS, DesignError, StateFeedback
from twsbr_mj.core import diskcache, validators
from twsbr_mj.robot import analytic
from twsbr_mj.robot.params import RobotParams

SAGITTAL = (0, 1, 2, 3)  # theta, psi, theta', psi'
YAW = (4, 5)  # phi, phi'
# the robustness campaign's box: each factor's relative spread (+-20 %)
DEFAULT_BOX = (("M", 0.2), ("H", 0.2), ("R_m", 0.2), ("K_t", 0.2), ("R", 0.2), ("m", 0.2))
DEFAULT_N_RANDOM = 300
DEFAULT_SEED = 20261  # no built-in campaign draws with it (they use 0)
DEFAULT_MAXITER = 4000


@dataclasses.dataclass(frozen=True)
class RobustGainSettings:
  """The robust gain's design options, validated on construction (DesignError naming the field).

  Attributes:
    Ts: control period [s].
    box: ((parameter name, relative spread), ...): the box is
      nominal (1 +- spread) for each; a mapping is stored as sorted pairs.
      Spreads in (0, 1).
    n_random: robots drawn uniformly in the box besides its corners (>= 0).
    seed: the draw's seed.
    maxiter: Nelder-Mead's iteration budget.
  """

  Ts: float = DEFAULT_TS
  box: tuple[tuple[str, float], ...] = DEFAULT_BOX
  n_random: int = DEFAULT_N_RANDOM
  seed: int = DEFAULT_SEED
  maxiter: int = DEFAULT_MAXITER

  def __post_init__(self):
    put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
    put("Ts", validators.seconds("Ts", self.Ts, error=DesignError))
    box = self.box
    if isinstance(box, Mapping):
      box = tuple(box.items())
    try:
      pairs = tuple((str(n), float(s)) for n, s in box)
    except (TypeError, ValueError):
      raise DesignError(f"box must be (name, spread) pairs or a mapping, got {box!r}") from None
    if not pairs:
      raise DesignError("box must name at least one parameter, got none")
    fields = {f.name for f in dataclasses.fields(RobotParams)}
    for name, spread in pairs:
      if name not in fields:
        raise DesignError(f"box: unknown robot parameter {name!r}")
      if not 0 < spread < 1:
        raise DesignError(f"box[{name!r}] must be a relative spread in (0, 1), got {spread!r}")
    put("box", pairs)
    put("n_random", validators.positive_int("n_random", self.n_random, minimum=0, error=DesignError))
    if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
      raise DesignError(f"seed must be a non-negative integer, got {self.seed!r}")
    put("seed", int(self.seed))
    put("maxiter", validators.positive_int("maxiter", self.maxiter, error=DesignError))

  def as_dict(self) -> dict:
    return {"Ts": self.Ts, "box": {n: s for n, s in self.box}, "n_random": self.n_random, "seed": self.seed}


@dataclasses.dataclass(frozen=True)
class RobustGain:
  """A designed robust gain.

  K (2, 6) the full gain (u = -K x); k (4,) its sagittal row on the mean
  voltage; worst_rho the largest closed-loop spectral radius over the design
  set; nominal_rho on the nominal robot; n_robots the design set's size;
  settings the :class:`RobustGainSettings`; design_time [s].
  """

  K: np.ndarray
  k: np.ndarray
  worst_rho: float
  nominal_rho: float
  n_robots: int
  settings: RobustGainSettings
  design_time: float


def box_robots(params: RobotParams, settings: RobustGainSettings) -> list[RobotParams]:
  """The design set: the box's 2^n corners (first, in itertools.product order of
  -/+), then ``n_random`` uniform draws (seeded)."""
  names = [n for n, _ in settings.box]
  spread = np.array([s for _, s in settings.box])
  nominal = np.array([getattr(params, n) for n in names])
  corners = np.array(list(itertools.product((-1.0, 1.0), repeat=len(names))))
  rng = np.random.default_rng(settings.seed)
  draws = rng.uniform(-1.0, 1.0, size=(settings.n_random, len(names)))
  out = []
  for d in np.vstack([corners, draws]):
    out.append(params.replace(**dict(zip(names, (nominal * (1 + spread * d)).tolist()))))
  return out


def sagittal_model(params: RobotParams, Ts: float) -> tuple[np.ndarray, np.ndarray]:
  """(A (4, 4), b (4,)): the sagittal ZOH model at Ts on the mean voltage."""
  Ad, Bd, _ = analytic.discretize(params, Ts)
  idx = np.ix_(SAGITTAL, SAGITTAL)
  return Ad[idx], Bd[list(SAGITTAL)].sum(axis=1)


def spectral_radii(A: np.ndarray, b: np.ndarray, k: np.ndarray) -> np.ndarray:
  """rho(A_i - b_i k) for stacked A (n, 4, 4), b (n, 4) and one k (4,): (n,)."""
  Acl = A - b[:, :, None] * k[None, None, :]
  return np.abs(np.linalg.eigvals(Acl)).max(axis=1)


_CACHE: dict = {}


def design_robust_gain(
  params: RobotParams | None = None, settings: RobustGainSettings | None = None, **options
):
  """The :class:`RobustGain` for ``params`` (nominal robot, default RobotParams())
  and ``settings`` (or its fields as keyword ``options``); cached per (params, settings)
  in the process and on disk (:mod:`twsbr_mj.core.diskcache`: the floats a previous
  process designed, bit for bit; design_time is then this process's lookup)."""
  params = params if params is not None else RobotParams()
  settings = settings if settings is not None else RobustGainSettings(**options)
  key = (params, settings)
  hit = _CACHE.get(key)
  if hit is not None:
    return hit
  t0 = time.perf_counter()
  K, k, worst, nominal, n_robots = diskcache.arrays(
    "robust_gain.design",
    (_fields(params), _fields(settings)),
    lambda: _design(params, settings),
    first_calls=False,  # seconds of work: every process looks it up
  )
  out = RobustGain(
    K=K,
    k=k,
    worst_rho=float(worst),
    nominal_rho=float(nominal),
    n_robots=int(n_robots),
    settings=settings,
    design_time=time.perf_counter() - t0,
  )
  if len(_CACHE) > 16:
    _CACHE.clear()
  _CACHE[key] = out
  return out


def _fields(obj) -> tuple:
  """((name, value), ...) of a dataclass: the design's inputs as plain data (the disk key)."""
  return tuple((f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj))


def _design(params: RobotParams, settings: RobustGainSettings):
  """(K (2, 6), k (4,), worst rho, nominal rho, n robots): the design of
  :func:`design_robust_gain` (module docstring); DesignError if no gain is stable on the box."""
  from scipy import optimize  # ~0.3 s to import: only when a design is computed

  from twsbr_mj.controllers.lqr import design_lqr

  robots = box_robots(params, settings)
  models = [sagittal_model(r, settings.Ts) for r in robots]
  A = np.stack([a for a, _ in models])
  b = np.stack([bb for _, bb in models])
  K0 = design_lqr(params, Ts=settings.Ts).K
  # dlqr's two rows are equal on the sagittal columns: their mean is the gain on v
  k0 = (K0[0, list(SAGITTAL)] + K0[1, list(SAGITTAL)]) / 2
  objective = lambda k: float(spectral_radii(A, b, k).max())  # noqa: E731
  res = optimize.minimize(
    objective,
    k0,
    method="Nelder-Mead",
    options={"maxiter": settings.maxiter, "xatol": 1e-6, "fatol": 1e-7, "adaptive": True},
  )
  k = np.asarray(res.x, dtype=float)
  worst = objective(k)
  if not worst < 1:
    raise DesignError(
      f"robust gain: no sagittal gain found that stabilises the box {dict(settings.box)} "
      f"(best worst-case spectral radius {worst:.4g})"
    )
  K = K0.copy()
  K[:, list(SAGITTAL)] = k
  A0, b0 = sagittal_model(params, settings.Ts)
  nominal = float(spectral_radii(A0[None], b0[None], k)[0])
  return K, k, worst, nominal, len(robots)


class RobustFeedback(StateFeedback):
  """u = -K_rob (x - x_r): the robust gain as a state-feedback controller (kind ``robust``).

  Args:
    params: the nominal robot the box is centred on.
    Ts: control period [s]; box, n_random, seed, maxiter: :class:`RobustGainSettings`.
    u_limit: clip |u| to this many volts (None: the driver's supply clip only).
  """

  def __init__(
    self,
    params: RobotParams | None = None,
    *,
    Ts: float = DEFAULT_TS,
    box=DEFAULT_BOX,
    n_random: int = DEFAULT_N_RANDOM,
    seed: int = DEFAULT_SEED,
    maxiter: int = DEFAULT_MAXITER,
    u_limit: float | None = None,
  ):
    self.params = params if params is not None else RobotParams()
    self.gain_settings = RobustGainSettings(Ts=Ts, box=box, n_random=n_random, seed=seed, maxiter=maxiter)
    self.Ts = self.gain_settings.Ts
    self.u_limit = validators.optional_positive("u_limit", u_limit, unit="V", error=DesignError)
    self.design = design_robust_gain(self.params, self.gain_settings)
    self.K = self.design.K

  @property
  def name(self) -> str:
    lim = f", |u|<={self.u_limit:g} V" if self.u_limit is not None else ""
    return f"robust state feedback{lim}"

  def settings(self) -> dict:
    return {
      "type": "robust",
      **self.gain_settings.as_dict(),
      "K": self.K.tolist(),
      "worst_rho": self.design.worst_rho,
      "nominal_rho": self.design.nominal_rho,
      "u_limit": self.u_limit,
    }
