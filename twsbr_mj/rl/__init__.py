"""Learning in the benchmark: Gymnasium environments and augmented random search.

``import twsbr_mj.rl.envs`` registers the environments with Gymnasium (``import
twsbr_mj`` and ``import twsbr_mj.rl`` do not: they stay free of NumPy, MuJoCo
and Gymnasium, so that ``twsbr --help`` and ``twsbr train ars --help`` stay light)::

  import gymnasium as gym
  import twsbr_mj.rl.envs                  # or gym.make("twsbr_mj.rl.envs:twsbr/Balance-v0")
  env = gym.make("twsbr/Balance-v0", scenario="push")
  envs = gym.make_vec("twsbr/BalanceNXT-v0", num_envs=4)

* ``twsbr/Balance-v0`` (:mod:`.balance`): state and reference observed;
* ``twsbr/BalanceNXT-v0`` (:mod:`.balance_nxt`): the NXT sensor readings;
* ``twsbr train ars`` (:mod:`.ars`, :mod:`.settings`, :mod:`.cli`): a linear
  policy by augmented random search, its rollouts on the campaign engine (Dask).

docs/rl.md has the observation, action, reward and training details.
"""

from __future__ import annotations

ENVS = {
  "twsbr/Balance-v0": "twsbr_mj.rl.balance:BalanceEnv",
  "twsbr/BalanceNXT-v0": "twsbr_mj.rl.balance_nxt:BalanceNXTEnv",
}


def register_envs() -> None:
  """Register :data:`ENVS` with Gymnasium (again: a no-op). Imports Gymnasium."""
  from gymnasium.envs.registration import register, registry

  for env_id, entry_point in ENVS.items():
    if env_id not in registry:
      register(id=env_id, entry_point=entry_point)
