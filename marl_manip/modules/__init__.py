"""Networks and policies for DA-RL and GT-RL.

- :class:`AgentMLP`: per-agent MLP as batched products; appends the agent index when shared.
- :class:`JointActionQNet`: joint-action Q values ``[*B, n_agents, A_1, ..., A_N]`` (GT-RL).
- :class:`EquilibriumPolicy`: acts on the stage-game Nash equilibrium of the online joint Q.
- :class:`PairwiseQNet`: factored Q, per-agent utilities ``[*B, N, A]`` plus pairwise tables
  ``[*B, N, N, A, A]`` (GT-RL for many agents; a polymatrix stage game).
- :class:`PolymatrixPolicy`: acts on the polymatrix stage-game equilibrium of a pairwise Q.
- DA-RL acts with TorchRL's :class:`~torchrl.modules.QValueModule` and
  :class:`~torchrl.modules.EGreedyModule` on the per-agent Q ``[*B, n_agents, A]``.
"""

from marl_manip.modules.agent_mlp import AgentMLP, convert_legacy_state_dict
from marl_manip.modules.equilibrium_policy import EquilibriumPolicy
from marl_manip.modules.joint_q import MAX_JOINT_ACTIONS, JointActionQNet, joint_action_count
from marl_manip.modules.pairwise_q import PairwiseQNet, pairwise_output_count
from marl_manip.modules.polymatrix_policy import PolymatrixPolicy
from marl_manip.modules.stage_game import expected_payoffs, solve_stage_games

__all__ = [
    "AgentMLP",
    "EquilibriumPolicy",
    "JointActionQNet",
    "MAX_JOINT_ACTIONS",
    "PairwiseQNet",
    "PolymatrixPolicy",
    "convert_legacy_state_dict",
    "pairwise_output_count",
    "expected_payoffs",
    "joint_action_count",
    "solve_stage_games",
]
