"""make_collector("ray") on a local 2-CPU Ray cluster (started and stopped here): one end-to-end
run, and actors that no node has room for."""

from __future__ import annotations

import contextlib
import signal

import pytest
import ray

from marl_manip.collectors import RayActorStartError, make_collector

from .collector_helpers import KEYS, NUM_ENVS, ParamPolicy, actions_of, check_batch_layout, make_env


@pytest.mark.xdist_group("ray")
def test_ray_collector_batches_weights_and_shutdown():
    assert not ray.is_initialized(), "another test left Ray running"
    env = make_env()
    pol = ParamPolicy(env, action=1)
    obs_dim = env.observation_spec[KEYS.observation].shape[-1]
    env.close()
    collector = make_collector(
        "ray", make_env, pol.policy, frames_per_batch=16, num_workers=2, seed=0
    )
    seen, batches = [], []
    try:
        assert ray.is_initialized(), "make_collector('ray') should start a local Ray runtime"
        for i, batch in enumerate(collector):
            batches.append(batch.clone())
            seen.append(actions_of(batch))
            if i == 0:
                pol.set_action(4)  # not pushed yet
            elif i == 1:
                collector.update_policy_weights_()
            else:
                break
    finally:
        collector.shutdown()
    assert not ray.is_initialized(), "shutdown() should stop the Ray runtime the collector started"
    for batch in batches:
        check_batch_layout(batch, 16, (2, NUM_ENVS), env.n_agents, obs_dim)
    assert seen[:2] == [{1}, {1}], f"before update_policy_weights_ the actors should act 1: {seen}"
    assert seen[2] == {4}, f"after update_policy_weights_ the actors should act 4, got {seen[2]}"
    first = batches[0][KEYS.observation][:, :, 0]  # [W, B, N, obs] at t=0
    assert not (first[0] == first[1]).all(), "both Ray workers started from the same seed"


@contextlib.contextmanager
def _fails_after(seconds: float):
    """Raise ``TimeoutError`` in this (main) thread if the block is still running after
    ``seconds``: a collector that waits forever fails the test instead of hanging it."""

    def expire(signum, frame):
        raise TimeoutError(f"still waiting after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.slow
@pytest.mark.xdist_group("ray")
def test_ray_actors_no_node_has_room_for_are_refused_after_the_start_timeout():
    """Actors asking for a resource no live node has (as after the loss of the only node that had
    it) would wait forever, and so would the collector: make_collector gives up on them after
    ``ray_start_timeout_s`` with one line, and leaves no actor or Ray runtime behind."""
    assert not ray.is_initialized(), "another test left Ray running"
    env = make_env()
    pol = ParamPolicy(env)
    env.close()
    with _fails_after(120), pytest.raises(RayActorStartError) as refused:
        make_collector(
            "ray",
            make_env,
            pol.policy,
            frames_per_batch=16,
            num_workers=2,
            ray_remote_config={"num_cpus": 1, "resources": {"lost_node": 1}},
            ray_start_timeout_s=3,
        )
    message = str(refused.value)
    assert "\n" not in message, message
    assert message.startswith("2 of 2 Ray collector actors"), message
    assert "had not started after ray_start_timeout_s=3 s" in message, message
    assert "'CPU': 2.0" in message, f"the message should say what the cluster has: {message}"
    assert not ray.is_initialized(), "the refused collector should stop the Ray it started"
