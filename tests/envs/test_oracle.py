"""The task is solvable and not trivial: the scripted JacobianOracle succeeds, a uniform-random
policy does not (success measured by marl_manip.envs.evaluation.episode_outcomes, one episode per
instance)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.envs.evaluation import episode_outcomes, success_ratio
from marl_manip.envs.oracle import JacobianOracle

ORACLE_MIN_SUCCESS = 0.95  # fraction of episodes the oracle must solve
RANDOM_MAX_SUCCESS = 0.05  # fraction a uniform-random policy may solve by luck
EPISODES = 100


def test_oracle_solves_default_task():
    env = CooperativeCarryEnv(num_envs=EPISODES, seed=0)
    out = episode_outcomes(env, JacobianOracle(env))
    ratio = out["success"].float().mean().item()
    assert ratio >= ORACLE_MIN_SUCCESS, f"oracle solved {ratio:.0%} of {EPISODES} episodes"
    horizon = env.config.horizon
    assert (out["length"][out["success"]] < horizon).all(), "a success must end its episode early"
    assert out["system_return"].isfinite().all()


def test_random_policy_rarely_succeeds():
    torch.manual_seed(0)  # rand_action draws from torch's global RNG
    env = CooperativeCarryEnv(num_envs=EPISODES, seed=0)
    out = episode_outcomes(env, None)
    ratio = out["success"].float().mean().item()
    assert ratio <= RANDOM_MAX_SUCCESS, f"random actions solved {ratio:.0%} of {EPISODES} episodes"
    failed = ~out["success"]
    assert (out["length"][failed] == env.config.horizon).all(), (
        "unsolved episodes must run the horizon"
    )


def test_oracle_beats_random_on_system_return():
    torch.manual_seed(0)
    env = CooperativeCarryEnv(num_envs=20, seed=1)
    oracle = episode_outcomes(env, JacobianOracle(env))["system_return"].mean().item()
    rand = episode_outcomes(env, None)["system_return"].mean().item()
    assert oracle > rand, f"oracle return {oracle} not above random {rand}"


@pytest.mark.parametrize(
    "kw",
    [
        dict(robot="planar3"),
        dict(n_agents=3),
        dict(target="random"),
        dict(reward="rs2"),
        dict(dynamics="dynamic"),
        dict(robot="planar3", dynamics="dynamic"),
    ],
    ids=["planar3", "n3", "random-target", "rs2", "dynamic", "planar3-dynamic"],
)
def test_oracle_solves_variants(kw):
    env = CooperativeCarryEnv(num_envs=10, seed=0, **kw)
    ratio = success_ratio(env, JacobianOracle(env))
    assert ratio >= ORACLE_MIN_SUCCESS, f"oracle solved {ratio:.0%} of 10 episodes of {kw}"


def test_success_ratio_over_several_batches():
    env = CooperativeCarryEnv(num_envs=4, seed=0, robot="planar3")
    ratio = success_ratio(env, JacobianOracle(env), num_episodes=6)  # 2 batches of 4, first 6 kept
    assert ratio == pytest.approx(1.0), f"oracle ratio over 6 planar3 episodes: {ratio}"


PLANAR3_LINKS = (0.30, 0.25, 0.15)  # m, from marl_manip/envs/robots/planar.py's docstring


def test_planar3_fixed_target_reachable_with_welded_hands():
    # In dynamic scenes each hand is welded to the rod, so at the target the last link has turned
    # with the rod: wrist = target - L3 * (rotated last-link direction) must be within L1 + L2 of
    # the shoulder. Everything lies in the x-z plane (planar arms, y = 0).
    env = CooperativeCarryEnv(
        num_envs=1, seed=0, robot="planar3", dynamics="dynamic", init_noise=0.0
    )
    env.reset()
    model, data = env.physics.model, env.physics.datas[0]
    mujoco.mj_kinematics(model, data)
    home, target = env.end_effectors[0].numpy(), env.targets[0].numpy()

    def xz_angle(v):
        return np.arctan2(v[2], v[0])

    turn = xz_angle(target[0] - target[1]) - xz_angle(home[0] - home[1])  # the rod's rotation
    l1, l2, l3 = PLANAR3_LINKS
    for k in range(2):
        link0, link2 = (
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"arm{k}/link{i}") for i in (0, 2)
        )
        shoulder = data.xpos[link0]
        last = data.xmat[link2].reshape(3, 3)[:, 0]  # last link's axis at home
        angle = xz_angle(last) + turn
        wrist = target[k] - l3 * np.array([np.cos(angle), 0.0, np.sin(angle)])
        reach = float(np.linalg.norm(wrist - shoulder))
        assert reach <= l1 + l2, (
            f"arm {k}: wrist {reach:.3f} m from the shoulder, links reach {l1 + l2}"
        )
