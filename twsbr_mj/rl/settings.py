"""What a training by augmented random search is given (:mod:`twsbr_mj.rl.ars`), without NumPy.

Kept apart from :mod:`twsbr_mj.rl.ars` so that the command line can show the
defaults (``twsbr train ars --help``) importing nothing heavy.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from twsbr_mj.core import validators
from twsbr_mj.core.choices import DEFAULT_TS
from twsbr_mj.core.errors import InputError

# how the observation is normalised: "v2", ARS V2's running mean and standard deviation (the
# policy moves whenever the statistics do); "scale", the running standard deviation only, with M
# rescaled at each update so that the statistics precondition the search but never move the
# policy; "none", ARS V1 (raw observations)
NORMALISE = ("scale", "v2", "none")
# what the linear policy is searched on: "error", the tracking error x - x_r(y_r) and the
# reference (LQR's structure: one gain on the error); "raw", the observation [x, y_r] itself.
# Either way the policy saved is linear on the observation (:func:`export`).
FEATURES = ("error", "raw")
# the training's domain randomisation by default: the initial pitch [rad], both ways
DEFAULT_FACTORS = {"initial.psi": {"dist": "uniform", "low": -0.1, "high": 0.1}}


class TrainingError(InputError):
  """Bad training options; the message names the option and the value."""


@dataclasses.dataclass(frozen=True)
class ARSSettings:
  """ARS's hyper-parameters and budget.

  iterations: updates of M. directions: N. top: b <= N. step_size: alpha.
  noise: nu (in normalised action per normalised observation). seed: the
  master seed. scenarios: the training scenarios (names or paths; a return
  is the sum over them). env: keyword arguments of the environment
  (:class:`~twsbr_mj.rl.balance.BalanceSettings`: Ts, preview, factors, reward, ...).
  eval_every: iterations between evaluations of the unperturbed policy on
  ``eval_seeds`` seeds. batch: directions per Dask task. normalise: one
  of :data:`NORMALISE`. features: one of :data:`FEATURES`.
  """

  iterations: int = 40
  directions: int = 16
  top: int = 8
  step_size: float = 0.05
  noise: float = 0.05
  seed: int = 0
  scenarios: tuple[str, ...] = ("tilt", "paper_case1")
  env: dict = dataclasses.field(default_factory=lambda: {"factors": dict(DEFAULT_FACTORS)})
  eval_every: int = 5
  eval_seeds: int = 1
  batch: int = 2
  normalise: str = "scale"
  features: str = "error"

  def __post_init__(self):
    e = TrainingError
    object.__setattr__(self, "iterations", validators.positive_int("iterations", self.iterations, error=e))
    object.__setattr__(self, "directions", validators.positive_int("directions", self.directions, error=e))
    object.__setattr__(self, "top", validators.positive_int("top", self.top, error=e))
    if self.top > self.directions:
      raise TrainingError(f"top = {self.top} must be at most directions = {self.directions}")
    object.__setattr__(self, "step_size", validators.positive("step_size", self.step_size, error=e))
    object.__setattr__(self, "noise", validators.positive("noise", self.noise, error=e))
    object.__setattr__(self, "seed", validators.positive_int("seed", self.seed, minimum=0, error=e))
    if not self.scenarios:
      raise TrainingError("scenarios: give at least one")
    object.__setattr__(self, "scenarios", tuple(str(s) for s in self.scenarios))
    object.__setattr__(self, "eval_every", validators.positive_int("eval_every", self.eval_every, error=e))
    object.__setattr__(self, "eval_seeds", validators.positive_int("eval_seeds", self.eval_seeds, error=e))
    object.__setattr__(self, "batch", validators.positive_int("batch", self.batch, error=e))
    object.__setattr__(self, "normalise", validators.choice("normalise", self.normalise, NORMALISE, error=e))
    object.__setattr__(self, "features", validators.choice("features", self.features, FEATURES, error=e))

  @property
  def preview(self) -> int:
    return int(self.env.get("preview", 0))

  @property
  def Ts(self) -> float:
    return float(self.env.get("Ts", DEFAULT_TS))

  def as_dict(self) -> dict[str, Any]:
    d = dataclasses.asdict(self)
    d["scenarios"] = list(self.scenarios)
    return d
