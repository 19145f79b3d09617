"""Dynamic mode: a diverged MuJoCo instance is flagged, terminated and zero-rewarded on its own, and
a reset clears it. The divergence is forced by writing a non-finite or huge velocity into one
instance's ``MjData`` (MuJoCo's own bad-qvel check then fires inside ``mj_step``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv

KEYS = CarryKeys()
B, BAD = 3, 1
OTHERS = [0, 2]


def noop(env):
    return torch.zeros(env.batch_size[0], env.n_agents, dtype=torch.int64)


def step(env, td, actions):
    td.set(KEYS.action, actions)
    tr = env.step(td)
    return tr, step_mdp(tr)


@pytest.fixture(
    params=[(np.nan, 1), (1e12, 1), (np.nan, 2), (1e12, 2)],
    ids=["nan-qvel-1thread", "huge-qvel-1thread", "nan-qvel-2threads", "huge-qvel-2threads"],
)
def diverged(request):
    """An env whose instance ``BAD`` diverged on the last step: ``(env, transition, next_root,
    joints_before)``; its physics stepped on one thread or on a pool of two."""
    bad_qvel, threads = request.param
    env = CooperativeCarryEnv(
        num_envs=B,
        seed=0,
        dynamics="dynamic",
        robot="planar3",
        target="random",
        physics_threads=threads,
    )
    _, td = step(env, env.reset(), noop(env))
    env.physics.datas[BAD].qvel[:] = bad_qvel
    q_before = env.joints
    actions = torch.tensor([[1, 0]]).expand(B, 2).clone()  # agent 0 drives its first joint
    tr, td = step(env, td, actions)
    return env, tr, td, q_before


def test_failure_is_flagged_for_that_instance_only(diverged):
    _, tr, _, _ = diverged
    nxt = tr["next"]
    expected = torch.tensor([False, True, False])
    assert torch.equal(nxt[KEYS.physics_failure].squeeze(-1), expected), (
        "physics_failure flags wrong"
    )
    # A divergence cuts the episode (truncation): it is not a terminal state of the task.
    assert torch.equal(nxt[KEYS.truncated].squeeze(-1), expected), (
        "a failure must truncate (only) it"
    )
    assert not nxt[KEYS.terminated].any(), "a failure must not look like a terminal state"
    assert torch.equal(nxt[KEYS.done].squeeze(-1), expected)
    assert torch.equal(
        nxt[KEYS.group, KEYS.truncated][:, :, 0], expected.unsqueeze(-1).expand(B, 2)
    )
    assert not nxt[KEYS.success][BAD].any(), "a diverged instance cannot succeed"


def test_failed_instance_keeps_its_last_valid_state_and_reward(diverged):
    _, tr, _, _ = diverged
    reward = tr["next", KEYS.reward]
    assert torch.isfinite(reward).all(), f"rewards not finite: {reward.squeeze(-1)}"
    # The failed instance stays where it was: same observation, and the reward of that state, so
    # diverging earns nothing over standing still (every RS-1/RS-2 reward is <= 0).
    assert torch.equal(tr["next", KEYS.observation][BAD], tr[KEYS.observation][BAD])
    assert (reward[BAD] < 0).all(), f"the failed instance's reward is {reward[BAD].squeeze(-1)}"
    assert (reward[OTHERS] != 0).all(), "healthy instances lost their rewards"
    assert torch.isfinite(tr["next", KEYS.system_reward]).all()


def test_failed_instance_observation_is_finite(diverged):
    _, tr, _, _ = diverged
    for key in (KEYS.observation, KEYS.state):
        assert torch.isfinite(tr["next", key]).all(), f"{key} of the failed step is not finite"


def test_other_instances_carry_on(diverged):
    env, _, td, q_before = diverged
    moved = (env.joints[OTHERS, 0, 0] - q_before[OTHERS, 0, 0]).abs()
    assert (moved > 1e-3).all(), f"healthy instances did not follow the action (moved {moved})"
    tr, _ = step(env, td, noop(env))
    nxt = tr["next"]
    assert not nxt[KEYS.physics_failure][OTHERS].any(), "a healthy instance was flagged later on"
    assert nxt[KEYS.physics_failure][BAD].all(), "the failed instance must stay flagged until reset"
    assert torch.isfinite(nxt[KEYS.reward]).all()


def test_reset_clears_the_failure(diverged):
    env, _, td, _ = diverged
    mask = torch.zeros(B, 1, dtype=torch.bool)
    mask[BAD] = True
    td.set(KEYS.reset, mask)
    out = env.reset(td)
    assert not out[KEYS.physics_failure].any(), "physics_failure still set after the reset"
    assert np.isfinite(env.physics.datas[BAD].qvel).all(), "the reset left a non-finite velocity"
    tr, _ = step(env, out, noop(env))
    assert not tr["next", KEYS.physics_failure].any(), "the reset instance fails again"
    assert not tr["next", KEYS.done].any(), "no instance should be done one step after the reset"
    assert (tr["next", KEYS.reward][BAD] != 0).all(), "the reset instance gets no reward"


def test_step_and_maybe_reset_resets_the_failed_env():
    env = CooperativeCarryEnv(num_envs=2, seed=0, dynamics="dynamic", robot="planar3")
    _, td = step(env, env.reset(), noop(env))
    env.physics.datas[0].qvel[:] = np.nan
    tr, root = env.step_and_maybe_reset(td.set(KEYS.action, noop(env)))
    assert tr["next", KEYS.physics_failure].squeeze(-1).tolist() == [True, False], (
        "failure not seen"
    )
    assert not root[KEYS.physics_failure].any(), "step_and_maybe_reset did not reset the failed env"
    assert not root[KEYS.done].any()
