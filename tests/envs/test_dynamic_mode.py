"""Dynamic mode (MuJoCo simulation, position servos, object welded to the hands): the commanded
increments reach the measured joints, and a reset starts from a state consistent with the welds."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv

KEYS = CarryKeys()
# Max |weld residual| (m, rad) of a state the env calls "at rest". MuJoCo welds are soft constraints
# (solref time constant 0.02 s): under the object's and the arms' weight a settled weld stretches by
# 1-2 cm; noisy initial joints that do not fit the home grasp add a pre-load of a few cm (measured
# 0.02-0.04 after the reset's 0.2 s settle; an unsettled reset with init_noise is off by ~0.1).
WELD_ATOL = 0.02
WELD_ATOL_NOISY = 0.06
REST_QVEL = 0.5  # rad/s: "at rest" after the settle
STEPS = 5


def run(env, actions, steps=STEPS):
    td = env.reset()
    for _ in range(steps):
        td.set(KEYS.action, actions)
        td = step_mdp(env.step(td))
    return td


@pytest.mark.parametrize(("robot", "joint"), [("sawyer", 3), ("planar3", 1)])
def test_servos_move_the_commanded_joint_in_its_direction(robot, joint):
    # env 0: agent 0 drives `joint` up (action 1 + 2j), env 1: down (2 + 2j), env 2: no-op.
    env = CooperativeCarryEnv(
        num_envs=3, seed=0, dynamics="dynamic", robot=robot, noise_std=0.0, init_noise=0.0
    )
    env.reset()
    q0 = env.joints
    run(env, torch.tensor([[1 + 2 * joint, 0], [2 + 2 * joint, 0], [0, 0]]))
    dq = (env.joints - q0)[:, 0, joint]
    commanded = STEPS * env.config.delta * env.config.dt
    assert dq[0] > dq[2] > dq[1], f"joint {joint} moved {dq.tolist()} for (+, -, no-op)"
    assert dq[0] - dq[1] > 0.2 * 2 * commanded, (
        f"+/- commands of {commanded} rad separated joint {joint} "
        f"by only {float(dq[0] - dq[1]):.3f}"
    )


def test_dynamic_step_is_finite_and_not_failed():
    env = CooperativeCarryEnv(num_envs=4, seed=0, dynamics="dynamic")
    td = env.reset()
    for _ in range(10):
        td = env.rand_step(td)
        nxt = td["next"]
        assert not nxt[KEYS.physics_failure].any(), "random actions made a healthy scene diverge"
        assert (
            torch.isfinite(nxt[KEYS.observation]).all() and torch.isfinite(nxt[KEYS.reward]).all()
        )
        td = step_mdp(td)


def weld_residual(env) -> float:
    """Largest |equality-constraint residual| over the instances (MuJoCo's ``efc_pos`` rows)."""
    return max(float(np.abs(d.efc_pos[: d.ne]).max()) for d in env.physics.datas)


def test_reset_at_home_satisfies_the_welds():
    env = CooperativeCarryEnv(num_envs=2, seed=0, dynamics="dynamic", init_noise=0.0)
    env.reset()
    assert weld_residual(env) < WELD_ATOL, f"weld residual {weld_residual(env)} at the home pose"


@pytest.mark.parametrize("robot", ["sawyer", "planar3"])
def test_reset_with_init_noise_starts_at_rest_in_the_welds(robot):
    env = CooperativeCarryEnv(num_envs=4, seed=0, dynamics="dynamic", robot=robot)
    env.reset()
    assert weld_residual(env) < WELD_ATOL_NOISY, (
        f"weld residual {weld_residual(env):.4f} right after reset"
    )
    qvel = max(float(np.abs(d.qvel).max()) for d in env.physics.datas)
    assert qvel < REST_QVEL, f"the reset state is still moving: |qvel| up to {qvel:.2f} rad/s"
