"""make_optimizer: the trainer's Adam steps the parameters as torch's default Adam does, up to
float rounding, and the same on every run."""

from __future__ import annotations

import pytest
import torch

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.trainers.algorithms import build_algorithm, make_optimizer
from marl_manip.trainers.config import load_config

STEPS = 3
# Adam's update is lr * m / (sqrt(v) + eps): computed in another order, it differs in the last
# bits of float32; after STEPS steps at lr 1e-3 a parameter may differ by a few float32 ulps.
ATOL = 1e-6


def _trained(cfg, env, batch, make) -> list[torch.Tensor]:
    """The loss's parameters after STEPS updates of ``make(loss, cfg)`` on ``batch``."""
    torch.manual_seed(0)
    alg = build_algorithm(cfg, env)
    optimizer = make(alg.loss, cfg)
    assert optimizer.defaults["lr"] == cfg.algo.lr
    assert optimizer.defaults["eps"] == cfg.algo.adam_eps
    for _ in range(STEPS):
        optimizer.zero_grad()
        alg.loss(batch.clone())["loss"].backward()
        optimizer.step()
    return [p.detach().clone() for p in alg.loss.parameters()]


@pytest.mark.parametrize("algo,eps", [("da_rl", 1e-8), ("gt_rl", 1e-8), ("da_rl", 1e-3)])
def test_trainer_adam_is_the_default_adam_up_to_rounding_and_repeats_bit_for_bit(algo, eps):
    cfg = load_config(
        [f"algo={algo}", "env=sawyer4_kinematic", "algo.hidden=[32,32]", f"algo.adam_eps={eps}"]
    )
    env = CooperativeCarryEnv(num_envs=16, seed=0, **cfg.carry_kwargs())
    batch = env.rollout(1, build_algorithm(cfg, env).policy, break_when_any_done=False)[:, 0]
    env.close()
    default = _trained(
        cfg,
        env,
        batch,
        lambda loss, c: torch.optim.Adam(loss.parameters(), lr=c.algo.lr, eps=c.algo.adam_eps),
    )
    ours = _trained(cfg, env, batch, make_optimizer)
    again = _trained(cfg, env, batch, make_optimizer)
    assert len(ours) == len(default) > 0
    for i, (a, b) in enumerate(zip(ours, default, strict=True)):
        gap = float((a - b).abs().max())
        assert gap <= ATOL, f"parameter {i} is {gap:.2e} from the default Adam's (>{ATOL})"
    assert all(torch.equal(a, b) for a, b in zip(ours, again, strict=True)), (
        "two runs of the trainer's Adam from the same start differ"
    )
