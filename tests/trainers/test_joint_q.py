"""algo.joint_q: which GT-RL representation the builder picks, and the sawyer4/sawyer6 envs."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.losses import NashQLoss, PairwiseNashQLoss
from marl_manip.trainers.algorithms import (
    FULL_MAX_JOINT_ACTIONS,
    build_algorithm,
    gt_rl_representation,
)
from marl_manip.trainers.config import ConfigError, load_config, merge_config


def test_auto_keeps_the_full_table_only_while_it_is_small():
    assert gt_rl_representation("auto", 15, 2) == "full"  # 225
    assert gt_rl_representation("auto", 15, 3) == "pairwise"  # 3,375
    assert gt_rl_representation("auto", 4, 5) == "full"  # 1,024
    assert 4**5 <= FULL_MAX_JOINT_ACTIONS < 4**5 + 1
    assert gt_rl_representation("full", 15, 2) == "full"
    assert gt_rl_representation("pairwise", 15, 2) == "pairwise"


@pytest.mark.parametrize("n", [3, 6])
def test_full_table_beyond_its_limit_is_refused_naming_the_key(n):
    """From 3 Sawyers the trainer does not build the full table; the error names the value."""
    cfg = load_config(["algo=gt_rl", "algo.joint_q=full", f"env.n_agents={n}"])
    env = CooperativeCarryEnv(num_envs=2, seed=0, **cfg.carry_kwargs())
    with pytest.raises(ConfigError, match=rf"algo\.joint_q='full'.*n_agents={n}.*pairwise"):
        build_algorithm(cfg, env)
    env.close()
    with pytest.raises(ConfigError, match=r"3,375 joint actions per agent"):
        gt_rl_representation("full", 15, 3)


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
    with pytest.raises(ValueError, match=r"algo\.polymatrix_random_starts=-1"):
        load_config(["algo=gt_rl", "algo.polymatrix_random_starts=-1"])
    for bad, expected in (("0", r"null \(full pair tables\) or an int >= 1"), ("2.5", "an int")):
        match = rf"algo\.pairwise_rank='?{bad}'?.*expected {expected}"
        with pytest.raises(ValueError, match=match):
            load_config(["algo=gt_rl", f"algo.pairwise_rank={bad}"])


@pytest.mark.parametrize(("override", "rank"), [([], 1), (["algo.pairwise_rank=null"], None)])
def test_pairwise_rank_reaches_the_network(override, rank):
    cfg = load_config(["algo=gt_rl", "env=sawyer4_kinematic", "algo.hidden=[16]", *override])
    env = CooperativeCarryEnv(num_envs=2, seed=0, **cfg.carry_kwargs())
    net = build_algorithm(cfg, env).loss.value_network.module[0].module
    env.close()
    assert net.rank == rank
    tables = net(torch.randn(3, 4, env.observation_spec["agents", "observation"].shape[-1]))[1]
    assert int(torch.linalg.matrix_rank(tables[0, 0, 1])) == (rank or 15)  # float32 tolerance


def test_polymatrix_search_options_reach_the_learner_and_the_policy():
    cfg = load_config(
        [
            "algo=gt_rl",
            "env=sawyer4_kinematic",
            "algo.polymatrix_random_starts=5",
            "algo.polymatrix_max_iter=7",
        ]
    )
    env = CooperativeCarryEnv(num_envs=2, seed=0, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    env.close()
    for solver in (alg.loss.nash_stage.solver, alg.policy[1].solver):
        assert solver.keywords["random_starts"] == 5 and solver.keywords["max_iter"] == 7


def test_a_run_saved_before_pairwise_rank_resumes_with_its_dense_tables():
    # Checkpoints store the whole config; one written before the key existed has no
    # algo.pairwise_rank and must rebuild the free pair tables it was trained with.
    saved = dataclasses.asdict(load_config(["algo=gt_rl", "env=sawyer4_kinematic"]))
    assert saved["algo"].pop("pairwise_rank") == 1
    assert merge_config(saved).algo.pairwise_rank is None
