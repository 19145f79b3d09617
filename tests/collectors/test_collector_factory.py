"""make_collector: the "sync" and "multiprocess" kinds on the real carry env (Ray:
test_ray_collector)."""

from __future__ import annotations

import functools

import pytest
import torch

from marl_manip.collectors import COLLECTOR_KINDS, make_collector, worker_seeds
from marl_manip.envs import CooperativeCarryEnv

from .collector_helpers import KEYS, NUM_ENVS, ParamPolicy, actions_of, check_batch_layout, make_env


@pytest.fixture(scope="module")
def env():
    env = make_env()
    yield env
    env.close()


def _first_batches(collector, n):
    out = []
    for batch in collector:
        out.append(batch.clone())
        if len(out) == n:
            break
    return out


def test_sync_batches_follow_the_carry_layout(env):
    pol = ParamPolicy(env)
    collector = make_collector("sync", make_env, pol.policy, frames_per_batch=16, seed=0)
    try:
        batches = _first_batches(collector, 2)
    finally:
        collector.shutdown()
    obs_dim = env.observation_spec[KEYS.observation].shape[-1]
    for batch in batches:
        check_batch_layout(batch, 16, (NUM_ENVS,), env.n_agents, obs_dim)
    assert not torch.equal(batches[0][KEYS.observation], batches[1][KEYS.observation]), (
        "the second batch repeats the first one's observations: the env did not advance"
    )


def test_sync_weight_update_reaches_next_batch(env):
    pol = ParamPolicy(env, action=1)
    collector = make_collector("sync", make_env, pol.policy, frames_per_batch=16, seed=0)
    seen = []
    try:
        for i, batch in enumerate(collector):
            seen.append(actions_of(batch))
            if i == 0:
                pol.set_action(4)
            elif i == 1:
                pol.set_eps(1.0)  # the exploration buffer travels with the weights
            else:
                break
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    assert seen[0] == {1}, f"first batch should be collected with action 1, got {seen[0]}"
    assert seen[1] == {4}, f"after the update the batch should use action 4, got {seen[1]}"
    assert len(seen[2]) > 1, f"with eps=1 the actions should be random, got only {seen[2]}"


def test_sync_same_seed_same_first_batch(env):
    def first_batch(seed):
        torch.manual_seed(123)  # exploration noise comes from the driver's RNG
        pol = ParamPolicy(env, eps=0.5)
        torch.manual_seed(123)
        collector = make_collector("sync", make_env, pol.policy, frames_per_batch=16, seed=seed)
        try:
            return _first_batches(collector, 1)[0]
        finally:
            collector.shutdown()

    a, b, c = first_batch(5), first_batch(5), first_batch(6)
    assert (a == b).all(), "two sync collectors with the same seed gave different first batches"
    assert not torch.equal(a[KEYS.observation], c[KEYS.observation]), (
        "seed=6 gave the same observations as seed=5: the seed did not reach the env"
    )


def test_init_random_frames_ignore_the_policy(env):
    pol = ParamPolicy(env, action=1)
    collector = make_collector(
        "sync", make_env, pol.policy, frames_per_batch=16, init_random_frames=16, total_frames=32
    )
    try:
        batches = _first_batches(collector, 2)
    finally:
        collector.shutdown()
    assert len(actions_of(batches[0])) > 1, "the random-frames batch followed the greedy policy"
    assert actions_of(batches[1]) == {1}, "after init_random_frames the policy should act"


def test_total_frames_ends_the_iteration(env):
    pol = ParamPolicy(env)
    collector = make_collector("sync", make_env, pol.policy, frames_per_batch=8, total_frames=24)
    try:
        numels = [batch.numel() for batch in collector]
    finally:
        collector.shutdown()
    assert numels == [8, 8, 8], f"total_frames=24 in batches of 8 gave {numels}"


def test_episodes_reset_inside_a_batch(env):
    short = functools.partial(
        CooperativeCarryEnv, num_envs=NUM_ENVS, robot="planar3", seed=0, horizon=3
    )
    pol = ParamPolicy(env)
    collector = make_collector("sync", short, pol.policy, frames_per_batch=NUM_ENVS * 7, seed=0)
    try:
        batch = _first_batches(collector, 1)[0]
    finally:
        collector.shutdown()
    done = batch.get(("next", KEYS.done))[..., 0]  # [B, T]
    assert done[:, 2].all() and done[:, 5].all() and done.sum() == 2 * NUM_ENVS, (
        f"horizon 3 should end every episode at steps 3 and 6, got done=\n{done}"
    )
    traj = batch.get(("collector", "traj_ids"))
    assert (traj[:, 3] != traj[:, 2]).all(), "a new episode kept the previous trajectory id"


def test_multiprocess_batches_weights_and_worker_seeds(env):
    pol = ParamPolicy(env, action=1)
    collector = make_collector(
        "multiprocess", make_env, pol.policy, frames_per_batch=32, num_workers=2, seed=0
    )
    seen, batches = [], []
    try:
        for i, batch in enumerate(collector):
            batches.append(batch.clone())
            seen.append(actions_of(batch))
            if i == 0:
                pol.set_action(4)  # not pushed yet: workers keep their private copy
            elif i == 1:
                collector.update_policy_weights_()
            elif i == 2:
                pol.set_eps(1.0)
                collector.update_policy_weights_()
            else:
                break
    finally:
        collector.shutdown()
    obs_dim = env.observation_spec[KEYS.observation].shape[-1]
    for batch in batches:
        check_batch_layout(batch, 32, (2, NUM_ENVS), env.n_agents, obs_dim)
    assert seen[0] == {1} and seen[1] == {1}, (
        f"before update_policy_weights_ the workers should still act 1, got {seen[:2]}"
    )
    assert seen[2] == {4}, f"after update_policy_weights_ the workers should act 4, got {seen[2]}"
    assert len(seen[3]) > 1, f"the eps=1 buffer did not reach the workers: actions {seen[3]}"
    first = batches[0][KEYS.observation][:, :, 0]  # [W, B, N, obs] at t=0
    assert not torch.equal(first[0], first[1]), "both workers started from the same seed"


def test_worker_seeds_chain_is_distinct_and_starts_at_seed():
    seeds = worker_seeds(11, 4)
    assert seeds[0] == 11 and len(set(seeds)) == 4, f"worker seeds {seeds}"
    assert worker_seeds(11, 4) == seeds, "the seed chain is not deterministic"


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"kind": "threads"}, ValueError, "kind must be one of"),
        ({"frames_per_batch": 0}, ValueError, "frames_per_batch must be >= 1"),
        ({"frames_per_batch": -8}, ValueError, "frames_per_batch must be >= 1"),
        ({"frames_per_batch": 8.0}, TypeError, "frames_per_batch must be an int"),
        ({"frames_per_batch": 6}, ValueError, "multiple of num_workers"),
        ({"num_workers": 0}, ValueError, "num_workers must be >= 1"),
        ({"total_frames": 12}, ValueError, "total_frames must be -1"),
        ({"total_frames": 0}, ValueError, "total_frames must be -1"),
        ({"init_random_frames": -1}, ValueError, "init_random_frames must be >= 0"),
        ({"seed": -3}, ValueError, "seed must be >= 0"),
        ({"ray_start_timeout_s": 0}, ValueError, "ray_start_timeout_s must be a finite number"),
        ({"ray_start_timeout_s": float("nan")}, ValueError, "ray_start_timeout_s must be a fin"),
        ({"create_env_fn": "carry"}, TypeError, "create_env_fn must be callable"),
        ({"policy": torch.nn.Linear(2, 2)}, TypeError, "TensorDictModuleBase"),
    ],
)
def test_bad_arguments_raise_clear_errors(env, kwargs, error, match):
    args = {
        "kind": "sync",
        "create_env_fn": make_env,
        "policy": ParamPolicy(env).policy,
        "frames_per_batch": 8,
    }
    args.update(kwargs)
    kind, fn, policy = args.pop("kind"), args.pop("create_env_fn"), args.pop("policy")
    with pytest.raises(error, match=match):
        make_collector(kind, fn, policy, **args)


def test_multiprocess_frames_must_cover_every_worker_env(env):
    with pytest.raises(ValueError, match=r"2 \* 4 = 8"):
        make_collector("multiprocess", make_env, ParamPolicy(env).policy, frames_per_batch=12)


def test_ray_refuses_more_actors_than_cpus(env):
    with pytest.raises(ValueError, match="need 3 CPUs"):
        make_collector("ray", make_env, ParamPolicy(env).policy, frames_per_batch=24, num_workers=3)


def test_collector_kinds_are_the_documented_ones():
    assert COLLECTOR_KINDS == ("sync", "multiprocess", "ray")


def test_multiprocess_same_seed_same_first_batch(env):
    """Worker env resets and worker exploration noise (eps=0.5) repeat under the same seed."""

    def first_batch():
        pol = ParamPolicy(env, eps=0.5)
        collector = make_collector(
            "multiprocess", make_env, pol.policy, frames_per_batch=16, num_workers=2, seed=3
        )
        try:
            return _first_batches(collector, 1)[0]
        finally:
            collector.shutdown()

    a, b = first_batch(), first_batch()
    assert len(actions_of(a)) > 1, "eps=0.5 should explore"
    for key in (KEYS.observation, KEYS.action, ("next", *KEYS.reward)):
        assert torch.equal(a.get(key), b.get(key)), f"{key} differs between two seed=3 runs"
