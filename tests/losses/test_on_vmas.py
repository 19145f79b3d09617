"""Both losses and policies run on an env from another library: VMAS through TorchRL's VmasEnv.

VMAS puts done/terminated at the root only (``[*B, 1]``); the losses expand them to the group.
Needs ``vmas==1.5.2`` (dev extra).
"""

from __future__ import annotations

import pytest
import torch
from _policies import da_rl, gt_rl
from torchrl.envs.libs.vmas import VmasEnv

NUM_ENVS, STEPS, N_AGENTS = 8, 4, 2


@pytest.mark.parametrize("method", [da_rl, gt_rl], ids=["DA-RL", "GT-RL"])
def test_one_update_on_a_vmas_navigation_rollout(method):
    torch.manual_seed(0)
    env = VmasEnv(
        "navigation", num_envs=NUM_ENVS, continuous_actions=False, max_steps=50,
        n_agents=N_AGENTS, seed=0,
    )
    assert "done" in env.done_keys and ("agents", "done") not in env.done_keys
    n_actions = env.full_action_spec_unbatched["agents", "action"].space.n
    obs_dim = env.observation_spec["agents", "observation"].shape[-1]
    policy, loss = method(env, N_AGENTS, n_actions, obs_dim)
    data = env.rollout(STEPS, policy, break_when_any_done=False).reshape(-1)
    out = loss(data)
    out["loss"].backward()
    grads = [p.grad for p in loss.parameters() if p.grad is not None]
    assert torch.isfinite(out["loss"]), "loss is not finite on VMAS data"
    assert grads and all(torch.isfinite(g).all() for g in grads), "gradients not finite"
    assert out["agents", "loss"].shape == (N_AGENTS,), "per-agent loss terms missing"
    assert data["td_error"].shape == (NUM_ENVS * STEPS,), "priority must be [*B]"
