"""The torch forward kinematics agrees with ``mujoco.mj_kinematics`` on every robot, on any device
and dtype it is built for, and rejects chains and inputs it cannot handle."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

from marl_manip.envs import CarryKeys, CooperativeCarryEnv
from marl_manip.envs.kinematics import ForwardKinematics
from marl_manip.envs.robots import find_menagerie_sawyer_xml
from marl_manip.envs.scene import build_carry_scene

KEYS = CarryKeys()
ATOL = 1e-9  # m; the issue asks for 1e-6, float64 products of unit quaternions reach ~1e-15


def carry_scene(robot: str, n_agents: int = 2):
    """``(model, site_ids, qpos_adr, joint_range [N, J, 2])`` of a kinematic carry scene."""
    if robot == "sawyer_menagerie":
        try:
            find_menagerie_sawyer_xml()
        except FileNotFoundError as err:
            pytest.skip(f"no local Menagerie checkout (MENAGERIE_ROOT): {err}")
    scene = build_carry_scene(robot, n_agents, "kinematic")
    physics = scene.compile()
    idx = scene.indices(physics)
    return physics.model.ptr, idx["ee_site_ids"], idx["qpos_adr"], scene.joint_range


def mujoco_sites(model, site_ids, qpos_adr, q: np.ndarray) -> np.ndarray:
    """Reference ``[B, N, 3]``: ``mj_kinematics`` on one ``MjData`` per configuration."""
    data = mujoco.MjData(model)
    out = np.zeros((len(q), len(site_ids), 3))
    for b, row in enumerate(q.reshape(len(q), -1)):
        data.qpos[qpos_adr] = row
        mujoco.mj_kinematics(model, data)
        out[b] = data.site_xpos[site_ids]
    return out


def random_joints(joint_range: np.ndarray, batch: int, seed: int = 0) -> torch.Tensor:
    low, high = (torch.as_tensor(joint_range[..., i]) for i in (0, 1))
    u = torch.rand(
        (batch, *low.shape), generator=torch.Generator().manual_seed(seed), dtype=low.dtype
    )
    return low + (high - low) * u  # [B, N, J] within the limits


@pytest.mark.parametrize(
    ("robot", "n_agents"),
    [("sawyer", 2), ("planar3", 2), ("planar3", 3), ("sawyer_menagerie", 2)],
)
def test_agrees_with_mj_kinematics_within_the_joint_limits(robot, n_agents):
    model, sites, qpos_adr, joint_range = carry_scene(robot, n_agents)
    q = random_joints(joint_range, batch=200)
    ee = ForwardKinematics(model, sites, qpos_adr)(q)
    ref = mujoco_sites(model, sites, qpos_adr, q.numpy())
    assert ee.shape == (200, n_agents, 3) and ee.dtype == torch.float64
    err = np.abs(ee.numpy() - ref).max()
    assert err < ATOL, f"{robot}: torch FK differs from mj_kinematics by {err:.2e} m"


# Every case mj_kinematics composes: a body with two joints, a slide, hinge references (qpos0),
# off-anchor hinges, rotated bodies, a joint-free body inside the chain, a rotated site.
_GENERIC_ARM = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="base" pos="0.1 -0.2 0.3" quat="0.9 0.1 0.3 -0.2">
      <joint name="j0" type="hinge" axis="0.3 1 0.2" pos="0.05 0 0.02" ref="0.4"/>
      <geom size="0.05"/>
      <body name="mid" pos="0.3 0 0" euler="0.2 -0.5 1.0">
        <joint name="j1" type="slide" axis="1 0.5 0" ref="0.1"/>
        <joint name="j2" type="hinge" axis="0 0 1" pos="0 0.1 0"/>
        <geom size="0.04"/>
        <body name="fixed" pos="0 0.2 0.1" euler="0.3 0 0">
          <geom size="0.03"/>
          <body name="tip" pos="0.2 0 0">
            <joint name="j3" type="hinge" axis="1 0 0"/>
            <geom size="0.02"/>
            <site name="ee" pos="0.05 0.02 -0.03" euler="0.5 0.5 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def generic_arm():
    model = mujoco.MjModel.from_xml_string(_GENERIC_ARM)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "ee")
    return model, np.array([site]), model.jnt_qposadr.copy()


def test_agrees_on_slides_references_and_multi_joint_bodies():
    model, sites, qpos_adr = generic_arm()
    assert model.qpos0[[0, 1]].tolist() == [0.4, 0.1], "the test model lost its joint references"
    q = torch.rand((100, 1, 4), generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    q = 4 * q - 2
    ee = ForwardKinematics(model, sites, qpos_adr)(q)
    err = np.abs(ee.numpy() - mujoco_sites(model, sites, qpos_adr, q.numpy())).max()
    assert err < ATOL, f"torch FK differs from mj_kinematics by {err:.2e} m"


def test_joint_order_follows_qpos_adr():
    model, sites, qpos_adr = generic_arm()
    order = np.array([2, 0, 3, 1])  # q's columns in another order than the chain's
    q = torch.rand((10, 1, 4), generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    ee = ForwardKinematics(model, sites, qpos_adr[order])(q)
    ref = np.zeros_like(q.numpy())
    ref[..., order] = q.numpy()  # the same configurations in qpos order
    err = np.abs(ee.numpy() - mujoco_sites(model, sites, qpos_adr, ref)).max()
    assert err < ATOL, f"a permuted qpos_adr was not honoured (error {err:.2e} m)"


def test_any_leading_batch_shape():
    model, sites, qpos_adr, joint_range = carry_scene("planar3")
    q = random_joints(joint_range, batch=12)
    fk = ForwardKinematics(model, sites, qpos_adr)
    flat = fk(q)
    assert fk(q.view(3, 4, *q.shape[1:])).shape == (3, 4, 2, 3)
    assert torch.equal(fk(q.view(3, 4, *q.shape[1:])).reshape(12, 2, 3), flat)
    assert torch.equal(fk(q[0]), flat[0]), "an unbatched q [N, J] must work too"


def test_writes_into_out_of_any_layout():
    model, sites, qpos_adr, joint_range = carry_scene("sawyer")
    fk = ForwardKinematics(model, sites, qpos_adr)
    for batch in (5, 64):  # two batch sizes: each keeps its own scratch buffers
        q = random_joints(joint_range, batch=batch, seed=batch)
        expected = torch.from_numpy(mujoco_sites(model, sites, qpos_adr, q.numpy()))
        contiguous = torch.empty(batch, 2, 3, dtype=torch.float64)
        arm_major = torch.empty(2, 3, batch, dtype=torch.float64).permute(2, 0, 1)
        for out in (contiguous, arm_major):
            assert fk(q, out=out) is out
            err = (out - expected).abs().max()
            assert err < ATOL, f"out of strides {out.stride()}: {err:.2e} m off mj_kinematics"
    with pytest.raises(ValueError, match=r"out must have shape \[5, 2, 3\], got \[5, 2, 4\]"):
        fk(q[:5], out=torch.empty(5, 2, 4, dtype=torch.float64))


def test_float32_close_to_float64():
    model, sites, qpos_adr, joint_range = carry_scene("sawyer")
    q = random_joints(joint_range, batch=50)
    ee32 = ForwardKinematics(model, sites, qpos_adr, dtype=torch.float32)(q)
    assert ee32.dtype == torch.float32
    err = (ee32.double() - ForwardKinematics(model, sites, qpos_adr)(q)).abs().max()
    assert err < 1e-5, f"float32 FK is {err:.2e} m off"


def test_stays_on_its_device():
    # "meta" tensors refuse to mix with CPU ones: a constant or an intermediate left behind on the
    # CPU would raise here, as it would make a CUDA env copy back and forth.
    model, sites, qpos_adr, _ = carry_scene("sawyer")
    fk = ForwardKinematics(model, sites, qpos_adr, device="meta")
    ee = fk(torch.empty(64, 2, 7, device="meta", dtype=torch.float64))
    assert ee.device.type == "meta" and ee.shape == (64, 2, 3) and ee.dtype == torch.float64
    cpu = ForwardKinematics(model, sites, qpos_adr, device="cpu")
    assert cpu(torch.zeros(1, 2, 7)).device.type == "cpu"


def test_rejects_a_q_of_the_wrong_shape():
    model, sites, qpos_adr, _ = carry_scene("sawyer")
    fk = ForwardKinematics(model, sites, qpos_adr)
    with pytest.raises(ValueError, match=r"\[\*B, 2, 7\].*got \[4, 2, 6\]"):
        fk(torch.zeros(4, 2, 6))


def test_rejects_chains_it_cannot_compute():
    model, sites, qpos_adr = generic_arm()
    with pytest.raises(ValueError, match="'j2'.*not one of that arm's joints"):
        ForwardKinematics(model, sites, qpos_adr[[0, 1, 3]])
    ball = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint name="b" type="ball"/><geom size="0.1"/>'
        '<site name="s" pos="0.1 0 0"/></body></worldbody></mujoco>'
    )
    with pytest.raises(ValueError, match="'b'.*mjJNT_BALL.*hinge or slide"):
        ForwardKinematics(ball, [0], [0, 1, 2, 3])
    with pytest.raises(ValueError, match="split into 2 arms"):
        ForwardKinematics(model, [0, 0], qpos_adr[:3])
    with pytest.raises(ValueError, match="dtype"):
        ForwardKinematics(model, sites, qpos_adr, dtype=torch.int64)


# ---------------------------------------------------------------------- in the env


@pytest.mark.parametrize("backend", ["torch", "fused"])
@pytest.mark.parametrize("robot", ["sawyer", "planar3"])
def test_env_rollout_matches_mujoco_kinematics(robot, backend):
    """Every step of a kinematic rollout (with resets) reports the end effectors, rewards and
    success that ``mj_kinematics`` gives at its joints: the env's numbers are MuJoCo's (with
    either step backend)."""
    env = CooperativeCarryEnv(
        num_envs=6, robot=robot, seed=3, target="random", horizon=7, step_backend=backend
    )
    assert env.step_backend == backend
    model, sites, qpos_adr = env.model, env._idx["ee_site_ids"], env._idx["qpos_adr"]
    gen = torch.Generator().manual_seed(0)
    td = env.reset()
    for t in range(20):  # three episodes per instance
        td.set(KEYS.action, torch.randint(0, env.num_actions, (6, env.n_agents), generator=gen))
        td = env.step(td)
        ref = torch.from_numpy(mujoco_sites(model, sites, qpos_adr, env.joints.numpy()))
        err = (env.end_effectors - ref).abs().max()
        assert err < ATOL, f"step {t}: end effectors {err:.2e} m off mj_kinematics"
        rewards, success = env.task.evaluate(ref, env.targets)
        nxt = td["next"]
        assert torch.allclose(nxt[KEYS.reward].squeeze(-1).double(), rewards, atol=1e-6)
        assert torch.equal(nxt[KEYS.success].squeeze(-1), success), f"step {t}: success differs"
        state = env.task.state(env.joints, ref, env.targets).float()
        assert torch.allclose(nxt[KEYS.state], state, atol=1e-6), f"step {t}: state differs"
        td = env.maybe_reset(step_mdp(td))


def test_env_on_an_explicit_cpu_device_gives_the_same_rollout():
    rollouts = []
    for device in (None, "cpu"):
        env = CooperativeCarryEnv(num_envs=4, robot="planar3", seed=5, device=device)
        torch.manual_seed(0)
        rollouts.append(env.rollout(12, break_when_any_done=False))
    assert all(t.device.type == "cpu" for t in rollouts[1].values(True, True))
    assert rollouts[1].device == torch.device("cpu")
    assert (rollouts[0] == rollouts[1]).all(), "device='cpu' changed the rollout"


def test_kinematic_env_keeps_no_mjdata_per_instance():
    # An MjData of the two-Sawyer scene reserves a 14 MB arena: thousands of them would not fit.
    env = CooperativeCarryEnv(num_envs=8, seed=0)
    assert env.physics is None, "kinematic mode built per-instance MuJoCo physics"
    frame = env.render(3, height=24, width=32)  # rendering still goes through MuJoCo
    assert frame.shape == (24, 32, 3) and frame.any()
