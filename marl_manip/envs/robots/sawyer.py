"""A built-in Rethink Sawyer arm (7 hinge joints), primitive geometry only, nothing downloaded.

Source of every published number in this file: MuJoCo Menagerie,
``rethink_robotics_sawyer/sawyer.xml`` (google-deepmind/mujoco_menagerie, commit
``28ffb48b5c1d409a37fbfbb01c023c12e61cdefd``), which derives them from Rethink Robotics'
``sawyer_robot`` URDF. Copied from it:

- body ``pos`` / ``quat`` of ``right_l0 .. right_l6`` and ``head`` (link offsets; every joint
  turns about its body's local ``z``);
- joint ranges (radians) and the actuators' ``ctrlrange`` (equal to the joint ranges);
- ``inertial`` mass, centre of mass, principal-axes ``quat`` and ``diaginertia`` of every body
  (``base`` has a ``fullinertia``);
- the collision primitives (the capsules, the head box and the flange cylinder) and their sizes;
- the end-effector site: Menagerie's ``attachment_site`` on ``right_l6`` (the flange);
- the servo of every joint: stiffness ``kp`` (800, 800, 800, 800, 500, 500, 500) N m/rad, velocity
  gain ``kv`` (80, 80, 80, 80, 50, 50, 50) N m s/rad, force limits (80, 80, 40, 40, 9, 9, 9) N m
  (Menagerie's ``general`` actuators with ``biasprm = (0, -kp, -kv)`` are ``position`` actuators
  with ``kp`` and ``kv`` here); joint ``armature`` 1.0 kg m^2 and ``damping`` 0.1 N m s/rad.

Changed from Menagerie, to keep the model small: ``frictionloss`` is dropped, the meshes are
replaced by the collision primitives (rendered too), the pedestal is omitted. Stability: every
joint's effective inertia is at least its armature (1.0), so the explicit velocity gain is stable
for ``timestep < 2 * 1.0 / 80 = 0.025`` s under MuJoCo's default Euler integrator, well above
the 0.002-0.005 s the task uses.

Home pose (:data:`SAWYER_HOME_QPOS`): end effector at about ``(0.648, -0.000, 0.297)`` m in the
base frame, flange normal pointing down (within 0.6 degrees), elbow bent. Reach (largest flange
distance from the shoulder, the ``right_j1`` axis point): about 1.23 m. See
``tests/envs/test_robots.py`` for the independent forward kinematics that checks these numbers.
"""

from __future__ import annotations

from typing import NamedTuple

from dm_control import mjcf

from marl_manip.envs.robots.base import (
    END_EFFECTOR_SITE_NAME,
    LINK_CONAFFINITY,
    LINK_CONTYPE,
    Arm,
    add_position_actuator,
)


class _Inertial(NamedTuple):
    mass: float  # kg
    pos: tuple[float, float, float]  # centre of mass in the body frame, m
    quat: tuple[float, float, float, float]  # principal axes (w, x, y, z)
    diaginertia: tuple[float, float, float]  # principal moments, kg m^2


class _Geom(NamedTuple):
    type: str  # "capsule" (fromto = 6 numbers), "box" or "cylinder" (pos + size)
    size: tuple[float, ...]  # m
    fromto: tuple[float, ...] | None = None
    pos: tuple[float, float, float] | None = None


class _Link(NamedTuple):
    name: str
    pos: tuple[float, float, float]  # body origin in the parent body frame, m
    quat: tuple[float, float, float, float]  # orientation (w, x, y, z), unnormalised as published
    joint_range: tuple[float, float] | None  # hinge about local z, rad; None: fixed body
    inertial: _Inertial
    geoms: tuple[_Geom, ...]
    kp: float = 0.0  # position-actuator stiffness, N m / rad
    kv: float = 0.0  # position-actuator velocity gain, N m s / rad
    force_limit: float = 0.0  # |actuator torque| limit, N m


# Base of the arm: fixed to the arena, at the model's worldbody origin. Mass and full inertia
# (ixx iyy izz ixy ixz iyz) from Menagerie; its mesh is replaced by a visual-only cylinder.
_SAWYER_BASE_MASS = 2.0687
_SAWYER_BASE_COM = (-0.0006241, -2.8025e-05, 0.065404)
_SAWYER_BASE_FULLINERTIA = (0.0067599, 0.0067877, 0.0074031, -4.2024e-05, -6.1904e-07, 1.5888e-05)
_SAWYER_BASE_VISUAL_SIZE = (0.09, 0.04)  # cylinder radius, half-height
_SAWYER_BASE_VISUAL_POS = (0.0, 0.0, 0.04)

# Menagerie's joint classes large_joint / medium_joint / small_joint.
_LARGE = dict(kp=800.0, kv=80.0, force_limit=80.0)
_MEDIUM = dict(kp=800.0, kv=80.0, force_limit=40.0)
_SMALL = dict(kp=500.0, kv=50.0, force_limit=9.0)

# The moving links, base to tip; each is the child of the previous one.
_SAWYER_LINKS: tuple[_Link, ...] = (
    _Link(
        "right_l0",
        (0.0, 0.0, 0.08),
        (1.0, 0.0, 0.0, 0.0),
        (-3.0503, 3.0503),
        _Inertial(
            5.3213,
            (0.0243645, 0.0109688, 0.143631),
            (0.894821, 0.0089945, -0.17028, 0.412576),
            (0.0651599, 0.0510954, 0.0186221),
        ),
        (_Geom("capsule", (0.07,), fromto=(0.0, 0.0, -0.005, 0.0, 0.0, 0.25)),),
        **_LARGE,
    ),
    _Link(
        "right_l1",
        (0.081, 0.05, 0.237),
        (1.0, -1.0, 1.0, 1.0),
        (-3.8095, 2.2736),
        _Inertial(
            4.505,
            (-0.0030849, -0.026811, 0.092521),
            (0.424888, 0.891987, 0.132364, -0.0794294),
            (0.0224339, 0.0221624, 0.00970971),
        ),
        (_Geom("capsule", (0.068,), fromto=(0.0, 0.0, -0.06, 0.0, 0.0, 0.13)),),
        **_LARGE,
    ),
    _Link(
        "right_l2",
        (0.0, -0.14, 0.1425),
        (1.0, 1.0, 0.0, 0.0),
        (-3.0426, 3.0426),
        _Inertial(
            1.745,
            (-0.00016044, -0.014967, 0.13582),
            (0.707831, -0.0524761, 0.0516006, 0.702537),
            (0.0257928, 0.025506, 0.00292516),
        ),
        (_Geom("capsule", (0.055,), fromto=(0.0, 0.0, -0.15, 0.0, 0.0, 0.26)),),
        **_MEDIUM,
    ),
    _Link(
        "right_l3",
        (0.0, -0.042, 0.26),
        (1.0, -1.0, 0.0, 0.0),
        (-3.0439, 3.0439),
        _Inertial(
            2.5097,
            (-0.0048135, -0.0281, -0.084154),
            (0.902999, 0.385391, -0.0880901, 0.168247),
            (0.0102404, 0.0096997, 0.00369622),
        ),
        (_Geom("capsule", (0.055,), fromto=(0.0, 0.0, -0.115, 0.0, 0.0, 0.03)),),
        **_MEDIUM,
    ),
    _Link(
        "right_l4",
        (0.0, -0.125, -0.1265),
        (1.0, 1.0, 0.0, 0.0),
        (-2.9761, 2.9761),
        _Inertial(
            1.1136,
            (-0.00188917, 0.00689948, 0.134095),
            (0.803247, 0.031244, -0.0298409, 0.594077),
            (0.0136555, 0.0135498, 0.00127385),
        ),
        (_Geom("capsule", (0.045,), fromto=(0.0, 0.0, -0.13, 0.0, 0.0, 0.27)),),
        **_SMALL,
    ),
    _Link(
        "right_l5",
        (0.0, 0.031, 0.275),
        (1.0, -1.0, 0.0, 0.0),
        (-2.9761, 2.9761),
        _Inertial(
            1.5625,
            (0.0061133, -0.023697, 0.076416),
            (0.404076, 0.9135, 0.0473125, 0.00158335),
            (0.00474131, 0.00422857, 0.00190672),
        ),
        (
            _Geom("capsule", (0.045,), fromto=(0.0, 0.0, -0.02, 0.0, 0.0, 0.1)),
            _Geom("capsule", (0.045,), fromto=(0.0, 0.0, 0.105, 0.0, -0.082, 0.105)),
        ),
        **_SMALL,
    ),
    _Link(
        "right_l6",
        (0.0, -0.11, 0.1053),
        (0.0616248, 0.06163, -0.704416, 0.704416),
        (-4.7124, 4.7124),
        _Inertial(
            0.3292,
            (-8.0726e-06, 0.0085838, -0.0049566),
            (0.479044, 0.515636, -0.513069, 0.491321),
            (0.000360268, 0.000311078, 0.000214984),
        ),
        (_Geom("cylinder", (0.045, 0.02), pos=(0.0, 0.0, 0.0)),),
        **_SMALL,
    ),
)

# The head (display and camera) is a fixed child of right_l0; its head_pan joint is commented out
# in Menagerie too. It adds mass to link 0 and a collision volume.
_SAWYER_HEAD = _Link(
    "head",
    (0.0, 0.0, 0.2965),
    (1.0, 0.0, 0.0, 0.0),
    None,
    _Inertial(
        1.5795,
        (0.00532226, -2.65473e-05, 0.1021),
        (0.999993, 7.08384e-05, -0.00359812, -0.000626267),
        (0.0118334, 0.00827097, 0.00496582),
    ),
    (
        _Geom("capsule", (0.04,), fromto=(-0.005, 0.0, 0.02, -0.005, 0.0, 0.205)),
        _Geom("box", (0.01, 0.13, 0.08), pos=(0.025, 0.0, 0.1)),
    ),
)

# End-effector site on right_l6: Menagerie's attachment_site (the flange face).
_SAWYER_EE_POS = (0.0, 0.0, 0.0245)
_SAWYER_EE_QUAT = (0.0, 0.0, 0.0, 1.0)

_SAWYER_ARMATURE = 1.0  # kg m^2 (reflected rotor inertia), every joint, from Menagerie
_SAWYER_JOINT_DAMPING = 0.1  # N m s / rad, every joint, from Menagerie
_SAWYER_LINK_RGBA = (0.5, 0.1, 0.1, 1.0)
_SAWYER_HEAD_RGBA = (0.2, 0.2, 0.2, 1.0)

SAWYER_HOME_QPOS = (-0.25, -1.0, 0.0, 1.59, 0.0, 0.99, 0.0)
"""Home configuration (rad), ``right_j0 .. right_j6``: end effector at about
``(0.648, -0.000, 0.297)`` m in the base frame, flange pointing down, elbow (``right_j3``) bent at
1.59 rad, every joint at least 1.45 rad from its limits; ``right_j0 = -0.25`` cancels the arm's
sideways link offsets so that the end effector is on the base's ``x`` axis."""


def _add_link(parent: mjcf.Element, link: _Link, rgba) -> mjcf.Element:
    body = parent.add("body", name=link.name, pos=link.pos, quat=link.quat)
    inertial = link.inertial
    body.add(
        "inertial",
        mass=inertial.mass,
        pos=inertial.pos,
        quat=inertial.quat,
        diaginertia=inertial.diaginertia,
    )
    for geom in link.geoms:
        kwargs = dict(fromto=geom.fromto) if geom.fromto is not None else dict(pos=geom.pos)
        body.add(
            "geom",
            type=geom.type,
            size=geom.size,
            rgba=rgba,
            contype=LINK_CONTYPE,
            conaffinity=LINK_CONAFFINITY,
            **kwargs,
        )
    return body


def build_sawyer(name: str = "sawyer") -> Arm:
    """Build the built-in Sawyer arm (7 hinge joints, position actuators) as an :class:`Arm`.

    Joints ``right_j0 .. right_j6`` (ranges in rad, from Menagerie): ``±3.0503``,
    ``[-3.8095, 2.2736]``, ``±3.0426``, ``±3.0439``, ``±2.9761``, ``±2.9761``, ``±4.7124``.
    Actuators ``right_a0 .. right_a6``: ``position``, ``kp`` 800/800/800/800/500/500/500,
    ``kv`` 80/80/80/80/50/50/50, ``ctrlrange`` = joint range, ``forcerange`` ±80/80/40/40/9/9/9
    N m. Joint ``damping`` 0.1, ``armature`` 1.0; ``compiler angle="radian"``.
    ``home_qpos`` = :data:`SAWYER_HOME_QPOS`
    (end effector about 0.65 m in front of the base and 0.30 m above it).

    Args:
        name: the MJCF model name (the namespace of the arm once attached to an arena).

    Example:
        >>> import numpy as np
        >>> from dm_control import mjcf
        >>> arm = build_sawyer("left")
        >>> physics = mjcf.Physics.from_mjcf_model(arm.mjcf_model)
        >>> physics.bind(arm.joints).qpos = arm.home_qpos
        >>> physics.forward()
        >>> ee = physics.bind(arm.end_effector_site).xpos  # [3], base frame = world here
        >>> bool(np.allclose(ee, [0.648, 0.0, 0.297], atol=1e-3))
        True
    """
    model = mjcf.RootElement(model=name)
    model.compiler.angle = "radian"  # joint ranges below are in radians
    base = model.worldbody.add("body", name="base")
    base.add(
        "inertial",
        mass=_SAWYER_BASE_MASS,
        pos=_SAWYER_BASE_COM,
        fullinertia=_SAWYER_BASE_FULLINERTIA,
    )
    base.add(
        "geom",
        name="base_visual",
        type="cylinder",
        size=_SAWYER_BASE_VISUAL_SIZE,
        pos=_SAWYER_BASE_VISUAL_POS,
        rgba=_SAWYER_HEAD_RGBA,
        contype=0,
        conaffinity=0,
    )

    joints, actuators, parent = [], [], base
    for index, link in enumerate(_SAWYER_LINKS):
        parent = body = _add_link(parent, link, _SAWYER_LINK_RGBA)
        joint = body.add(
            "joint",
            name=f"right_j{index}",
            type="hinge",
            axis=(0.0, 0.0, 1.0),
            range=link.joint_range,
            limited=True,
            damping=_SAWYER_JOINT_DAMPING,
            armature=_SAWYER_ARMATURE,
        )
        joints.append(joint)
        actuators.append(add_position_actuator(model, f"right_a{index}", joint, link))
        if index == 0:
            _add_link(body, _SAWYER_HEAD, _SAWYER_HEAD_RGBA)
    site = parent.add(
        "site",
        name=END_EFFECTOR_SITE_NAME,
        pos=_SAWYER_EE_POS,
        quat=_SAWYER_EE_QUAT,
        size=(0.01,),
        rgba=(0.0, 1.0, 0.0, 1.0),
    )
    return Arm(model, joints, actuators, site, SAWYER_HOME_QPOS)
