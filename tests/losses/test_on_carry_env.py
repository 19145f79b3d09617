"""Both losses and both acting policies run on the cooperative-carry env's TensorDicts."""

from __future__ import annotations

import pytest
import torch

from marl_manip.envs import CooperativeCarryEnv

from ._policies import check_one_update, da_rl, gt_rl

NUM_ENVS, STEPS = 4, 4


@pytest.mark.parametrize("method", [da_rl, gt_rl], ids=["DA-RL", "GT-RL"])
def test_one_update_on_a_carry_rollout(method):
    torch.manual_seed(0)
    env = CooperativeCarryEnv(num_envs=NUM_ENVS, seed=0)  # default task: 2 arms, 15 actions
    check_one_update(env, method, env.n_agents, env.num_actions, STEPS, "carry")
