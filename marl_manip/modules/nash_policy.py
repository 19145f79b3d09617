"""GT-RL acting: play each agent's part of the stage-game equilibrium of the online joint Q."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from marl_manip.modules.strategy_policy import StrategyPolicy
from marl_manip.nash import NashValueOperator, solve_stage_games


class NashPolicy(StrategyPolicy):
    r"""Acts on the Nash equilibrium of the stage game :math:`(Q^1(s), \ldots, Q^N(s))`.

    Reads the joint Q ``[*B, n_agents, A, ..., A]`` (written by a
    :class:`~marl_manip.modules.JointQNet` module placed before it), solves every stage game
    of the batch at once with a :class:`~marl_manip.nash.NashValueOperator` (no per-env loop, no
    gradients) and writes each agent's action ``[*B, n_agents]`` and strategy
    ``[*B, n_agents, A]``.

    ``mode="argmax"`` plays each agent's most likely equilibrium action (the paper's deterministic
    policy); ``mode="sample"`` samples from the equilibrium strategies when the exploration type
    is random (TorchRL's default while collecting) and falls back to the argmax under
    ``ExplorationType.DETERMINISTIC``. ε-greedy exploration: append TorchRL's
    :class:`~torchrl.modules.EGreedyModule` on the same action key (one draw per agent).

    Args:
        operator: the stage-game solver; defaults to ``NashValueOperator(n_agents=n_agents)``.

    Keyword Args:
        n_agents: number of agents when ``operator`` is not given. Defaults to 2.
        mode: ``"argmax"`` (default) or ``"sample"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule, TensorDictSequential
        >>> from torchrl.data import Categorical, Composite
        >>> from torchrl.modules import EGreedyModule
        >>> from marl_manip.modules import NashPolicy, JointQNet
        >>> B, n_agents, obs_dim, A = 4, 2, 6, 3
        >>> qnet = TensorDictModule(
        ...     JointQNet(obs_dim, A, n_agents, num_cells=16),
        ...     in_keys=[("agents", "observation")], out_keys=[("agents", "joint_action_value")])
        >>> spec = Composite(agents=Composite(
        ...     action=Categorical(A, shape=(n_agents,)), shape=(n_agents,)))
        >>> policy = TensorDictSequential(
        ...     qnet, NashPolicy(),
        ...     EGreedyModule(spec, eps_init=0.1, action_key=("agents", "action")))
        >>> td = TensorDict({"agents": TensorDict(
        ...     {"observation": torch.randn(B, n_agents, obs_dim)}, [B, n_agents])}, [B])
        >>> policy(td)["agents", "action"].shape  # [*B, n_agents]
        torch.Size([4, 2])
        >>> td["agents", "nash_strategy"].shape  # [*B, n_agents, A]
        torch.Size([4, 2, 3])
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read and written by :class:`NashPolicy`.

        Attributes:
            joint_action_value: input joint Q ``[*B, n_agents, A, ..., A]``.
                Defaults to ``("agents", "joint_action_value")``.
            action: output actions ``int64 [*B, n_agents]``. Defaults to ``("agents", "action")``.
            strategy: output equilibrium strategies ``[*B, n_agents, A]``.
                Defaults to ``("agents", "nash_strategy")``.
        """

        joint_action_value: NestedKey = ("agents", "joint_action_value")
        action: NestedKey = ("agents", "action")
        strategy: NestedKey = ("agents", "nash_strategy")

    default_keys = _AcceptedKeys

    def __init__(
        self,
        operator: NashValueOperator | None = None,
        *,
        n_agents: int = 2,
        mode: str = "argmax",
    ) -> None:
        super().__init__(mode)
        self.operator = NashValueOperator(n_agents=n_agents) if operator is None else operator
        self._reset_keys()

    def _sync_keys(self) -> None:
        keys = self._tensor_keys
        self.in_keys = [keys.joint_action_value]
        self.out_keys = [keys.action, keys.strategy]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self._tensor_keys
        joint_q = tensordict.get(keys.joint_action_value)
        n_agents = joint_q.ndim - tensordict.batch_dims - 1  # [*B, N, A_1..A_N]
        if n_agents < 2 or joint_q.shape[tensordict.batch_dims] != n_agents:
            raise ValueError(
                f"The joint Q {keys.joint_action_value!r} has shape {tuple(joint_q.shape)} under "
                f"a tensordict of batch size {tuple(tensordict.batch_size)}; expected "
                "[*B, n_agents, A_1, ..., A_N] with one action dim per agent."
            )
        strategies, _ = solve_stage_games(self.operator, joint_q, n_agents)
        strategy = torch.stack(strategies, -2)  # [*B, N, A]
        return self._act(tensordict, strategy)
