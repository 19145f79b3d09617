"""The centralised gymnasium view: ``gymnasium.make("marl_manip/CooperativeCarry-v0")``.

One agent picks the joint action as one ``Discrete(A**N)`` index (robot 1 most significant) and gets
the system reward; it is compared step by step with the TorchRL env driven by the same actions.
"""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import step_mdp

import marl_manip.envs  # noqa: F401  (registers the id)
from marl_manip.envs import CarryKeys, CooperativeCarryEnv
from marl_manip.envs.gym_env import GYM_ID, CentralizedCarryEnv
from marl_manip.envs.oracle import JacobianOracle

KEYS = CarryKeys()
REWARD_ATOL = 1e-6  # both sides sum the same float32 rewards
EXACT = dict(noise_std=0.0, init_noise=0.0)


def make(**kw):
    return gymnasium.make(GYM_ID, **kw)


def test_id_is_registered():
    assert GYM_ID == "marl_manip/CooperativeCarry-v0"
    assert GYM_ID in gymnasium.registry, "importing marl_manip.envs must register the id"


def test_passes_gymnasium_env_checker():
    env = make(robot="planar3")
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=".*infinity.*"
        )  # the state is unbounded on purpose
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize(
    ("kw", "actions", "state_dim"),
    [
        (dict(), 15**2, 20),
        (dict(robot="planar3"), 7**2, 12),
        (dict(robot="planar3", n_agents=3), 7**3, 18),
        (dict(robot="planar3", target="random"), 7**2, 18),
    ],
)
def test_spaces(kw, actions, state_dim):
    env = make(**kw)
    assert env.action_space == gymnasium.spaces.Discrete(actions), (
        f"action space {env.action_space}"
    )
    assert env.observation_space.shape == (state_dim,) and env.observation_space.dtype == np.float32
    obs, info = env.reset(seed=0)
    assert obs.shape == (state_dim,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    env.close()


def test_reset_and_step_api():
    env = make(robot="planar3")
    obs, info = env.reset(seed=0)
    assert isinstance(info, dict)
    out = env.step(env.action_space.sample())
    assert len(out) == 5, "step must return (obs, reward, terminated, truncated, info)"
    obs, reward, terminated, truncated, info = out
    assert (
        isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
    )
    assert {"success", "rewards", "physics_failure"} <= set(info), f"info keys {sorted(info)}"
    assert info["rewards"].shape == (2,)
    assert reward == pytest.approx(float(info["rewards"].sum()), abs=REWARD_ATOL), (
        "reward != sum_k r^k"
    )
    env.close()


def test_joint_action_decoding_robot_one_most_significant():
    env = make(robot="planar3", **EXACT)
    a = 7
    obs0, _ = env.reset(seed=0)
    obs1, *_ = env.step(1 * a + 0)  # robot 1: +joint0 (action 1), robot 2: no-op
    dq = obs1[:6] - obs0[:6]  # state starts with q^1 (3 joints), q^2 (3 joints)
    step = 1.0 * 0.04  # default delta * dt
    np.testing.assert_allclose(
        dq, [step, 0, 0, 0, 0, 0], atol=1e-6, err_msg="index 7 should move robot 1"
    )
    obs2, *_ = env.step(0 * a + 4)  # robot 2: -joint1 (action 4)
    np.testing.assert_allclose(
        obs2[:6] - obs1[:6],
        [0, 0, 0, 0, -step, 0],
        atol=1e-6,
        err_msg="index 4 should move robot 2's second joint down",
    )
    env.close()


def test_matches_torchrl_env_and_terminates_on_success():
    tenv = CooperativeCarryEnv(num_envs=1, seed=0, robot="planar3", **EXACT)
    oracle, td = JacobianOracle(tenv), tenv.reset()
    genv = make(robot="planar3", **EXACT)
    obs, _ = genv.reset(seed=0)
    np.testing.assert_array_equal(obs, td[KEYS.state][0].numpy(), err_msg="reset states differ")
    for t in range(tenv.config.horizon):
        tr = tenv.step(oracle(td))
        a1, a2 = tr[KEYS.action][0].tolist()
        obs, reward, terminated, truncated, info = genv.step(a1 * tenv.num_actions + a2)
        nxt = tr["next"]
        np.testing.assert_array_equal(
            obs, nxt[KEYS.state][0].numpy(), err_msg=f"state differs at {t}"
        )
        assert reward == pytest.approx(nxt[KEYS.system_reward].item(), abs=REWARD_ATOL), (
            f"reward at {t}"
        )
        assert terminated == bool(nxt[KEYS.terminated]) and info["success"] == bool(
            nxt[KEYS.success]
        )
        if terminated or truncated:
            break
        td = step_mdp(tr)
    assert terminated and info["success"], "the oracle's joint actions should end in success"
    genv.close()


def test_truncates_at_horizon():
    env = make(robot="planar3", horizon=3, **EXACT)
    env.reset(seed=0)
    flags = [env.step(0)[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)], (
        f"(terminated, truncated) {flags}"
    )
    env.close()


def test_seeded_resets_are_reproducible():
    env = make(robot="planar3")
    first, _ = env.reset(seed=3)
    env.step(5)
    again, _ = env.reset(seed=3)
    other, _ = env.reset(seed=4)
    np.testing.assert_array_equal(
        first, again, err_msg="reset(seed=3) twice gives different states"
    )
    assert not np.array_equal(first, other), "reset(seed=3) and reset(seed=4) give the same state"
    env.close()


def test_returned_observations_are_not_overwritten():
    env = make(robot="planar3")
    obs, _ = env.reset(seed=0)
    kept = obs.copy()
    for _ in range(3):
        env.step(env.action_space.sample())
    np.testing.assert_array_equal(obs, kept, err_msg="a later step mutated an earlier observation")
    env.close()


@pytest.mark.parametrize("action", [-1, 49, 2.5], ids=["negative", "too-large", "float"])
def test_bad_action_raises(action):
    env = make(robot="planar3").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"action {action!r} is not in Discrete\(49\)"):
        env.step(action)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        make(robot="planar3").unwrapped.step(0)


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match=r"unknown robot 'ur5'"):
        make(robot="ur5")
    with pytest.raises(ValueError, match=r"render_mode .* 'human'"):
        CentralizedCarryEnv(render_mode="human")  # make() would wrap 'human' around 'rgb_array'


def test_rgb_array_render():
    env = make(robot="planar3", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8 and frame.std() > 5.0
    env.close()
    env = make(robot="planar3")
    env.reset(seed=0)
    assert env.render() is None, "render_mode=None must render nothing"


def test_torch_is_not_leaked_into_outputs():
    env = make(robot="planar3")
    obs, _ = env.reset(seed=0)
    out = env.step(0)
    assert not any(torch.is_tensor(x) for x in (obs, *out[:4], *out[4].values())), "torch in output"
    env.close()
