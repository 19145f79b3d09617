"""Both losses and policies run on an env from another library: VMAS through TorchRL's VmasEnv.

VMAS puts done/terminated at the root only (``[*B, 1]``); the losses expand them to the group.
Needs ``vmas==1.5.2`` (dev extra).
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.libs.vmas import VmasEnv

from ._policies import check_one_update, da_rl, gt_rl

NUM_ENVS, STEPS, N_AGENTS = 8, 4, 2


@pytest.mark.parametrize("method", [da_rl, gt_rl], ids=["DA-RL", "GT-RL"])
def test_one_update_on_a_vmas_navigation_rollout(method):
    torch.manual_seed(0)
    env = VmasEnv(
        "navigation",
        num_envs=NUM_ENVS,
        continuous_actions=False,
        max_steps=50,
        n_agents=N_AGENTS,
        seed=0,
    )
    assert "done" in env.done_keys and ("agents", "done") not in env.done_keys
    n_actions = env.full_action_spec_unbatched["agents", "action"].space.n
    check_one_update(env, method, N_AGENTS, n_actions, STEPS, "VMAS")
