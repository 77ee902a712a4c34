"""Importing this module registers ``twsbr/Balance-v0`` and ``twsbr/BalanceNXT-v0``
with Gymnasium (as Gymnasium's own ``gymnasium.envs`` does for its environments):
``import twsbr_mj.rl.envs``, or ``gym.make("twsbr_mj.rl.envs:twsbr/Balance-v0")``.
"""

from __future__ import annotations

from twsbr_mj.rl import ENVS, register_envs
from twsbr_mj.rl.balance import BalanceEnv, BalanceSettings, RewardWeights
from twsbr_mj.rl.balance_nxt import BalanceNXTEnv

register_envs()

__all__ = ["ENVS", "BalanceEnv", "BalanceNXTEnv", "BalanceSettings", "RewardWeights"]
