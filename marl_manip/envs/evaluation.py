"""Success ratio of a policy: one episode per env instance, stepped in lockstep until all end."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import step_mdp

from marl_manip.envs.carry_env import KEYS, CooperativeCarryEnv

__all__ = ["episode_outcomes", "success_ratio"]


@torch.no_grad()
def episode_outcomes(
    env: CooperativeCarryEnv, policy: Callable[[TensorDictBase], TensorDictBase] | None = None
) -> dict[str, torch.Tensor]:
    """Run one episode in each of the env's ``B`` instances (``policy=None``: uniform random
    actions).

    Returns:
        ``success [B]`` bool, ``length [B]`` int64, ``system_return [B]`` float32 (undiscounted sum
        of the system reward), each measured up to the instance's first ``done``.
    """
    b = env.batch_size[0]
    td = env.reset()
    finished = torch.zeros(b, dtype=torch.bool)
    success = torch.zeros(b, dtype=torch.bool)
    length = torch.zeros(b, dtype=torch.int64)
    ret = torch.zeros(b)
    for _ in range(env.config.horizon):
        td = policy(td) if policy is not None else env.rand_action(td)
        td = env.step(td)
        nxt = td["next"]
        live = ~finished
        ret += torch.where(live, nxt[KEYS.system_reward].squeeze(-1).cpu(), 0.0)
        length += live.long()
        success |= live & nxt[KEYS.success].squeeze(-1).cpu()
        finished |= nxt[KEYS.done].squeeze(-1).cpu()
        if finished.all():
            break
        td = step_mdp(td)
    return {"success": success, "length": length, "system_return": ret}


def success_ratio(
    env: CooperativeCarryEnv,
    policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
    num_episodes: int | None = None,
) -> float:
    """Fraction of successful episodes over ``num_episodes`` (default: one per env instance,
    rounded up to a whole number of batches)."""
    b = env.batch_size[0]
    rounds = 1 if num_episodes is None else math.ceil(num_episodes / b)
    wins = [episode_outcomes(env, policy)["success"] for _ in range(rounds)]
    outcome = torch.cat(wins)[: num_episodes or b]
    return float(outcome.float().mean())
