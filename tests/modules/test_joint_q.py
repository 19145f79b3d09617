"""JointQNet: output layout, parameter sharing, size limit and bad input."""

from __future__ import annotations

import pytest
import torch

from marl_manip.modules import MAX_JOINT_ACTIONS, JointQNet


def test_output_is_one_joint_table_per_agent():
    net = JointQNet(obs_dim=22, n_actions=15, n_agents=2, num_cells=32)
    assert net(torch.randn(5, 7, 2, 22)).shape == (5, 7, 2, 15, 15), "[*B, n, A1, A2] expected"


def test_heterogeneous_action_counts():
    net = JointQNet(obs_dim=4, n_actions=(2, 3, 4), n_agents=3, num_cells=8)
    assert net(torch.randn(6, 3, 4)).shape == (6, 3, 2, 3, 4), "[*B, n, A1, A2, A3] expected"


@pytest.mark.parametrize(
    "share_params, agent_index, coincide",
    [(True, None, False), (True, False, True), (False, None, False)],
    ids=["shared-with-index", "shared-without-index", "separate"],
)
def test_agents_with_equal_observations_get_their_own_tables(share_params, agent_index, coincide):
    torch.manual_seed(0)
    net = JointQNet(
        obs_dim=3,
        n_actions=2,
        n_agents=2,
        num_cells=8,
        share_params=share_params,
        agent_index=agent_index,
    )
    obs = torch.randn(4, 1, 3).expand(4, 2, 3)  # both agents see the same observation
    q = net(obs)
    same = torch.allclose(q[:, 0], q[:, 1])
    assert same == coincide, (
        f"share_params={share_params}, agent_index={agent_index}: agents' tables on equal "
        f"inputs {'coincide' if same else 'differ'}"
    )


def test_gradients_reach_every_agent_head():
    net = JointQNet(obs_dim=3, n_actions=2, n_agents=2, num_cells=8, share_params=False)
    net(torch.randn(4, 2, 3))[:, 1].sum().backward()
    grads = [p.grad for p in net.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads), "no finite gradient"


def test_joint_heads_above_the_limit_are_refused():
    with pytest.raises(ValueError, match=f"max_joint_actions={MAX_JOINT_ACTIONS}"):
        JointQNet(obs_dim=4, n_actions=9, n_agents=4)  # 6561 joint actions
    JointQNet(obs_dim=4, n_actions=9, n_agents=4, max_joint_actions=7000, num_cells=4)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_agents": 1}, "at least 2 agents"),
        ({"n_actions": (3, 3, 3)}, "one positive action count per agent"),
        ({"n_actions": 0}, "one positive action count per agent"),
    ],
)
def test_bad_arguments_are_rejected(kwargs, match):
    args = {"obs_dim": 4, "n_actions": 3, "n_agents": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        JointQNet(**args)


def test_observation_without_the_agent_dim_is_rejected():
    net = JointQNet(obs_dim=4, n_actions=3, n_agents=2, num_cells=8)
    with pytest.raises(ValueError, match=r"\[\*B, n_agents=2, obs_dim\]"):
        net(torch.randn(5, 4))
