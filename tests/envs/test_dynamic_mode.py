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
# What the servos must achieve in STEPS steps when one arm drives a joint while the other holds
# the welded object: the joint moves in the commanded direction by at least this fraction of the
# commanded increment, in each direction (measured, noise off: Sawyer joint 3 0.40 up / 0.32 down,
# planar3 joint 1 0.60 / 0.55; the held object resists, so full tracking is not expected), and an
# arm commanded to stay drifts by less than NOOP_DRIFT of it (measured 0.00-0.01).
TRACKING = {"sawyer": 0.25, "planar3": 0.45}
NOOP_DRIFT = 0.05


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
    reached = (dq[0] / commanded, -dq[1] / commanded)
    assert min(reached) >= TRACKING[robot], (
        f"{robot} joint {joint} reached {reached[0]:.2f} (up) / {reached[1]:.2f} (down) of the "
        f"commanded {commanded:.3f} rad; the servos must reach {TRACKING[robot]}"
    )
    assert abs(dq[2]) <= NOOP_DRIFT * commanded, f"no-op arm drifted {float(dq[2]):.4f} rad"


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
