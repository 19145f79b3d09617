"""The centralised single-agent view of the task for gymnasium-based libraries.

``gymnasium.make("marl_manip/CooperativeCarry-v0", **CarryConfig fields)``: one agent picks the
joint action ``a = (a^1, ..., a^N)`` as one ``Discrete(A**N)`` index (robot 1's action most
significant) and receives the system reward ``sum_k r^k``; the observation is the common state
``s``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from marl_manip.envs.carry_env import KEYS, CooperativeCarryEnv
from marl_manip.envs.registration import GYM_ID

__all__ = ["CentralizedCarryEnv", "GYM_ID"]


class CentralizedCarryEnv(gym.Env):
    """One episode at a time; ``info`` carries ``success`` and the per-robot ``rewards [N]``.

    Example:
        >>> import gymnasium
        >>> import marl_manip.envs  # registers the id
        >>> env = gymnasium.make("marl_manip/CooperativeCarry-v0", robot="planar3")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.action_space
        ((12,), Discrete(49))
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": CooperativeCarryEnv.metadata["render_fps"],
    }

    def __init__(self, render_mode: str | None = None, **config) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._env = CooperativeCarryEnv(num_envs=1, **config)
        n, a = self._env.n_agents, self._env.num_actions
        self._radix = a ** torch.arange(n - 1, -1, -1)
        self.action_space = gym.spaces.Discrete(a**n)
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, (self._env.task.state_dim,), np.float32
        )
        self._td = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._env.set_seed(seed)
        self._td = self._env.reset()
        return self._td[KEYS.state][0].numpy(), {}

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        joint = (int(action) // self._radix) % self._env.num_actions  # [N]
        self._td.set(KEYS.action, joint.unsqueeze(0))
        nxt = self._env.step(self._td)["next"]
        self._td = nxt
        info = {
            "success": bool(nxt[KEYS.success]),
            "rewards": nxt[KEYS.reward][0, :, 0].numpy(),
            "physics_failure": bool(nxt[KEYS.physics_failure]),
        }
        return (
            nxt[KEYS.state][0].numpy(),
            float(nxt[KEYS.system_reward]),
            bool(nxt[KEYS.terminated]),
            bool(nxt[KEYS.truncated]),
            info,
        )

    def render(self):
        return self._env.render() if self.render_mode == "rgb_array" else None

    def close(self):
        self._env.close()
