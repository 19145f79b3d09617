"""The CooperativeCarry composer task run by ``dm_control.composer.Environment`` (an episode at a
time).

Its rewards are checked against the batched TorchRL env on the same joint trajectory: with
``noise_std=0`` and ``init_noise=0`` both start at home with the fixed target, so the same actions
must give the same end effectors, rewards and termination step.
"""

from __future__ import annotations

import numpy as np
import pytest
from dm_control import composer
from torchrl.envs.utils import step_mdp

from marl_manip.envs import CarryConfig, CarryKeys, CooperativeCarry, CooperativeCarryEnv
from marl_manip.envs.oracle import JacobianOracle

KEYS = CarryKeys()
REWARD_ATOL = 1e-6  # the TorchRL env returns float32 rewards, the composer task float64
EXACT = dict(noise_std=0.0, init_noise=0.0)


def oracle_episode(**kw):
    """Actions ``[T, N]`` of the oracle on the TorchRL env until success, with its rewards
    ``[T, N]`` and success flags ``[T]``."""
    env = CooperativeCarryEnv(num_envs=1, seed=0, **EXACT, **kw)
    oracle, td = JacobianOracle(env), env.reset()
    actions, rewards, success = [], [], []
    for _ in range(env.config.horizon):
        tr = env.step(oracle(td))
        actions.append(tr[KEYS.action][0].numpy().copy())
        rewards.append(tr["next", KEYS.reward][0, :, 0].double().numpy())
        success.append(bool(tr["next", KEYS.success]))
        if tr["next", KEYS.done].item():
            break
        td = step_mdp(tr)
    return np.stack(actions), np.stack(rewards), np.array(success)


def make_composer(**kw) -> composer.Environment:
    cfg = CarryConfig(**EXACT, **kw)
    return composer.Environment(
        CooperativeCarry(cfg),
        time_limit=cfg.horizon * cfg.dt,
        random_state=0,
        strip_singleton_obs_buffer_dim=True,
    )


def test_reset_step_and_specs():
    env = make_composer(robot="planar3")
    ts = env.reset()
    assert ts.first()
    spec = env.action_spec()
    assert spec.shape == (2,) and spec.dtype == np.int64, f"action spec {spec}"
    assert (spec.minimum, spec.maximum) == (0, 6), f"planar3 has 7 actions, spec {spec}"
    ts = env.step(np.zeros(2, dtype=np.int64))
    assert ts.mid()
    assert np.shape(ts.reward) == (2,), (
        f"reward shape {np.shape(ts.reward)}, expected one per robot"
    )
    assert np.isfinite(ts.reward).all()
    assert env.reward_spec().shape == (2,)


@pytest.mark.parametrize(
    "kw",
    [dict(), dict(reward="rs2"), dict(n_agents=3, robot="planar3")],
    ids=["rs1", "rs2", "planar3x3"],
)
def test_rewards_and_termination_match_torchrl_env(kw):
    actions, rewards, success = oracle_episode(**kw)
    assert success[-1] and not success[:-1].any(), (
        "the oracle episode should end in its first success"
    )
    env = make_composer(**kw)
    env.reset()
    for t, action in enumerate(actions):
        ts = env.step(action.astype(np.int64))
        np.testing.assert_allclose(
            ts.reward,
            rewards[t],
            atol=REWARD_ATOL,
            rtol=0,
            err_msg=f"composer reward differs from the TorchRL env at step {t}",
        )
        assert ts.last() == (t == len(actions) - 1), f"composer termination at step {t} disagrees"


def test_time_limit_ends_episode():
    env = make_composer(robot="planar3", horizon=4)
    env.reset()
    steps = [env.step(np.zeros(2, dtype=np.int64)) for _ in range(4)]
    assert [ts.last() for ts in steps] == [False, False, False, True], (
        "time limit not at the horizon"
    )
    assert steps[-1].discount == 1.0, "truncation by the time limit must keep discount 1"


def test_out_of_range_action_raises():
    env = make_composer(robot="planar3")
    env.reset()
    with pytest.raises(ValueError, match=r"\[0, 7\).*\[\[0, 7\]\]"):
        env.step(np.array([0, 7]))


def test_success_termination_has_zero_discount():
    actions, _, _ = oracle_episode()
    env = make_composer()
    env.reset()
    for action in actions:
        ts = env.step(action.astype(np.int64))
    assert ts.last(), "the oracle's actions should end the composer episode"
    assert ts.discount == 0.0, f"a terminal (success) step must have discount 0, got {ts.discount}"


def test_observations_are_exposed():
    env = make_composer(robot="planar3")
    ts = env.reset()
    obs = ts.observation
    assert {"joint_positions", "end_effectors", "targets"} <= set(obs), (
        f"observation keys {sorted(obs)}"
    )
    assert np.shape(obs["joint_positions"]) == (6,), "2 planar arms x 3 joints"
    assert np.shape(obs["end_effectors"]) == (6,) and np.shape(obs["targets"]) == (6,)


def test_composer_dynamic_mode_steps():
    env = make_composer(dynamics="dynamic", robot="planar3")
    env.reset()
    for _ in range(3):
        ts = env.step(np.array([1, 0]))
    assert np.isfinite(ts.reward).all() and np.shape(ts.reward) == (2,), (
        f"dynamic reward {ts.reward}"
    )


def test_composer_episodes_are_seeded():
    def first_rewards(seed):
        cfg = CarryConfig(robot="planar3")  # init noise and joint noise on
        env = composer.Environment(CooperativeCarry(cfg), time_limit=1.0, random_state=seed)
        env.reset()
        return np.stack([env.step(np.array([1, 2])).reward for _ in range(3)])

    assert np.array_equal(first_rewards(0), first_rewards(0)), (
        "same random_state, different episode"
    )
    assert not np.array_equal(first_rewards(0), first_rewards(1)), (
        "different random_state, same episode"
    )
