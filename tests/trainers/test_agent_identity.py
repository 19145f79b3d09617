"""Every shared-parameter network the trainer builds tells the agents apart by itself, and the
defaults of DA-RL and GT-RL learn one network per robot.

The carry env's observation ends with a one-hot agent index; the networks must not rely on it
(other envs have none), so these tests give both agents the same observation, index included.
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.trainers.algorithms import build_algorithm
from marl_manip.trainers.config import load_config

from .conftest import TINY

OBS = ("agents", "observation")
JOINT_Q = ("agents", "joint_action_value")
# algo -> (overrides, the per-agent output the shared network writes)
VALUES = {
    "da_rl": (["algo=da_rl", "algo.share_params=true"], ("agents", "action_value")),
    "vdn": (["algo=vdn"], ("agents", "action_value")),
    "qmix": (["algo=qmix"], ("agents", "action_value")),
    "gt_rl": (["algo=gt_rl", "algo.joint_q=full", "algo.share_params=true"], JOINT_Q),
    "gt_rl_pairwise": (
        ["algo=gt_rl", "algo.joint_q=pairwise", "algo.share_params=true"],
        ("agents", "utility"),
    ),
}


@pytest.mark.parametrize("algo", sorted(VALUES))
def test_shared_networks_give_agents_with_equal_observations_their_own_values(algo):
    torch.manual_seed(0)
    overrides, key = VALUES[algo]
    cfg = load_config([*TINY, *overrides])
    assert cfg.algo.share_params, f"{overrides} should share parameters"
    env = CooperativeCarryEnv(num_envs=cfg.env.num_envs, seed=0, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    td = env.reset()
    td[OBS] = td[OBS][:, :1].expand_as(td[OBS]).clone()  # agent 1 sees exactly what agent 0 sees
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        values = alg.policy(td)[key]
    assert not torch.allclose(values[:, 0], values[:, 1]), (
        f"{algo}: both agents got the same {key[-1]} from the same observation; "
        "the shared network does not know which agent it computes for"
    )


# algo -> (overrides, a per-robot output of its value network)
PER_ROBOT = {
    "da_rl": ([], ("agents", "action_value")),
    "gt_rl": (["algo=gt_rl"], JOINT_Q),
    "gt_rl_pairwise": (["algo=gt_rl", "algo.joint_q=pairwise"], ("agents", "pairwise")),
}


@pytest.mark.parametrize("algo", sorted(PER_ROBOT))
def test_default_gives_each_robot_its_own_q_network(algo):
    """DA-RL's and GT-RL's default (``AlgoConfig.share_params=False``, which ``ALGO_OPTIONS`` keeps)
    is the paper's distributed learner: changing robot 1's network leaves robot 0's values
    untouched."""
    torch.manual_seed(0)
    overrides, key = PER_ROBOT[algo]
    cfg = load_config([*TINY, *overrides])
    assert not cfg.algo.share_params
    env = CooperativeCarryEnv(num_envs=cfg.env.num_envs, seed=0, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        before = alg.policy(td.clone())[key]
        for name, param in alg.policy.named_parameters():
            assert param.shape[0] == env.n_agents, f"{name} {tuple(param.shape)} is shared"
            param[1].add_(0.1)  # robot 1's network only
        after = alg.policy(td.clone())[key]
    assert torch.equal(after[:, 0], before[:, 0]), "robot 0's values moved with robot 1's network"
    assert not torch.allclose(after[:, 1], before[:, 1]), "robot 1's values did not move"
