"""BatchedPhysics: the state arrays a rollout steps and the instances' ``MjData`` stay one state
(what a caller reads there is current, what it writes there is what the next step starts from);
a subset of instances steps as the whole batch would; a step with no active instance is a no-op.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from marl_manip.envs import CooperativeCarryEnv

B, SUBSTEPS = 3, 5
_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


@pytest.fixture(params=[1, 2], ids=["1thread", "2threads"])
def physics(request):
    env = CooperativeCarryEnv(
        num_envs=B, seed=0, dynamics="dynamic", robot="planar3", physics_threads=request.param
    )
    env.reset()
    yield env.physics
    env.close()


def targets(physics, offset: float) -> np.ndarray:
    """Servo targets ``[B, N*J]``: the current joints moved by ``offset`` rad."""
    return physics.joints() + offset


def state(physics, i: int) -> np.ndarray:
    out = np.zeros(mujoco.mj_stateSize(physics.model, _STATE))
    mujoco.mj_getState(physics.model, physics.datas[i], out, _STATE)
    return out


def test_datas_hold_the_stepped_state_and_controls(physics):
    before = state(physics, 0)
    ctrl = targets(physics, 0.1)
    physics.step_servos(ctrl, SUBSTEPS, np.ones(B, dtype=bool))
    qadr, act = physics._qadr, physics._act
    for i, data in enumerate(physics.datas):
        np.testing.assert_array_equal(data.qpos[qadr], physics.joints()[i])
        np.testing.assert_array_equal(data.qvel[physics._dadr], physics.joint_velocities()[i])
        np.testing.assert_array_equal(data.ctrl[act], ctrl[i])
    assert state(physics, 0)[0] == pytest.approx(before[0] + SUBSTEPS * physics.model.opt.timestep)


def test_a_state_written_to_datas_is_where_the_next_step_starts(physics):
    # Instance 0 gets instance 1's state and controls: the two then step alike.
    physics.step_servos(targets(physics, 0.1), SUBSTEPS, np.ones(B, dtype=bool))
    mujoco.mj_setState(physics.model, physics.datas[0], state(physics, 1), _STATE)
    physics.datas[0].ctrl[:] = physics.datas[1].ctrl
    assert not np.array_equal(physics.joints()[0], physics.joints()[2])
    ctrl = targets(physics, 0.05)
    ctrl[0] = ctrl[1]
    physics.step_servos(ctrl, SUBSTEPS, np.ones(B, dtype=bool))
    np.testing.assert_array_equal(physics.joints()[0], physics.joints()[1])
    np.testing.assert_array_equal(state(physics, 0)[1:], state(physics, 1)[1:])


def test_a_subset_steps_as_in_the_whole_batch_and_the_rest_stays():
    envs = [
        CooperativeCarryEnv(num_envs=B, seed=0, dynamics="dynamic", robot="planar3")
        for _ in range(2)
    ]
    every, some = (env.physics for env in envs)
    for env in envs:
        env.reset()
    ctrl = targets(every, 0.1)
    resting = some.joints()[1]
    every.step_servos(ctrl, SUBSTEPS, np.ones(B, dtype=bool))
    failed = some.step_servos(ctrl, SUBSTEPS, np.array([True, False, True]))
    assert not failed.any()
    np.testing.assert_array_equal(some.joints()[[0, 2]], every.joints()[[0, 2]])
    np.testing.assert_array_equal(some.joints()[1], resting)
    assert not np.array_equal(every.joints()[1], resting), "the stepped instance did not move"


def test_a_step_with_no_active_instance_changes_nothing(physics):
    before = [state(physics, i) for i in range(B)]
    failed = physics.step_servos(targets(physics, 0.1), SUBSTEPS, np.zeros(B, dtype=bool))
    assert failed.shape == (B,) and not failed.any()
    for i in range(B):
        np.testing.assert_array_equal(state(physics, i), before[i])
