"""make_optimizer: the trainer's Adam steps the parameters exactly as torch's default Adam."""

from __future__ import annotations

import pytest
import torch

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.trainers.algorithms import build_algorithm, make_optimizer
from marl_manip.trainers.config import load_config


@pytest.mark.parametrize("algo", ["da_rl", "gt_rl"])
def test_trainer_adam_matches_the_default_adam_bit_for_bit(algo):
    cfg = load_config([f"algo={algo}", "env=sawyer4_kinematic", "algo.hidden=[32,32]"])
    env = CooperativeCarryEnv(num_envs=16, seed=0, **cfg.carry_kwargs())
    batch = env.rollout(1, build_algorithm(cfg, env).policy, break_when_any_done=False)[:, 0]
    env.close()
    params = []
    for make in (make_optimizer, lambda loss, c: torch.optim.Adam(loss.parameters(), lr=c.algo.lr)):
        torch.manual_seed(0)
        alg = build_algorithm(cfg, env)
        optimizer = make(alg.loss, cfg)
        assert optimizer.defaults["lr"] == cfg.algo.lr
        for _ in range(3):
            optimizer.zero_grad()
            alg.loss(batch.clone())["loss"].backward()
            optimizer.step()
        params.append([p.detach().clone() for p in alg.loss.parameters()])
    assert len(params[0]) == len(params[1]) > 0
    assert all(torch.equal(a, b) for a, b in zip(*params, strict=True))
