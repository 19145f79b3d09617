"""Seeding of CooperativeCarryEnv: same seed, same rollout (bitwise, on CPU); other seed, other
rollout.

The actions come from a separately seeded generator so that only the env's own randomness (initial
joints, random targets, joint noise) is under test; TorchRL's ``rand_action`` draws from torch's
global RNG, which the env does not own.
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv

KEYS = CarryKeys()
B, T = 3, 12
COMPARED = (
    KEYS.observation,
    KEYS.state,
    ("next", KEYS.observation),
    ("next", KEYS.reward),
    ("next", KEYS.done),
    ("next", KEYS.success),
)


def rollout(env: CooperativeCarryEnv, action_seed: int = 0):
    gen = torch.Generator().manual_seed(action_seed)
    td = env.reset()
    steps = []
    for _ in range(T):
        td.set(KEYS.action, torch.randint(env.num_actions, (B, env.n_agents), generator=gen))
        tr = env.step(td)
        steps.append(tr.select(*COMPARED).clone())
        td = step_mdp(tr)
    return torch.stack(steps, 1)


VARIANTS = [
    dict(),
    dict(target="random"),
    dict(target="random", step_backend="torch"),
    dict(dynamics="dynamic", robot="planar3"),
]
IDS = ["default", "random-target", "random-target-torch-step", "dynamic"]


@pytest.mark.parametrize("kw", VARIANTS, ids=IDS)
def test_same_seed_same_rollout(kw):
    a = rollout(CooperativeCarryEnv(num_envs=B, seed=7, **kw))
    b = rollout(CooperativeCarryEnv(num_envs=B, seed=7, **kw))
    for key in COMPARED:
        assert torch.equal(a[key], b[key]), f"{key} differs between two envs seeded 7"


@pytest.mark.parametrize("kw", VARIANTS, ids=IDS)
def test_different_seed_different_rollout(kw):
    a = rollout(CooperativeCarryEnv(num_envs=B, seed=7, **kw))
    b = rollout(CooperativeCarryEnv(num_envs=B, seed=8, **kw))
    for key in (KEYS.observation, ("next", KEYS.reward)):
        assert not torch.equal(a[key], b[key]), f"{key} identical for seeds 7 and 8"


@pytest.mark.parametrize(
    "target",
    [
        "fixed",
        "random",
    ],
)
def test_set_seed_reproduces_constructor_seed(target):
    env = CooperativeCarryEnv(num_envs=B, seed=0, target=target)
    rollout(env)  # consume some randomness
    env.set_seed(7)
    a = rollout(env)
    b = rollout(CooperativeCarryEnv(num_envs=B, seed=7, target=target))
    for key in COMPARED:
        assert torch.equal(a[key], b[key]), (
            f"{key}: env.set_seed(7) differs from seed=7 at construction"
        )


def test_consecutive_episodes_differ():
    env = CooperativeCarryEnv(num_envs=B, seed=0, target="random")
    a, b = rollout(env), rollout(env)
    assert not torch.equal(a[KEYS.observation], b[KEYS.observation]), "the env replays one episode"


def test_envs_in_a_batch_differ():
    ro = rollout(CooperativeCarryEnv(num_envs=B, seed=0, target="random"))
    obs = ro[KEYS.observation][:, 0]  # [B, N, obs_dim] at the first step
    assert not torch.equal(obs[0], obs[1]), "two instances of one batch got the same episode"


def test_dynamic_rollout_does_not_depend_on_the_thread_count():
    # Eight instances over 1, 2 or 3 threads (more than this machine's cores is allowed): each
    # instance is stepped on whichever thread is free, and its numbers must not show it. Horizon 5
    # puts a partial reset (with its threaded settle) inside the rollout.
    rollouts = []
    for threads in (1, 2, 3):
        env = CooperativeCarryEnv(
            num_envs=8,
            seed=4,
            dynamics="dynamic",
            robot="planar3",
            horizon=5,
            physics_threads=threads,
        )
        assert env.physics.threads == threads
        gen = torch.Generator().manual_seed(0)
        td, steps = env.reset(), []
        for _ in range(8):
            td.set(KEYS.action, torch.randint(env.num_actions, (8, env.n_agents), generator=gen))
            tr, td = env.step_and_maybe_reset(td)
            steps.append(tr.select(*COMPARED, KEYS.state).clone())
        rollouts.append(torch.stack(steps, 1))
        env.close()
    assert rollouts[0]["next", KEYS.done].any(), "no episode ended: the reset path went untested"
    for threads, other in zip((2, 3), rollouts[1:], strict=True):
        assert (other == rollouts[0]).all(), f"{threads} threads changed the rollout"
