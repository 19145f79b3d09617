"""``observation="servo"``: the state gains the servo lag ``q_ref - q`` and ``qvel * dt`` per joint
(dynamic mode), zeros in the kinematic model; ``"paper"`` keeps the paper's ``(q, p)``."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs, step_mdp

from marl_manip.envs import CarryConfig, CarryKeys, CooperativeCarryEnv

KEYS = CarryKeys()
STEPS = 4


def drive(env, actions, steps=STEPS):
    """Reset, then ``steps`` steps of the fixed ``actions [B, N]``; the last step's output."""
    td = env.reset()
    for _ in range(steps):
        td = step_mdp(env.step(td.set(KEYS.action, actions)))
    return td


@pytest.mark.parametrize("dynamics", ["kinematic", "dynamic"])
def test_servo_state_shapes_and_specs(dynamics):
    paper = CooperativeCarryEnv(num_envs=3, seed=0, dynamics=dynamics, physics_threads=1)
    servo = CooperativeCarryEnv(
        num_envs=3, seed=0, dynamics=dynamics, observation="servo", physics_threads=1
    )
    n, j = servo.n_agents, servo.task.num_joints
    assert servo.task.state_dim == paper.task.state_dim + 2 * n * j == n * (j + 3) + 2 * n * j
    td = servo.rand_step(servo.reset())["next"]
    assert td[KEYS.state].shape == (3, servo.task.state_dim)
    assert td[KEYS.observation].shape == (3, n, servo.task.state_dim + n)
    check_env_specs(servo, seed=0)


def test_servo_state_holds_the_reference_lag_and_the_velocities():
    kw = dict(num_envs=2, seed=0, dynamics="dynamic", noise_std=0.0, init_noise=0.0)
    env = CooperativeCarryEnv(**kw, observation="servo", physics_threads=1)
    paper = CooperativeCarryEnv(**kw, physics_threads=1)
    n, j = env.n_agents, env.task.num_joints
    # env 0: arm 0 drives joint 3 up, arm 1 holds; env 1: both hold.
    actions = torch.tensor([[1 + 2 * 3, 0], [0, 0]])
    state = drive(env, actions)[KEYS.state].double()
    base = n * (j + 3)
    # The paper's part is untouched by the option (same seed, same physics).
    torch.testing.assert_close(state[:, :base], drive(paper, actions)[KEYS.state].double())
    # The reference integrates the increments from home (no noise): q_ref = home + STEPS * move.
    reference = env.task.home_qpos.expand(2, n, j).clone()
    reference[0, 0, 3] += STEPS * env.config.delta * env.config.dt
    lag = (reference - env.joints).reshape(2, -1)
    torch.testing.assert_close(state[:, base : base + n * j], lag, atol=1e-6, rtol=0)
    dofs = env._idx["dof_adr"]
    qvel = np.stack([d.qvel[dofs] for d in env.physics.datas]) * env.config.dt
    torch.testing.assert_close(state[:, base + n * j :], torch.from_numpy(qvel), atol=1e-6, rtol=0)
    # The servo lags a driven joint (the held object resists) and the joint is still moving.
    assert state[0, base + 3] > 0.5 * env.config.delta * env.config.dt
    assert state[0, base + n * j + 3] > 0
    assert state[1, base:].abs().max() < state[0, base + 3]


def test_kinematic_servo_state_is_zero_and_the_rest_is_the_papers():
    kw = dict(num_envs=2, seed=0)
    servo = CooperativeCarryEnv(**kw, observation="servo")
    paper = CooperativeCarryEnv(**kw)
    actions = torch.tensor([[7, 2], [0, 4]])
    s, p = drive(servo, actions)[KEYS.state], drive(paper, actions)[KEYS.state]
    torch.testing.assert_close(s[:, : p.shape[1]], p)
    assert (s[:, p.shape[1] :] == 0).all()


def test_servo_state_survives_an_episode_state_round_trip():
    kw = dict(num_envs=2, dynamics="dynamic", observation="servo", physics_threads=1)
    env, other = CooperativeCarryEnv(**kw, seed=0), CooperativeCarryEnv(**kw, seed=1)
    actions = torch.tensor([[7, 2], [0, 4]])
    td = drive(env, actions)
    other.set_episode_state(env.get_episode_state())
    out = env.step(td.clone().set(KEYS.action, actions))["next"]
    out_other = other.step(td.clone().set(KEYS.action, actions))["next"]
    torch.testing.assert_close(out_other[KEYS.state], out[KEYS.state], atol=0, rtol=0)


def test_unknown_observation_is_rejected_by_name():
    with pytest.raises(ValueError, match=r"unknown observation 'joints'.*\('paper', 'servo'\)"):
        CarryConfig(observation="joints")
