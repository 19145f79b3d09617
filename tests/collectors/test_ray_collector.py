"""make_collector("ray"): one end-to-end run on a local 2-CPU Ray cluster (started and stopped
here)."""

from __future__ import annotations

import pytest
import ray

from marl_manip.collectors import make_collector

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
