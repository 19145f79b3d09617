"""Builds the DA-RL / GT-RL networks, acting policies and losses for an env's "agents" group."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.modules import EGreedyModule, MultiAgentMLP, QValueModule

from marl_manip.losses import IndependentQLoss, NashQLoss
from marl_manip.modules import JointQNet, NashPolicy

OBS, ACTION = ("agents", "observation"), ("agents", "action")
ACTION_VALUE, CHOSEN = ("agents", "action_value"), ("agents", "chosen_action_value")
JOINT = ("agents", "joint_action_value")
EPS = 0.3
NUM_CELLS = 32


def da_rl(env, n_agents: int, n_actions: int, obs_dim: int):
    """Per-agent Q net, its QValueModule + EGreedyModule policy, and an IndependentQLoss."""
    net = MultiAgentMLP(
        obs_dim,
        n_actions,
        n_agents,
        centralized=False,
        share_params=True,
        depth=2,
        num_cells=NUM_CELLS,
    )
    qnet = TensorDictModule(net, in_keys=[OBS], out_keys=[ACTION_VALUE])
    spec = env.full_action_spec_unbatched
    policy = TensorDictSequential(
        qnet,
        QValueModule(
            action_space=None,
            spec=spec,
            action_value_key=ACTION_VALUE,
            out_keys=[ACTION, ACTION_VALUE, CHOSEN],
        ),
        EGreedyModule(spec, eps_init=EPS, eps_end=EPS, action_key=ACTION),
    )
    loss = IndependentQLoss(qnet, double_dqn=True)
    loss.make_value_estimator(gamma=0.95)
    return policy, loss


def gt_rl(env, n_agents: int, n_actions: int, obs_dim: int):
    """Joint-action Q net, its NashPolicy + EGreedyModule policy, and a NashQLoss."""
    net = JointQNet(obs_dim, n_actions, n_agents, depth=2, num_cells=NUM_CELLS)
    qnet = TensorDictModule(net, in_keys=[OBS], out_keys=[JOINT])
    policy = TensorDictSequential(
        qnet,
        NashPolicy(n_agents=n_agents),
        EGreedyModule(env.full_action_spec_unbatched, eps_init=EPS, eps_end=EPS, action_key=ACTION),
    )
    loss = NashQLoss(qnet)
    loss.make_value_estimator(gamma=0.95)
    return policy, loss


def check_one_update(env, method, n_agents: int, n_actions: int, steps: int, source: str) -> None:
    """Roll out ``method``'s policy for ``steps`` on ``env``, take one loss step, and assert the
    loss, gradients, per-agent terms and priority are what every TorchRL multi-agent env should
    give."""
    obs_dim = env.observation_spec[OBS].shape[-1]
    policy, loss = method(env, n_agents, n_actions, obs_dim)
    data = env.rollout(steps, policy, break_when_any_done=False).reshape(-1)
    out = loss(data)
    out["loss"].backward()
    grads = [p.grad for p in loss.parameters() if p.grad is not None]
    assert torch.isfinite(out["loss"]), f"loss is not finite on {source} data"
    assert grads and all(torch.isfinite(g).all() for g in grads), "gradients not finite"
    assert any(g.abs().sum() > 0 for g in grads), "no gradient reached the Q network"
    assert out["agents", "loss"].shape == (n_agents,), "per-agent loss terms missing"
    assert data["td_error"].shape == (data.numel(),), "priority must be [*B]"
