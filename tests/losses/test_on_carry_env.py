"""Both losses and both acting policies run on the cooperative-carry env's TensorDicts."""

from __future__ import annotations

import pytest
import torch
from _policies import da_rl, gt_rl

from marl_manip.envs import CooperativeCarryEnv

NUM_ENVS, STEPS = 4, 4


@pytest.mark.parametrize("method", [da_rl, gt_rl], ids=["DA-RL", "GT-RL"])
def test_one_update_on_a_carry_rollout(method):
    torch.manual_seed(0)
    env = CooperativeCarryEnv(num_envs=NUM_ENVS, seed=0)  # default task: 2 arms, 15 actions
    n_agents, n_actions = env.n_agents, env.num_actions
    obs_dim = env.observation_spec["agents", "observation"].shape[-1]
    policy, loss = method(env, n_agents, n_actions, obs_dim)
    data = env.rollout(STEPS, policy, break_when_any_done=False).reshape(-1)
    out = loss(data)
    out["loss"].backward()
    grads = [p.grad for p in loss.parameters() if p.grad is not None]
    assert torch.isfinite(out["loss"]), "loss is not finite on carry data"
    assert grads and all(torch.isfinite(g).all() for g in grads), "gradients not finite"
    assert any(g.abs().sum() > 0 for g in grads), "no gradient reached the Q network"
    assert out["agents", "loss"].shape == (n_agents,), "per-agent loss terms missing"
    assert data["td_error"].shape == (NUM_ENVS * STEPS,), "priority must be [*B]"
