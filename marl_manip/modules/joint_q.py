"""Joint-action Q network: one ``Q^k(s, a^1, ..., a^N)`` table per agent (GT-RL, eq. 7)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from marl_manip.deprecation import renamed_attributes
from marl_manip.modules.agent_mlp import AgentMLP, check_observation

# Largest joint-action count |A_1| x ... x |A_N| a joint-Q head may have by default. The head's
# last layer holds num_cells x (joint actions) weights per agent and the N-player stage game
# grows as |A|^N: 2 agents x 15 actions = 225 joint actions, 3 x 15 = 3,375, 4 x 15 = 50,625.
MAX_JOINT_ACTIONS: int = 4096


def joint_action_count(n_actions: Sequence[int], max_joint_actions: int = MAX_JOINT_ACTIONS) -> int:
    """Returns ``prod(n_actions)``; raises a ValueError if it exceeds ``max_joint_actions``."""
    count = math.prod(n_actions)
    if count > max_joint_actions:
        raise ValueError(
            f"A joint-action Q over n_actions={tuple(n_actions)} has {count} joint actions per "
            f"agent, more than max_joint_actions={max_joint_actions}. Joint actions grow as "
            "|A|^N with the number of agents N; use fewer agents or actions, or raise "
            "max_joint_actions knowingly."
        )
    return count


class JointQNet(nn.Module):
    r"""Per-agent joint-action Q values from per-agent observations.

    Maps ``obs [*B, n_agents, obs_dim]`` to ``Q [*B, n_agents, A_1, ..., A_N]`` where
    ``Q[..., k, a_1, ..., a_N]`` is :math:`Q^k(s, a^1, \ldots, a^N)`, through
    :class:`~marl_manip.modules.AgentMLP` with ``prod(A_i)`` outputs per agent
    (:meth:`joint_payoff` computes only the outputs of one joint action). Axis ``1 + i`` of agent
    ``k``'s table is agent ``i``'s action, so agent ``k`` must know that it is ``k``: a shared
    network appends the one-hot agent index to its input itself (``agent_index``), and the default
    learns on envs whose observations do not identify the agent.

    Args:
        obs_dim: per-agent observation size.
        n_actions: actions per agent, an int (same for all) or one int per agent.
        n_agents: number of agents ``N``.

    Keyword Args:
        max_joint_actions: refuse heads with more joint actions than this
            (default :data:`MAX_JOINT_ACTIONS` = 4096).
        **mlp_options: the keyword arguments of :class:`~marl_manip.modules.AgentMLP`
            (``share_params``, ``centralized``, ``agent_index``, ``depth``, ``num_cells``,
            ``activation_class``, ``layer_norm``, ``device``), with its defaults.

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from marl_manip.modules import JointQNet
        >>> net = JointQNet(obs_dim=22, n_actions=15, n_agents=2, num_cells=64)
        >>> net(torch.randn(8, 2, 22)).shape  # [*B, n_agents, A1, A2]
        torch.Size([8, 2, 15, 15])
        >>> module = TensorDictModule(net, in_keys=[("agents", "observation")],
        ...                           out_keys=[("agents", "joint_action_value")])
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int | Sequence[int],
        n_agents: int,
        *,
        max_joint_actions: int = MAX_JOINT_ACTIONS,
        **mlp_options,
    ) -> None:
        super().__init__()
        if n_agents < 2:
            raise ValueError(f"n_agents={n_agents}; a joint-action Q needs at least 2 agents.")
        if isinstance(n_actions, int):
            n_actions = (n_actions,) * n_agents
        n_actions = tuple(int(a) for a in n_actions)
        if len(n_actions) != n_agents or min(n_actions) < 1:
            raise ValueError(
                f"n_actions={n_actions} must hold one positive action count per agent "
                f"(n_agents={n_agents})."
            )
        self.n_agents, self.n_actions = n_agents, n_actions
        self.mlp = AgentMLP(
            obs_dim,
            joint_action_count(n_actions, max_joint_actions),
            n_agents,
            **mlp_options,
        )
        # row-major strides of the joint index (a list, not a buffer: no new state_dict entry)
        self.strides = [math.prod(n_actions[i + 1 :]) for i in range(n_agents)]

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """``observation [*B, n_agents, obs_dim]`` -> ``Q [*B, n_agents, A_1, ..., A_N]``."""
        check_observation(observation, self.n_agents)
        return self.mlp(observation).unflatten(-1, self.n_actions)

    def joint_payoff(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Each agent's :math:`Q^k(s, a)` ``[*B, N]`` at the joint action ``action int64 [*B, N]``.

        Equal to ``self(observation)`` at ``action`` (values and gradients), but only the one
        output of each agent's head that the joint action selects is computed (its row of the
        output layer, agent ``k``'s own layer when each agent has one, dotted with the last
        hidden layer). The action is not range-checked here (the loss checks it).
        """
        check_observation(observation, self.n_agents)
        hidden, weight, bias = self.mlp.hidden_and_head(observation)  # [*B, N, H]
        strides = torch.tensor(self.strides, device=action.device)
        joint = (action * strides).sum(-1, keepdim=True)  # [*B, 1]: row-major joint index
        if weight.ndim == 3:  # one output layer per agent [N, prod A, H]: agent k's row
            agent = torch.arange(self.n_agents, device=action.device)
            rows, offset = weight[agent, joint], bias[agent, joint]  # [*B, N, H], [*B, N]
        else:  # [*B, 1, H], [*B, 1]: the same row for every agent
            rows, offset = weight[joint], bias[joint]
        return (hidden * rows).sum(-1) + offset


__getattr__ = renamed_attributes(
    __name__, {"JointActionQNet": (f"{__name__}.JointQNet", JointQNet)}
)
