"""Bad inputs to CooperativeCarryEnv raise a ValueError whose message names the offending value."""

from __future__ import annotations

import re

import pytest
import torch
from tensordict import TensorDict

from marl_manip.envs import CarryConfig, CarryKeys, CooperativeCarryEnv

KEYS = CarryKeys()
B, N, A = 2, 2, 15  # default env: 2 Sawyers, single_joint actions (2 * 7 + 1)


@pytest.fixture(scope="module")
def env():
    return CooperativeCarryEnv(num_envs=B, seed=0)


def step_with(env, actions):
    """Step with ``actions`` under ``("agents", "action")`` in a TensorDict batched as ``[B]`` only,
    so that any action shape reaches the env (an ``[B, N]``-batched group would reject some
    itself)."""
    env.reset()
    return env.step(TensorDict({KEYS.action: actions}, batch_size=[B]))


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (-1, r"action -1 of env 0, agent 1 is out of range.*\[0, 15\)"),
        (A, r"action 15 of env 0, agent 1 is out of range.*\[0, 15\)"),
    ],
    ids=["negative", "n_actions"],
)
def test_action_out_of_range(env, value, match):
    actions = torch.zeros(B, N, dtype=torch.int64)
    actions[0, 1] = value
    with pytest.raises(ValueError, match=match):
        step_with(env, actions)


@pytest.mark.parametrize("backend", ["torch", "fused"])
def test_action_out_of_range_with_either_step_backend(backend):
    env = CooperativeCarryEnv(num_envs=B, seed=0, step_backend=backend)
    actions = torch.zeros(B, N, dtype=torch.int64)
    actions[1, 0] = -3
    with pytest.raises(ValueError, match=r"action -3 of env 1, agent 0 is out of range"):
        step_with(env, actions)


@pytest.mark.parametrize(
    "kw",
    [{}, {"step_backend": "torch"}, {"dynamics": "dynamic", "robot": "planar3"}],
    ids=str,
)
def test_rejected_action_leaves_the_episode_unchanged(kw):
    env = CooperativeCarryEnv(num_envs=B, seed=0, **kw)
    env.reset()
    before = env.get_episode_state()
    actions = torch.zeros(B, N, dtype=torch.int64)
    actions[1, 0] = env.num_actions
    with pytest.raises(ValueError, match=r"action \d+ of env 1, agent 0 is out of range"):
        env.step(TensorDict({KEYS.action: actions}, batch_size=[B]))
    after = env.get_episode_state()
    for name, value in before.items():
        assert torch.equal(after[name], value), f"a rejected step changed the episode's {name}"


def test_float_action_dtype(env):
    with pytest.raises(ValueError, match=r"integer.*torch\.float32"):
        step_with(env, torch.zeros(B, N))


def test_bool_action_dtype(env):
    with pytest.raises(ValueError, match=r"integer.*torch\.bool"):
        step_with(env, torch.zeros(B, N, dtype=torch.bool))


@pytest.mark.parametrize(
    "shape", [(B,), (B, N, 1), (B, N + 1)], ids=["no-agent-dim", "trailing-one", "extra-agent"]
)
def test_wrong_action_shape(env, shape):
    with pytest.raises(ValueError, match=re.escape(f"got {shape}")):
        step_with(env, torch.zeros(shape, dtype=torch.int64))


def test_one_hot_action_is_rejected_by_shape(env):
    one_hot = torch.zeros(B, N, A, dtype=torch.int64)
    one_hot[..., 0] = 1
    with pytest.raises(ValueError, match=re.escape(f"got {(B, N, A)}")):
        step_with(env, one_hot)


def test_missing_action_names_the_key(env):
    with pytest.raises((KeyError, ValueError), match="action"):
        env.step(env.reset())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(robot="ur5"), r"unknown robot 'ur5'"),
        (dict(dynamics="soft"), r"unknown dynamics 'soft'"),
        (dict(reward="rs3"), r"unknown reward 'rs3'"),
        (dict(target="moving"), r"unknown target 'moving'"),
        (dict(actions="continuous"), r"unknown actions 'continuous'"),
        (dict(n_agents=1), r"n_agents must be an int >= 2, got 1"),
        (dict(n_agents=2.0), r"n_agents must be an int >= 2, got 2\.0"),
        (dict(noise_std=-0.1), r"noise_std must be a finite number >= 0, got -0\.1"),
        (dict(noise_std=float("nan")), r"noise_std .* got nan"),
        (dict(init_noise=-1.0), r"init_noise .* got -1\.0"),
        (dict(delta=0.0), r"delta must be a finite number > 0, got 0\.0"),
        (dict(dt=-0.04), r"dt .* got -0\.04"),
        (dict(kappa=0.0), r"kappa .* got 0\.0"),
        (dict(pos_tol=float("inf")), r"pos_tol .* got inf"),
        (dict(ang_tol=-0.1), r"ang_tol .* got -0\.1"),
        (dict(horizon=0), r"horizon must be an int >= 1, got 0"),
        (dict(horizon=10.5), r"horizon .* got 10\.5"),
        (dict(substeps=0), r"substeps .* got 0"),
        (dict(physics_threads=0), r"physics_threads must be an int >= 1, got 0"),
        (dict(physics_threads=True), r"physics_threads .* got True"),
        (dict(kappas=(0.1, 0.1, 0.1)), r"kappas needs 2 values.*\(0\.1, 0\.1, 0\.1\)"),
        (dict(kappas=(0.1, -0.1)), r"kappa must be > 0.*-0\.1"),
        (dict(action_joints=(0,)), r"action_joints only applies to actions='factored'"),
        (dict(actions="factored", action_joints=(0, 7)), r"\[0, 7\).*\[0, 7\]"),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_bad_config_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CooperativeCarryEnv(num_envs=1, **kwargs)


def test_carry_config_validates_on_its_own():
    with pytest.raises(ValueError, match=r"unknown robot 'ur5'"):
        CarryConfig(robot="ur5")


def test_unknown_constructor_keyword_lists_valid_ones():
    with pytest.raises(
        ValueError, match=r"unknown CooperativeCarryEnv argument\(s\) \['n_robots'\].*n_agents"
    ):
        CooperativeCarryEnv(num_envs=1, n_robots=2)


@pytest.mark.parametrize("num_envs", [0, -3, 2.0], ids=["zero", "negative", "float"])
def test_bad_num_envs(num_envs):
    with pytest.raises(ValueError, match=rf"num_envs must be an int >= 1, got {num_envs!r}"):
        CooperativeCarryEnv(num_envs=num_envs)


def test_render_index_out_of_range(env):
    with pytest.raises(ValueError, match=rf"env_index must be in \[0, {B}\), got {B}"):
        env.render(env_index=B)


def test_config_and_keywords_combine():
    env = CooperativeCarryEnv(num_envs=1, config=CarryConfig(robot="planar3"), n_agents=3)
    assert (env.config.robot, env.config.n_agents) == ("planar3", 3), (
        "keywords must override config"
    )
