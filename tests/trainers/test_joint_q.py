"""algo.joint_q: which GT-RL representation the builder picks, and the sawyer4/sawyer6 envs."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.losses import NashQLoss, PairwiseNashQLoss
from marl_manip.trainers.algorithms import (
    AUTO_FULL_MAX_JOINT_ACTIONS,
    build_algorithm,
    gt_rl_representation,
)
from marl_manip.trainers.config import load_config


def test_auto_keeps_the_full_table_only_while_it_is_small():
    assert gt_rl_representation("auto", 15, 2) == "full"  # 225
    assert gt_rl_representation("auto", 15, 3) == "pairwise"  # 3,375
    assert gt_rl_representation("auto", 4, 5) == "full"  # 1,024
    assert 4**5 <= AUTO_FULL_MAX_JOINT_ACTIONS < 4**5 + 1
    assert gt_rl_representation("full", 15, 6) == "full"
    assert gt_rl_representation("pairwise", 15, 2) == "pairwise"


@pytest.mark.parametrize(("env", "n"), [("sawyer4_kinematic", 4), ("sawyer6_kinematic", 6)])
def test_many_arm_env_configs_set_the_arm_count(env, n):
    cfg = load_config([f"env={env}"])
    assert cfg.env.name == env and cfg.env.n_agents == n


@pytest.mark.parametrize(
    ("overrides", "loss_type"),
    [
        (["env.n_agents=2"], NashQLoss),
        (["env=sawyer4_kinematic"], PairwiseNashQLoss),
        (["env.n_agents=2", "algo.joint_q=pairwise"], PairwiseNashQLoss),
    ],
)
def test_builder_follows_joint_q_and_the_policy_acts(overrides, loss_type):
    cfg = load_config(["algo=gt_rl", "algo.hidden=[16]", *overrides])
    env = CooperativeCarryEnv(num_envs=3, seed=0, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    assert type(alg.loss) is loss_type
    assert isinstance(alg.policy, TensorDictSequential)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = alg.policy(env.reset())
    assert td["agents", "action"].shape == (3, env.n_agents)
    batch = env.rollout(2, alg.policy, break_when_any_done=False)[:, 0]
    out = alg.loss(batch)
    assert torch.isfinite(out["loss"]) and out["nash", "converged_frac"] >= 0
    env.close()


def test_bad_joint_q_is_refused_naming_the_key():
    with pytest.raises(ValueError, match=r"algo\.joint_q='table'"):
        load_config(["algo=gt_rl", "algo.joint_q=table"])
    with pytest.raises(ValueError, match=r"algo\.polymatrix_max_iter"):
        load_config(["algo=gt_rl", "algo.polymatrix_max_iter=0"])
