"""``algo.layer_norm`` reaches every per-agent network the trainer builds and changes its function,
not its parameters."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.modules import AgentMLP
from marl_manip.trainers.algorithms import build_algorithm
from marl_manip.trainers.config import load_config

from .conftest import TINY

# algo -> (overrides, an output of its value network)
ALGOS = {
    "da_rl": (["algo=da_rl"], ("agents", "action_value")),
    "vdn": (["algo=vdn"], ("agents", "action_value")),
    "gt_rl": (["algo=gt_rl", "algo.joint_q=full"], ("agents", "joint_action_value")),
    "gt_rl_pairwise": (["algo=gt_rl", "algo.joint_q=pairwise"], ("agents", "pairwise")),
}


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_layer_norm_reaches_every_agent_mlp_and_only_changes_the_function(algo):
    overrides, key = ALGOS[algo]
    built = {}
    for layer_norm in (False, True):
        cfg = load_config([*TINY, *overrides, f"algo.layer_norm={str(layer_norm).lower()}"])
        env = CooperativeCarryEnv(num_envs=cfg.env.num_envs, seed=0, **cfg.carry_kwargs())
        torch.manual_seed(0)
        alg = build_algorithm(cfg, env)
        mlps = [m for m in alg.policy.modules() if isinstance(m, AgentMLP)]
        assert mlps and all(m.layer_norm is layer_norm for m in mlps), (
            f"{algo}: algo.layer_norm={layer_norm} did not reach all {len(mlps)} AgentMLPs"
        )
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            values = alg.policy(env.reset())[key]
        built[layer_norm] = (alg.loss.state_dict(), values)
    (plain_state, plain), (normed_state, normed) = built[False], built[True]
    assert plain_state.keys() == normed_state.keys(), "layer_norm changed the parameters' names"
    for name, value in plain_state.items():  # the same seed: the same weights
        assert torch.equal(value, normed_state[name]), f"{name} differs"
    assert not torch.allclose(plain, normed), f"{algo}: the same values with and without it"
