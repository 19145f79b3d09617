"""Builds the DA-RL / GT-RL networks, acting policies and losses for an env's "agents" group."""

from __future__ import annotations

from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.modules import EGreedyModule, MultiAgentMLP, QValueModule

from marl_manip.losses import IndependentQLoss, NashQLoss
from marl_manip.modules import EquilibriumPolicy, JointActionQNet

OBS, ACTION = ("agents", "observation"), ("agents", "action")
ACTION_VALUE, CHOSEN = ("agents", "action_value"), ("agents", "chosen_action_value")
JOINT = ("agents", "joint_action_value")
EPS = 0.3
NUM_CELLS = 32


def da_rl(env, n_agents: int, n_actions: int, obs_dim: int):
    """Per-agent Q net, its QValueModule + EGreedyModule policy, and an IndependentQLoss."""
    net = MultiAgentMLP(obs_dim, n_actions, n_agents, centralized=False, share_params=True,
                        depth=2, num_cells=NUM_CELLS)
    qnet = TensorDictModule(net, in_keys=[OBS], out_keys=[ACTION_VALUE])
    spec = env.full_action_spec_unbatched
    policy = TensorDictSequential(
        qnet,
        QValueModule(action_space=None, spec=spec, action_value_key=ACTION_VALUE,
                     out_keys=[ACTION, ACTION_VALUE, CHOSEN]),
        EGreedyModule(spec, eps_init=EPS, eps_end=EPS, action_key=ACTION),
    )
    loss = IndependentQLoss(qnet, double_dqn=True)
    loss.make_value_estimator(gamma=0.95)
    return policy, loss


def gt_rl(env, n_agents: int, n_actions: int, obs_dim: int):
    """Joint-action Q net, its EquilibriumPolicy + EGreedyModule policy, and a NashQLoss."""
    net = JointActionQNet(obs_dim, n_actions, n_agents, depth=2, num_cells=NUM_CELLS)
    qnet = TensorDictModule(net, in_keys=[OBS], out_keys=[JOINT])
    policy = TensorDictSequential(
        qnet,
        EquilibriumPolicy(n_agents=n_agents),
        EGreedyModule(env.full_action_spec_unbatched, eps_init=EPS, eps_end=EPS,
                      action_key=ACTION),
    )
    loss = NashQLoss(qnet)
    loss.make_value_estimator(gamma=0.95)
    return policy, loss
