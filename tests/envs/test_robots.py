"""Tests of the arm entities in marl_manip.envs.robots.

The Sawyer numbers below are written out again from MuJoCo Menagerie's
``rethink_robotics_sawyer/sawyer.xml`` (commit 28ffb48b5c1d409a37fbfbb01c023c12e61cdefd), not read
back from the package, so the forward kinematics here is independent of the MJCF builder.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from dm_control import composer, mjcf

from marl_manip.envs.robots import (
    ARM_KINDS,
    Arm,
    build_planar3,
    make_arm,
    menagerie_search_dirs,
)

FK_ATOL = 1e-6  # m, end-effector position: independent FK vs MuJoCo's mj_kinematics
HOME_TRACKING_ATOL = 0.05  # rad, servo error after settling at home under gravity
SETTLED_QVEL_ATOL = 0.05  # rad/s, joint speed after settling
SIM_TIMESTEP = 0.004  # s, inside the 0.002-0.005 s the task uses
SIM_STEPS = 500

BUILT_IN_KINDS = ("sawyer", "planar3")

# Sawyer links right_l0 .. right_l6: body pos and quat (w, x, y, z, unnormalised) in the parent
# body; every joint turns about its body's local z.
SAWYER_BODY_POS = (
    (0.0, 0.0, 0.08),
    (0.081, 0.05, 0.237),
    (0.0, -0.14, 0.1425),
    (0.0, -0.042, 0.26),
    (0.0, -0.125, -0.1265),
    (0.0, 0.031, 0.275),
    (0.0, -0.11, 0.1053),
)
SAWYER_BODY_QUAT = (
    (1.0, 0.0, 0.0, 0.0),
    (1.0, -1.0, 1.0, 1.0),
    (1.0, 1.0, 0.0, 0.0),
    (1.0, -1.0, 0.0, 0.0),
    (1.0, 1.0, 0.0, 0.0),
    (1.0, -1.0, 0.0, 0.0),
    (0.0616248, 0.06163, -0.704416, 0.704416),
)
SAWYER_FLANGE_POS = (0.0, 0.0, 0.0245)  # attachment_site in right_l6
SAWYER_RANGES = (
    (-3.0503, 3.0503),
    (-3.8095, 2.2736),
    (-3.0426, 3.0426),
    (-3.0439, 3.0439),
    (-2.9761, 2.9761),
    (-2.9761, 2.9761),
    (-4.7124, 4.7124),
)
SAWYER_MASSES = {
    "base": 2.0687,
    "right_l0": 5.3213,
    "head": 1.5795,
    "right_l1": 4.505,
    "right_l2": 1.745,
    "right_l3": 2.5097,
    "right_l4": 1.1136,
    "right_l5": 1.5625,
    "right_l6": 0.3292,
}
SAWYER_DIAGINERTIA = {
    "right_l0": (0.0651599, 0.0510954, 0.0186221),
    "head": (0.0118334, 0.00827097, 0.00496582),
    "right_l1": (0.0224339, 0.0221624, 0.00970971),
    "right_l2": (0.0257928, 0.025506, 0.00292516),
    "right_l3": (0.0102404, 0.0096997, 0.00369622),
    "right_l4": (0.0136555, 0.0135498, 0.00127385),
    "right_l5": (0.00474131, 0.00422857, 0.00190672),
    "right_l6": (0.000360268, 0.000311078, 0.000214984),
}

PLANAR_LENGTHS = (0.30, 0.25, 0.15)
PLANAR_SHOULDER_HEIGHT = 0.1


# ---- independent forward kinematics ------------------------------------------------------------


def _quat_to_matrix(quat) -> np.ndarray:
    w, x, y, z = np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _transform(pos, rot) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, pos
    return out


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def sawyer_fk(qpos) -> np.ndarray:
    """Flange position [3] in the base frame: product of homogeneous transforms."""
    pose = np.eye(4)
    for pos, quat, angle in zip(SAWYER_BODY_POS, SAWYER_BODY_QUAT, qpos, strict=True):
        joint = _transform(np.zeros(3), _rot_z(angle))
        pose = pose @ _transform(pos, _quat_to_matrix(quat)) @ joint
    return (pose @ np.array([*SAWYER_FLANGE_POS, 1.0]))[:3]


def planar_fk(qpos) -> np.ndarray:
    """Tip position [3] of the planar arm: x = sum L cos(phi), z = h + sum L sin(phi)."""
    phi = np.cumsum(qpos)
    lengths = np.asarray(PLANAR_LENGTHS)
    return np.array(
        [np.sum(lengths * np.cos(phi)), 0.0, PLANAR_SHOULDER_HEIGHT + np.sum(lengths * np.sin(phi))]
    )


FK = {"sawyer": sawyer_fk, "planar3": planar_fk}


# ---- helpers ---------------------------------------------------------------------------------


def _physics(arm: Arm, timestep: float | None = None) -> mjcf.Physics:
    if timestep is not None:
        arm.mjcf_model.option.timestep = timestep
    return mjcf.Physics.from_mjcf_model(arm.mjcf_model)


def _ee_at(arm: Arm, physics: mjcf.Physics, qpos) -> np.ndarray:
    physics.bind(arm.joints).qpos = qpos
    mujoco.mj_kinematics(physics.model.ptr, physics.data.ptr)
    return np.array(physics.bind(arm.end_effector_site).xpos)


def _sample_configurations(arm: Arm, seed: int, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    low, high = arm.joint_range.T
    return [np.zeros(arm.num_joints), arm.home_qpos] + [rng.uniform(low, high) for _ in range(n)]


# ---- factory ---------------------------------------------------------------------------------


def test_arm_kinds():
    assert ARM_KINDS == ("sawyer", "sawyer_menagerie", "planar3"), f"ARM_KINDS is {ARM_KINDS}"


@pytest.mark.parametrize("kind", BUILT_IN_KINDS)
def test_make_arm_names_the_model(kind):
    arm = make_arm(kind, "left")
    assert isinstance(arm, Arm), f"make_arm({kind!r}) returned {type(arm)}"
    assert arm.mjcf_model.model == "left", f"model name is {arm.mjcf_model.model!r}, not 'left'"


def test_unknown_kind_lists_valid_kinds():
    with pytest.raises(ValueError, match="unknown arm kind 'ur5'") as info:
        make_arm("ur5", "left")
    for kind in ARM_KINDS:
        assert kind in str(info.value), f"error message does not list {kind!r}: {info.value}"


@pytest.mark.parametrize("name", ["", 3, None])
def test_bad_name_raises(name):
    with pytest.raises(TypeError, match="non-empty str"):
        make_arm("planar3", name)


# ---- structure: joints, actuators, ranges, masses --------------------------------------------


@pytest.mark.parametrize(
    ("kind", "names"),
    [("sawyer", [f"right_j{i}" for i in range(7)]), ("planar3", ["joint0", "joint1", "joint2"])],
)
def test_joint_count_and_order(kind, names):
    arm = make_arm(kind, "a")
    assert arm.num_joints == len(names), f"{kind}: num_joints {arm.num_joints}"
    assert [joint.name for joint in arm.joints] == names, f"{kind}: joint order"
    assert len(arm.actuators) == len(names), f"{kind}: {len(arm.actuators)} actuators"
    for joint, actuator in zip(arm.joints, arm.actuators, strict=True):
        assert actuator.joint is joint, f"{kind}: {actuator.name} does not drive {joint.name}"
    physics = _physics(arm)
    hinge = mujoco.mjtJoint.mjJNT_HINGE
    assert np.all(physics.model.jnt_type == hinge), f"{kind}: non-hinge joints"
    assert physics.model.nq == len(names), f"{kind}: nq {physics.model.nq}"


def test_planar_joint_axes_are_parallel_to_base_y():
    physics = _physics(make_arm("planar3", "a"))
    physics.forward()
    axes = np.array(physics.data.xaxis)
    np.testing.assert_allclose(
        np.abs(axes), [[0, 1, 0]] * 3, atol=1e-12, err_msg="planar joint axes are not along base y"
    )


def test_sawyer_joint_ranges_equal_published():
    arm = make_arm("sawyer", "a")
    np.testing.assert_array_equal(arm.joint_range, SAWYER_RANGES, err_msg="Arm.joint_range")
    assert arm.joint_range.dtype == np.float64 and arm.joint_range.shape == (7, 2)
    # The compiled ranges (radians) catch a compiler angle="degree" mix-up.
    np.testing.assert_allclose(
        _physics(arm).model.jnt_range,
        SAWYER_RANGES,
        rtol=0,
        atol=1e-12,
        err_msg="compiled jnt_range differs from the published ranges",
    )


def test_sawyer_masses_and_inertias_equal_published():
    physics = _physics(make_arm("sawyer", "a"))
    for body, mass in SAWYER_MASSES.items():
        got = physics.named.model.body_mass[body]
        assert got == pytest.approx(mass, rel=1e-12), f"{body}: mass {got}, published {mass}"
    for body, inertia in SAWYER_DIAGINERTIA.items():
        got = physics.named.model.body_inertia[body]
        np.testing.assert_allclose(got, inertia, rtol=1e-9, err_msg=f"{body}: diag inertia")


@pytest.mark.parametrize("kind", BUILT_IN_KINDS)
def test_actuator_ctrlrange_equals_joint_range(kind):
    arm = make_arm(kind, "a")
    physics = _physics(arm)
    np.testing.assert_allclose(
        physics.model.actuator_ctrlrange,
        arm.joint_range,
        atol=1e-12,
        err_msg=f"{kind}: ctrlrange != joint range",
    )
    np.testing.assert_allclose(
        physics.model.jnt_range,
        arm.joint_range,
        atol=1e-12,
        err_msg=f"{kind}: compiled jnt_range != Arm.joint_range",
    )
    assert np.all(physics.model.jnt_limited == 1), f"{kind}: unlimited joint"
    assert np.all(physics.model.actuator_ctrllimited == 1), f"{kind}: unlimited ctrl"
    assert np.all(physics.model.actuator_gainprm[:, 0] > 0), f"{kind}: non-positive kp"


@pytest.mark.parametrize("kind", BUILT_IN_KINDS)
def test_home_inside_range(kind):
    arm = make_arm(kind, "a")
    low, high = arm.joint_range.T
    assert arm.home_qpos.shape == (arm.num_joints,) and arm.home_qpos.dtype == np.float64
    assert np.all((low < arm.home_qpos) & (arm.home_qpos < high)), f"{kind}: home outside range"


def test_arm_rejects_home_outside_range():
    arm = build_planar3("a")
    with pytest.raises(ValueError, match="outside the joint ranges"):
        Arm(arm.mjcf_model, arm.joints, arm.actuators, arm.end_effector_site, (3.0, 0.0, 0.0))


def test_arm_rejects_missing_actuator():
    arm = build_planar3("a")
    with pytest.raises(ValueError, match="2 actuators"):
        Arm(arm.mjcf_model, arm.joints, arm.actuators[:2], arm.end_effector_site, arm.home_qpos)


# ---- kinematics --------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", BUILT_IN_KINDS)
def test_forward_kinematics_matches_mujoco(kind):
    arm = make_arm(kind, "a")
    physics = _physics(arm)
    assert arm.end_effector_site.name == "end_effector"
    for qpos in _sample_configurations(arm, seed=0, n=5):
        np.testing.assert_allclose(
            _ee_at(arm, physics, qpos),
            FK[kind](qpos),
            rtol=0,
            atol=FK_ATOL,
            err_msg=f"{kind}: EE at q={qpos}",
        )


def test_sawyer_home_pose():
    arm = make_arm("sawyer", "a")
    ee = sawyer_fk(arm.home_qpos)
    assert 0.55 <= ee[0] <= 0.75, f"home EE x {ee[0]:.3f} not 0.55-0.75 m in front"
    assert abs(ee[1]) <= 0.02, f"home EE y {ee[1]:.3f} not ~0"
    assert 0.2 <= ee[2] <= 0.4, f"home EE z {ee[2]:.3f} not 0.2-0.4 m"
    margin = np.min(np.abs(arm.joint_range - arm.home_qpos[:, None]))
    assert margin > 0.3, f"home is {margin:.3f} rad from a joint limit"
    assert abs(arm.home_qpos[3]) > 0.5, "home elbow (right_j3) is not bent"


def test_sawyer_home_is_not_singular():
    arm = make_arm("sawyer", "a")
    physics = _physics(arm)
    physics.bind(arm.joints).qpos = arm.home_qpos
    physics.forward()
    jacp, jacr = np.zeros((3, 7)), np.zeros((3, 7))
    mujoco.mj_jacSite(
        physics.model.ptr,
        physics.data.ptr,
        jacp,
        jacr,
        physics.bind(arm.end_effector_site).element_id,
    )
    smallest = np.linalg.svd(np.vstack([jacp, jacr]), compute_uv=False)[-1]
    assert smallest > 0.1, f"6x7 Jacobian's smallest singular value {smallest:.3g}: near singular"


def test_planar_home_pose():
    arm = make_arm("planar3", "a")
    ee = planar_fk(arm.home_qpos)
    assert 0.42 <= ee[0] <= 0.48, f"home EE x {ee[0]:.3f} not ~0.45 m in front"
    assert 0.2 <= ee[2] <= 0.3, f"home EE z {ee[2]:.3f} not 0.2-0.3 m"
    assert abs(arm.home_qpos[1]) > 0.5, "home elbow is not bent"


# ---- collisions and composition ----------------------------------------------------------------


@pytest.mark.parametrize("kind", BUILT_IN_KINDS)
def test_arm_never_collides_with_itself(kind):
    arm = make_arm(kind, "a")
    physics = _physics(arm)
    for qpos in _sample_configurations(arm, seed=1, n=50):
        physics.bind(arm.joints).qpos = qpos
        physics.forward()
        assert physics.data.ncon == 0, f"{kind}: {physics.data.ncon} self-contacts at q={qpos}"


@pytest.mark.parametrize("kind", BUILT_IN_KINDS)
def test_arm_links_collide_with_floor(kind):
    arena = mjcf.RootElement(model="arena")
    arena.worldbody.add("geom", name="floor", type="plane", size=(2, 2, 0.1))
    arm = make_arm(kind, "a")
    arena.worldbody.add("site", name="mount", pos=(0, 0, 0.1)).attach(arm.mjcf_model)
    physics = mjcf.Physics.from_mjcf_model(arena)
    down = np.zeros(arm.num_joints)
    down[1] = 1.5 if kind == "sawyer" else 0.0  # Sawyer: shoulder pitched down
    down[0] = 0.0 if kind == "sawyer" else -1.5  # planar: shoulder pointing down
    physics.bind(arm.joints).qpos = down
    physics.forward()
    floor = physics.bind(arena.find("geom", "floor")).element_id
    touching = {int(g) for c in physics.data.contact for g in (c.geom1, c.geom2)}
    assert floor in touching, f"{kind}: no arm-floor contact with the arm through the floor"


# Half the base-to-base distance that puts the two home end effectors 0.3-0.5 m apart.
FACING_HALF_DISTANCE = {"sawyer": 0.85, "planar3": 0.65}


@pytest.mark.parametrize("kind", BUILT_IN_KINDS)
def test_two_arms_in_one_arena(kind):
    arena = composer.Arena()  # as the env builds its scene: arena.attach(arm, attachment_site)
    arms = [make_arm(kind, "left"), make_arm(kind, "right")]
    half = FACING_HALF_DISTANCE[kind]
    for arm, x, yaw in zip(arms, (-half, half), (0.0, np.pi), strict=True):
        site = arena.mjcf_model.worldbody.add(
            "site", name=f"{arm.mjcf_model.model}_mount", pos=(x, 0, 0), euler=(0, 0, yaw)
        )
        arena.attach(arm, site)
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    names = [physics.model.joint(i).name for i in range(physics.model.njnt)]
    assert len(names) == 2 * arms[0].num_joints and len(set(names)) == len(names), names
    assert all(n.startswith(("left/", "right/")) for n in names), f"unprefixed names: {names}"
    for arm in arms:
        physics.bind(arm.joints).qpos = arm.home_qpos
    physics.forward()
    left, right = (np.array(physics.bind(a.end_effector_site).xpos) for a in arms)
    gap = right - left
    assert 0.3 <= gap[0] <= 0.5, f"{kind}: home EEs {gap[0]:.3f} m apart along x, not 0.3-0.5"
    assert np.all(np.abs(gap[1:]) < 0.02), f"{kind}: home EEs not level and aligned: {gap}"
    assert physics.data.ncon == 0, f"{kind}: {physics.data.ncon} contacts at home"


def test_observables_read_joints_and_end_effector():
    arm = make_arm("planar3", "a")
    physics = _physics(arm)
    physics.bind(arm.joints).qpos = arm.home_qpos
    physics.forward()
    np.testing.assert_allclose(
        arm.observables.joints_pos(physics), arm.home_qpos, err_msg="joints_pos observable"
    )
    np.testing.assert_allclose(
        arm.observables.end_effector_pos(physics),
        planar_fk(arm.home_qpos),
        atol=FK_ATOL,
        err_msg="end_effector_pos observable",
    )
    assert arm.observables.joints_vel(physics).shape == (3,)


# ---- dynamics ----------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", BUILT_IN_KINDS)
def test_servo_settles_at_home_under_gravity(kind):
    arm = make_arm(kind, "a")
    physics = _physics(arm, timestep=SIM_TIMESTEP)
    joints = physics.bind(arm.joints)
    joints.qpos = np.zeros(arm.num_joints)
    physics.bind(arm.actuators).ctrl = arm.home_qpos
    physics.forward()
    for _ in range(SIM_STEPS):
        physics.step()
        assert np.all(np.isfinite(physics.data.qpos)), f"{kind}: qpos not finite"
    error = np.abs(joints.qpos - arm.home_qpos)
    assert np.all(error < HOME_TRACKING_ATOL), f"{kind}: tracking error {error} rad"
    assert np.all(np.abs(joints.qvel) < SETTLED_QVEL_ATOL), f"{kind}: qvel {joints.qvel}"


@pytest.mark.parametrize("kind", BUILT_IN_KINDS)
@pytest.mark.parametrize("timestep", [0.002, 0.005])
def test_random_targets_stay_finite(kind, timestep):
    arm = make_arm(kind, "a")
    physics = _physics(arm, timestep=timestep)
    rng = np.random.default_rng(2)
    low, high = arm.joint_range.T
    speed = 0.0
    for step in range(SIM_STEPS):
        if step % 50 == 0:
            physics.bind(arm.actuators).ctrl = rng.uniform(low, high)
        physics.step()
        speed = max(speed, float(np.abs(physics.data.qvel).max()))
    assert np.all(np.isfinite(physics.data.qpos)), f"{kind}: qpos not finite"
    assert speed < 50.0, f"{kind}: joint speed reached {speed:.1f} rad/s at dt={timestep}"


# ---- Menagerie lookup ----------------------------------------------------------------------------


def test_menagerie_search_order(tmp_path):
    env = {"MENAGERIE_ROOT": str(tmp_path / "m"), "HOME": str(tmp_path / "h")}
    assert menagerie_search_dirs(env) == [
        tmp_path / "m",
        tmp_path / "h" / ".cache" / "mujoco_menagerie",
        tmp_path / "h" / ".cache" / "robot_descriptions" / "mujoco_menagerie",
    ]
    env = {"HOME": str(tmp_path / "h"), "XDG_CACHE_HOME": str(tmp_path / "c")}
    assert menagerie_search_dirs(env) == [
        tmp_path / "c" / "mujoco_menagerie",
        tmp_path / "h" / ".cache" / "robot_descriptions" / "mujoco_menagerie",
    ]


def test_menagerie_not_found_message(tmp_path, monkeypatch):
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path / "no_menagerie"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    with pytest.raises(FileNotFoundError) as info:
        make_arm("sawyer_menagerie", "left")
    message = str(info.value)
    for path in menagerie_search_dirs():
        expected = str(path / "rethink_robotics_sawyer" / "sawyer.xml")
        assert expected in message, f"message does not name {expected}: {message}"
    assert "git clone https://github.com/google-deepmind/mujoco_menagerie" in message, message
    assert "MENAGERIE_ROOT" in message, message
