"""Specs and output layout of CooperativeCarryEnv (TorchRL's multi-agent convention, root done).

Shapes promised by the env's module docstring, with ``B = num_envs``, ``N = n_agents``, ``J``
joints: observation ``[B, N, state_dim + N]``, action ``Categorical(2J + 1)`` (single_joint) or
``Categorical(3^k)`` (factored), reward ``[B, N, 1]``, done flags ``[B, 1]`` at the root and
``[B, N, 1]`` in the group.
"""

from __future__ import annotations

import itertools

import pytest
import torch
from torchrl.data import Categorical
from torchrl.envs.utils import check_env_specs, step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv

KEYS = CarryKeys()
B = 3
JOINTS = {"sawyer": 7, "planar3": 3}
REWARD_ATOL = 1e-6  # float32 sum of N float32 rewards

VARIANTS = [
    dict(n_agents=n, robot=robot, dynamics=dyn)
    for n, robot, dyn in itertools.product((2, 3), ("sawyer", "planar3"), ("kinematic", "dynamic"))
] + [
    dict(target="random"),
    dict(reward="rs2"),
    dict(actions="factored"),
    dict(actions="factored", robot="planar3", action_joints=(0, 2)),
]


def variant_id(kw: dict) -> str:
    return "-".join(str(v).replace(" ", "") for v in kw.values())


def expected_sizes(kw: dict) -> tuple[int, int, int]:
    """``(N, state_dim, num_actions)`` from the config, computed from the documented formulas."""
    n = kw.get("n_agents", 2)
    j = JOINTS[kw.get("robot", "sawyer")]
    state_dim = n * (j + 3) + (3 * n if kw.get("target") == "random" else 0)
    k = len(kw.get("action_joints") or range(j))
    num_actions = 3**k if kw.get("actions") == "factored" else 2 * j + 1
    return n, state_dim, num_actions


@pytest.fixture(scope="module", params=VARIANTS, ids=variant_id)
def variant(request):
    env = CooperativeCarryEnv(num_envs=B, seed=0, **request.param)
    yield request.param, env
    env.close()


def test_check_env_specs(variant):
    _, env = variant
    check_env_specs(env, seed=0)


def test_observation_and_state_shapes(variant):
    kw, env = variant
    n, state_dim, _ = expected_sizes(kw)
    td = env.rand_step(env.reset())
    for where, root in (("reset", td), ("next", td["next"])):
        obs = root[KEYS.observation]
        assert obs.shape == (B, n, state_dim + n), f"{where} observation shape {tuple(obs.shape)}"
        assert obs.dtype == torch.float32
        assert root[KEYS.state].shape == (B, state_dim), f"{where} state shape"
        assert root[KEYS.success].shape == (B, 1) and root[KEYS.success].dtype == torch.bool
        assert root[KEYS.physics_failure].shape == (B, 1)
        assert root[KEYS.physics_failure].dtype == torch.bool
        assert root[KEYS.system_reward].shape == (B, 1), f"{where} system_reward shape"


def test_action_spec_is_categorical(variant):
    kw, env = variant
    n, _, num_actions = expected_sizes(kw)
    spec = env.full_action_spec[KEYS.action]
    assert isinstance(spec, Categorical), f"action spec is {type(spec).__name__}, not Categorical"
    assert spec.shape == (B, n), f"action spec shape {tuple(spec.shape)}"
    assert spec.space.n == num_actions, f"expected {num_actions} actions, spec has {spec.space.n}"
    assert env.num_actions == num_actions
    assert spec.dtype == torch.int64


def test_reward_and_done_shapes(variant):
    kw, env = variant
    n, _, _ = expected_sizes(kw)
    nxt = env.rand_step(env.reset())["next"]
    reward = nxt[KEYS.reward]
    assert reward.shape == (B, n, 1) and reward.dtype == torch.float32, (
        f"reward {tuple(reward.shape)}"
    )
    for key in (KEYS.done, KEYS.terminated, KEYS.truncated):
        assert nxt[key].shape == (B, 1), f"root {key} shape {tuple(nxt[key].shape)}"
        group = nxt[KEYS.group, key]
        assert group.shape == (B, n, 1), f"group {key} shape {tuple(group.shape)}"
        assert torch.equal(group, nxt[key].unsqueeze(1).expand(B, n, 1)), (
            f"group {key} != root {key}"
        )
    assert set(env.done_keys) >= {KEYS.done, (KEYS.group, KEYS.done)}, f"done_keys {env.done_keys}"
    assert env.reward_keys == [KEYS.reward], f"reward_keys {env.reward_keys}"


def test_system_reward_is_sum_of_agent_rewards(variant):
    _, env = variant
    td = env.reset()
    for _ in range(3):
        td = env.rand_step(td)
        nxt = td["next"]
        torch.testing.assert_close(
            nxt[KEYS.system_reward],
            nxt[KEYS.reward].sum(1),
            atol=REWARD_ATOL,
            rtol=0,
            msg="system_reward must equal sum_k r^k",
        )
        td = step_mdp(td)


def test_reset_output_has_zero_system_reward_and_no_done():
    env = CooperativeCarryEnv(num_envs=B, seed=0)
    td = env.reset()
    assert torch.equal(td[KEYS.system_reward], torch.zeros(B, 1)), "reset system_reward must be 0"
    for key in (KEYS.done, KEYS.terminated, KEYS.truncated, KEYS.success, KEYS.physics_failure):
        assert not td[key].any(), f"{key} set right after reset"


def test_observation_is_state_plus_agent_one_hot():
    env = CooperativeCarryEnv(num_envs=B, seed=0, n_agents=3, robot="planar3", target="random")
    nxt = env.rand_step(env.reset())["next"]
    n, j = 3, 3
    obs, state = nxt[KEYS.observation], nxt[KEYS.state]
    for k in range(n):
        assert torch.equal(obs[:, k, : state.shape[-1]], state), f"agent {k} does not see the state"
        assert torch.equal(obs[:, k, state.shape[-1] :], torch.eye(n)[k].expand(B, n)), (
            f"agent {k} one-hot"
        )
    # s = (q^1..q^N, p^1..p^N, targets)
    torch.testing.assert_close(state[:, : n * j], env.joints.flatten(1).float())
    torch.testing.assert_close(
        state[:, n * j : n * j + 3 * n], env.end_effectors.flatten(1).float()
    )
    torch.testing.assert_close(state[:, n * j + 3 * n :], env.targets.flatten(1).float())


def test_group_flags_are_independent_tensors():
    env = CooperativeCarryEnv(num_envs=B, seed=0)
    nxt = env.rand_step(env.reset())["next"]
    for key in (KEYS.done, KEYS.terminated, KEYS.truncated):
        group = nxt[KEYS.group, key]
        assert group.is_contiguous(), f"('agents', {key!r}) is a non-contiguous (expanded) view"
        group[0, 0, 0] = True  # a per-agent mask edit, as a multi-agent loss or transform might do
        assert not nxt[key][0].item(), (
            f"writing ('agents', {key!r}) of agent 0 changed the root {key!r}"
        )
        assert not group[0, 1, 0].item(), f"writing agent 0's {key!r} changed agent 1's"
