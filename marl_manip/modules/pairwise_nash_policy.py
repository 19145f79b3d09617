"""GT-RL acting on a pairwise Q: play each agent's part of the polymatrix stage-game equilibrium."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from marl_manip.modules.strategy_policy import StrategyPolicy
from marl_manip.nash import PolymatrixSolution, solve_polymatrix

__all__ = ["PairwiseNashPolicy"]


class PairwiseNashPolicy(StrategyPolicy):
    r"""Acts on the Nash equilibrium of the polymatrix stage game of a pairwise Q.

    Reads ``utility [*B, n_agents, A]`` and ``pairwise [*B, n_agents, n_agents, A, A]`` (written by
    a :class:`~marl_manip.modules.PairwiseQNet` module placed before it), solves every stage game
    of the batch at once with ``solver`` (no gradients) and writes each agent's action
    ``int64 [*B, n_agents]`` and strategy ``[*B, n_agents, A]``. ``mode`` is as in
    :class:`~marl_manip.modules.NashPolicy`; append TorchRL's
    :class:`~torchrl.modules.EGreedyModule` on the action key for ε-greedy exploration.

    Args:
        solver: ``(utility, pairwise) -> PolymatrixSolution``; defaults to
            :func:`~marl_manip.nash.solve_polymatrix` (use ``functools.partial`` for options).

    Keyword Args:
        mode: ``"argmax"`` (default) or ``"sample"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule, TensorDictSequential
        >>> from marl_manip.modules import PairwiseQNet, PairwiseNashPolicy
        >>> B, n_agents, obs_dim, A = 4, 5, 6, 3
        >>> qnet = TensorDictModule(
        ...     PairwiseQNet(obs_dim, A, n_agents, num_cells=16),
        ...     in_keys=[("agents", "observation")],
        ...     out_keys=[("agents", "utility"), ("agents", "pairwise")])
        >>> policy = TensorDictSequential(qnet, PairwiseNashPolicy())
        >>> td = TensorDict({"agents": TensorDict(
        ...     {"observation": torch.randn(B, n_agents, obs_dim)}, [B, n_agents])}, [B])
        >>> policy(td)["agents", "action"].shape  # [*B, n_agents]
        torch.Size([4, 5])
        >>> td["agents", "nash_strategy"].shape  # [*B, n_agents, A]
        torch.Size([4, 5, 3])
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read and written by :class:`PairwiseNashPolicy`.

        Attributes:
            utility: input utilities ``[*B, n_agents, A]``. Defaults to ``("agents", "utility")``.
            pairwise: input pair tables ``[*B, n_agents, n_agents, A, A]``.
                Defaults to ``("agents", "pairwise")``.
            action: output actions ``int64 [*B, n_agents]``. Defaults to ``("agents", "action")``.
            strategy: output equilibrium strategies ``[*B, n_agents, A]``.
                Defaults to ``("agents", "nash_strategy")``.
        """

        utility: NestedKey = ("agents", "utility")
        pairwise: NestedKey = ("agents", "pairwise")
        action: NestedKey = ("agents", "action")
        strategy: NestedKey = ("agents", "nash_strategy")

    default_keys = _AcceptedKeys

    def __init__(
        self,
        solver: Callable[[torch.Tensor, torch.Tensor], PolymatrixSolution] = solve_polymatrix,
        *,
        mode: str = "argmax",
    ) -> None:
        super().__init__(mode)
        self.solver = solver
        self._reset_keys()

    def _sync_keys(self) -> None:
        keys = self._tensor_keys
        self.in_keys = [keys.utility, keys.pairwise]
        self.out_keys = [keys.action, keys.strategy]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self._tensor_keys
        solution = self.solver(tensordict.get(keys.utility), tensordict.get(keys.pairwise))
        return self._act(tensordict, solution.strategies)  # [*B, N, A]
