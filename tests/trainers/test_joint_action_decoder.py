"""JointActionDecoder: central DQN's joint index -> per-agent actions, agent 1 most significant."""

from __future__ import annotations

import itertools

import pytest
import torch

from marl_manip.trainers.algorithms import JointActionDecoder


@pytest.mark.parametrize("num_actions, n_agents", [(2, 2), (3, 3), (7, 2), (5, 1)])
def test_decodes_every_joint_index_in_row_major_order(num_actions, n_agents):
    decode = JointActionDecoder(num_actions, n_agents)
    joint = torch.arange(num_actions**n_agents)
    want = torch.tensor(list(itertools.product(range(num_actions), repeat=n_agents)))
    got = decode(joint)
    assert got.shape == (num_actions**n_agents, n_agents) and got.dtype == torch.int64
    assert torch.equal(got, want)


def test_inverse_of_the_row_major_encoding_on_batches():
    num_actions, n_agents = 7, 3  # the planar3 action set, three arms
    decode = JointActionDecoder(num_actions, n_agents)
    actions = torch.randint(
        num_actions, (4, 5, n_agents), generator=torch.Generator().manual_seed(0)
    )
    radix = torch.tensor([num_actions**2, num_actions, 1])
    joint = (actions * radix).sum(-1)  # [4, 5]
    assert torch.equal(decode(joint), actions)


def test_agent_one_is_the_most_significant_digit():
    decode = JointActionDecoder(num_actions=4, n_agents=2)
    assert decode(torch.tensor(1)).tolist() == [0, 1]  # the last agent's action moves fastest
    assert decode(torch.tensor(4)).tolist() == [1, 0]
    assert decode(torch.tensor(15)).tolist() == [3, 3]


def test_radix_follows_the_module_to_another_dtype_device_and_is_not_saved():
    decode = JointActionDecoder(3, 2)
    assert "radix" not in decode.state_dict()  # derived, not a parameter of the policy
    assert decode.to("meta")(torch.zeros(2, dtype=torch.int64, device="meta")).shape == (2, 2)
