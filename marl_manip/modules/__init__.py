"""Networks and policies for DA-RL and GT-RL.

- :class:`AgentMLP`: per-agent MLP as batched products; appends the agent index when shared.
- :class:`DuelingHead`: Q values from a state value and mean-centred advantages (a dueling Q).
- :class:`JointQNet`: joint-action Q values ``[*B, n_agents, A_1, ..., A_N]`` (GT-RL).
- :class:`NashPolicy`: acts on the stage-game Nash equilibrium of the online joint Q.
- :class:`PairwiseQNet`: factored Q, per-agent utilities ``[*B, N, A]`` plus pairwise tables
  ``[*B, N, N, A, A]`` (GT-RL for many agents; a polymatrix stage game).
- :class:`PairwiseNashPolicy`: acts on the polymatrix stage-game equilibrium of a pairwise Q.
- DA-RL acts with TorchRL's :class:`~torchrl.modules.QValueModule` and
  :class:`~torchrl.modules.EGreedyModule` on the per-agent Q ``[*B, n_agents, A]``.

The full joint table and the pairwise factoring pair by name: :class:`JointQNet` /
:class:`NashPolicy` / :class:`~marl_manip.losses.NashQLoss` and :class:`PairwiseQNet` /
:class:`PairwiseNashPolicy` / :class:`~marl_manip.losses.PairwiseNashQLoss`. The former names
``JointActionQNet``, ``EquilibriumPolicy`` and ``PolymatrixPolicy`` still resolve, with a
``DeprecationWarning``, and so do ``expected_payoffs`` and ``solve_stage_games``, now in
:mod:`marl_manip.nash.stage_game` with the operator they call.
"""

from marl_manip.deprecation import renamed_attributes
from marl_manip.modules.agent_mlp import AgentMLP, convert_legacy_state_dict
from marl_manip.modules.dueling import DuelingHead
from marl_manip.modules.joint_q import MAX_JOINT_ACTIONS, JointQNet, joint_action_count
from marl_manip.modules.nash_policy import NashPolicy
from marl_manip.modules.pairwise_nash_policy import PairwiseNashPolicy
from marl_manip.modules.pairwise_q import PairwiseQNet, pairwise_output_count
from marl_manip.nash import stage_game

__all__ = [
    "AgentMLP",
    "DuelingHead",
    "NashPolicy",
    "JointQNet",
    "MAX_JOINT_ACTIONS",
    "PairwiseQNet",
    "PairwiseNashPolicy",
    "convert_legacy_state_dict",
    "pairwise_output_count",
    "joint_action_count",
]

__getattr__ = renamed_attributes(
    __name__,
    {
        "JointActionQNet": ("marl_manip.modules.JointQNet", JointQNet),
        "EquilibriumPolicy": ("marl_manip.modules.NashPolicy", NashPolicy),
        "PolymatrixPolicy": ("marl_manip.modules.PairwiseNashPolicy", PairwiseNashPolicy),
        "expected_payoffs": ("marl_manip.nash.expected_payoffs", stage_game.expected_payoffs),
        "solve_stage_games": ("marl_manip.nash.solve_stage_games", stage_game.solve_stage_games),
    },
)
