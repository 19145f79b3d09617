"""Acting on stage-game equilibrium strategies: the base of the GT-RL policies."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, exploration_type

from marl_manip.keyed_module import KeyedModule

__all__ = ["MODES", "StrategyPolicy", "act_on_strategies"]

MODES = ("argmax", "sample")


def act_on_strategies(strategy: torch.Tensor, mode: str) -> torch.Tensor:
    """Actions ``int64 [*B, n_agents]`` from equilibrium strategies ``[*B, n_agents, A]``.

    ``"argmax"``: each agent's most likely action. ``"sample"``: a draw from each strategy when
    the exploration type is random (TorchRL's default while collecting), else the argmax.
    """
    if mode == "sample" and exploration_type() in (ExplorationType.RANDOM, None):
        flat = strategy.flatten(0, -2).clamp_min(0.0)
        return torch.multinomial(flat, 1).view(strategy.shape[:-1])
    return strategy.argmax(-1)


class StrategyPolicy(KeyedModule):
    """Base of the policies that play each agent's part of a stage-game equilibrium.

    Checks ``mode`` (one of :data:`MODES`) and writes the actions and strategies
    (:meth:`_act`). A subclass's ``_AcceptedKeys`` has ``action`` and ``strategy``; its
    ``forward`` solves the stage games and calls :meth:`_act`.
    """

    def __init__(self, mode: str) -> None:
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode={mode!r}; expected one of {MODES}.")
        self.mode = mode

    def _act(self, tensordict: TensorDictBase, strategy: torch.Tensor) -> TensorDictBase:
        """Writes ``action int64 [*B, N]`` (by ``mode``) and ``strategy [*B, N, A]``."""
        keys = self.tensor_keys
        tensordict.set(keys.action, act_on_strategies(strategy, self.mode))
        tensordict.set(keys.strategy, strategy)
        return tensordict
