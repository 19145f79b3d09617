"""The gymnasium id of the centralised view (:class:`~marl_manip.envs.gym_env.CentralizedCarryEnv`),
registered by ``import marl_manip.envs`` without importing the env stack: gymnasium imports the
env's module on the first ``gymnasium.make``.
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["GYM_ID", "register"]

GYM_ID = "marl_manip/CooperativeCarry-v0"


def register() -> None:
    """Register :data:`GYM_ID` with gymnasium (idempotent)."""
    if GYM_ID not in gym.registry:
        gym.register(id=GYM_ID, entry_point="marl_manip.envs.gym_env:CentralizedCarryEnv")
