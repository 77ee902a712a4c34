"""A learned policy as a controller: observation -> normalised action, once per period.

The observation is the one ``twsbr/Balance-v0`` gives (:func:`observation`)::

    obs = [x (6,), y_r(t_k) (3,), ..., y_r(t_k + preview*Ts) (3,)]   shape (9 + 3*preview,)

with x = [theta, psi, theta', psi', phi, phi'] [rad, rad/s] and y_r = [theta, psi, phi]
[rad]; the action a (2,) is the two motor voltages as a fraction of the supply,
clipped to [-1, 1], and the controller applies u = v_supply * a [V].

A policy is any of

* a callable ``obs -> a`` (a function, a NumPy model, a wrapped network);
* a :class:`LinearPolicy` (what ``twsbr train ars`` trains), saved as ``.npz``
  with the arrays ``M`` (2, n), ``mean`` (n,), ``std`` (n,) and the scalars
  ``preview`` and ``Ts`` [s]: a = M @ ((obs - mean) / std);
* a Stable-Baselines3 model saved as ``.zip`` (optional: needs
  ``stable-baselines3``), called as ``model.predict(obs, deterministic=True)``.

:meth:`LinearPolicy.from_gain` turns a state-feedback gain u = -K (x - x_r) into
the linear policy that applies the same voltage (the LQR as a policy).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from twsbr_mj.controllers.base import DEFAULT_TS, ControlInfo, DesignError, check_positive, clip_input
from twsbr_mj.core import validators

N_STATE = 6
N_REF = 3
# the entries of x_r that the output reference y_r = [theta, psi, phi] sets
REF_STATE = (0, 1, 4)


def observation_size(preview: int = 0) -> int:
  """Length of the observation of a policy previewing ``preview`` periods."""
  return N_STATE + N_REF * (preview + 1)


def observation(x: np.ndarray, ref: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
  """The observation [x (6,), ref (preview + 1, 3) row by row] -> (9 + 3*preview,)."""
  ref = np.asarray(ref, dtype=float)
  if out is None:
    out = np.empty(N_STATE + ref.size)
  out[:N_STATE] = x
  out[N_STATE:] = ref.ravel()
  return out


class LinearPolicy:
  """a = M @ ((obs - mean) / std): M (2, n), mean (n,), std (n,) positive.

  ``preview`` is the number of future reference samples the observation holds
  (n = 9 + 3*preview) and ``Ts`` [s] the control period it was trained at.
  """

  def __init__(self, M, *, mean=None, std=None, preview: int = 0, Ts: float = DEFAULT_TS):
    self.preview = validators.positive_int("policy preview", preview, minimum=0, error=DesignError)
    n = observation_size(self.preview)
    self.M = _array("policy M", M, (2, n))
    self.mean = np.zeros(n) if mean is None else _array("policy mean", mean, (n,))
    self.std = np.ones(n) if std is None else _array("policy std", std, (n,))
    if not bool(np.all(self.std > 0)):
      raise DesignError(f"policy std must be positive, got {self.std!r}")
    self.Ts = check_positive("policy Ts", Ts)

  def __call__(self, obs: np.ndarray) -> np.ndarray:
    return self.M @ ((obs - self.mean) / self.std)

  @classmethod
  def from_gain(cls, K, *, v_supply: float, preview: int = 0, Ts: float = DEFAULT_TS) -> LinearPolicy:
    """The policy applying u = -K (x - x_r) (K (2, 6) [V per state unit]) as a = u / v_supply."""
    K = _array("gain K", K, (2, N_STATE))
    M = np.zeros((2, observation_size(preview)))
    M[:, :N_STATE] = -K
    M[:, N_STATE : N_STATE + N_REF] = K[:, REF_STATE]
    return cls(M / float(v_supply), preview=preview, Ts=Ts)

  def save(self, path: str | Path, **extra: Any) -> Path:
    """Write the policy to ``path`` (.npz; ``extra``: more arrays to keep)."""
    from twsbr_mj.core import outputs

    path = Path(path)
    with outputs.writing("--out", path, force=True, mode="wb") as f:  # atomic, regular files only
      np.savez(f, M=self.M, mean=self.mean, std=self.std, preview=self.preview, Ts=self.Ts, **extra)
    return path

  @classmethod
  def load(cls, path: str | Path) -> LinearPolicy:
    """A policy saved by :meth:`save`; a :class:`DesignError` naming the file otherwise."""
    try:
      with np.load(path, allow_pickle=False) as z:
        fields = {k: z[k] for k in ("M", "mean", "std", "preview", "Ts")}
    except (OSError, ValueError, KeyError) as e:
      raise DesignError(f"policy = {str(path)!r}: not a linear policy .npz ({_one_line(e)})") from None
    try:
      return cls(
        fields["M"],
        mean=fields["mean"],
        std=fields["std"],
        preview=int(fields["preview"]),
        Ts=float(fields["Ts"]),
      )
    except DesignError as e:
      raise DesignError(f"policy = {str(path)!r}: {e}") from None


class _SB3Policy:
  """A Stable-Baselines3 model as obs -> a (deterministic)."""

  def __init__(self, model):
    self.model = model

  def __call__(self, obs: np.ndarray) -> np.ndarray:
    return self.model.predict(obs, deterministic=True)[0]


def _one_line(e: BaseException) -> str:
  return " ".join(str(e).split()) or type(e).__name__


def _array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
  try:
    a = np.array(value, dtype=float)
  except (TypeError, ValueError):
    raise DesignError(f"{name} must be an array of numbers, got {validators.show(value)}") from None
  if a.shape != shape:
    raise DesignError(f"{name} must have shape {shape}, got {a.shape}")
  if not bool(np.isfinite(a).all()):
    raise DesignError(f"{name} must be finite")
  return a


def load_policy(source) -> Callable[[np.ndarray], np.ndarray]:
  """A policy from a callable, a ``.npz`` linear policy or a Stable-Baselines3 ``.zip``."""
  if callable(source):
    return source
  if not isinstance(source, (str, Path)) or not str(source):
    raise DesignError(f"policy must be a file (.npz or .zip) or a callable, got {validators.show(source)}")
  path = Path(source)
  if not path.is_file():
    raise DesignError(f"policy = {str(source)!r}: no such file")
  if path.suffix.lower() == ".npz":
    return LinearPolicy.load(path)
  if path.suffix.lower() == ".zip":
    return _load_sb3(path)
  raise DesignError(f"policy = {str(source)!r}: expected a .npz linear policy or a Stable-Baselines3 .zip")


def _load_sb3(path: Path):
  try:
    import stable_baselines3 as sb3
  except ImportError:
    raise DesignError(
      f"policy = {str(path)!r}: a .zip policy needs Stable-Baselines3 (pip install stable-baselines3)"
    ) from None
  for name in ("PPO", "SAC", "TD3", "A2C", "DDPG"):
    try:
      return _SB3Policy(getattr(sb3, name).load(str(path), device="cpu"))
    except Exception:  # noqa: BLE001 - the next algorithm may be the one that saved it
      continue
  raise DesignError(f"policy = {str(path)!r}: not a Stable-Baselines3 PPO/SAC/TD3/A2C/DDPG model")


class PolicyController:
  """A policy (module docstring) as a controller (:mod:`twsbr_mj.controllers.base`).

  Args:
    params: the robot (its ``v_supply`` [V] scales the action).
    policy: a callable obs -> a, a LinearPolicy, or a file (.npz, .zip).
    Ts: control period [s]; a policy that records its own Ts must match it.
    u_limit: optional input limit [V] applied after the supply scaling.
    preview: future reference samples in the observation (default: the
      policy's own ``preview``, else 0).
  """

  name = "policy"

  def __init__(
    self,
    params,
    *,
    policy=None,
    Ts: float = DEFAULT_TS,
    u_limit: float | None = None,
    preview: int | None = None,
  ):
    if policy is None:
      raise DesignError("policy: missing; give a .npz linear policy, a Stable-Baselines3 .zip or a callable")
    self.source = policy if isinstance(policy, (str, Path)) else None
    self.policy = load_policy(policy)
    self.Ts = check_positive("Ts", Ts)
    own_Ts = getattr(self.policy, "Ts", None)
    if own_Ts is not None and not np.isclose(float(own_Ts), self.Ts, rtol=1e-9, atol=0.0):
      raise DesignError(f"Ts = {self.Ts:g} s differs from the policy's control period {float(own_Ts):g} s")
    own_preview = getattr(self.policy, "preview", None)
    if preview is None:
      preview = 0 if own_preview is None else own_preview
    self.preview = validators.positive_int("preview", preview, minimum=0, error=DesignError)
    if own_preview is not None and int(own_preview) != self.preview:
      raise DesignError(f"preview = {self.preview} differs from the policy's preview {int(own_preview)}")
    self.u_limit = check_positive("u_limit", u_limit, allow_none=True)
    self.v_supply = float(params.v_supply)

  def reset(self) -> None:
    pass

  def settings(self) -> dict:
    return {
      "policy": str(self.source) if self.source is not None else type(self.policy).__name__,
      "Ts": self.Ts,
      "preview": self.preview,
      "u_limit": self.u_limit,
    }

  def __call__(self, t: float, x: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, ControlInfo]:
    t0 = time.perf_counter()
    a = np.asarray(self.policy(observation(x, ref)), dtype=float).reshape(2)
    u = self.v_supply * np.clip(a, -1.0, 1.0)
    u, sat = clip_input(u, self.u_limit)
    return u, ControlInfo(solve_time=time.perf_counter() - t0, saturated=sat)
