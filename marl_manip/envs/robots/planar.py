"""A planar 3-link arm for fast tests and cheap experiments (no published robot behind it).

Geometry (base frame: ``+x`` forward, ``+z`` up): a fixed pedestal puts the shoulder
:data:`_PLANAR_SHOULDER_HEIGHT` = 0.1 m above the base origin; three capsule links of lengths
0.30, 0.25 and 0.15 m follow, all hinged about the base's ``-y`` axis, so the arm moves in the
``x-z`` plane and a positive joint angle lifts the link beyond it (rotates ``+x`` towards ``+z``).
At ``q = 0`` the links lie along ``+x``. With ``phi_i = q_1 + ... + q_i`` the end effector
(the tip of link 3) is at::

    x = sum_i L_i cos(phi_i),   y = 0,   z = 0.1 + sum_i L_i sin(phi_i)

Home pose (:data:`PLANAR3_HOME_QPOS` = ``(1.25, -1.36, -0.67)`` rad): end effector at about
``(0.450, 0.000, 0.252)`` m, elbow bent (elbow up), last link pointing 45 degrees down.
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


class _PlanarLink(NamedTuple):
    length: float  # m, along the link's local +x
    radius: float  # capsule radius, m
    mass: float  # kg (inertia computed by MuJoCo from the capsule)
    joint_range: tuple[float, float]  # rad
    kp: float  # position-actuator stiffness, N m / rad
    kv: float  # position-actuator velocity gain, N m s / rad (about critical damping at home)
    force_limit: float  # |actuator torque| limit, N m


_PLANAR_LINKS: tuple[_PlanarLink, ...] = (
    _PlanarLink(0.30, 0.030, 1.0, (-1.5708, 1.5708), kp=300.0, kv=15.0, force_limit=40.0),
    _PlanarLink(0.25, 0.025, 0.6, (-2.5, 2.5), kp=200.0, kv=8.0, force_limit=20.0),
    _PlanarLink(0.15, 0.020, 0.3, (-2.0, 2.0), kp=100.0, kv=4.0, force_limit=10.0),
)
_PLANAR_SHOULDER_HEIGHT = 0.1  # m, shoulder axis above the base origin
_PLANAR_PEDESTAL_RADIUS = 0.04  # m, visual only
_PLANAR_AXIS = (0.0, -1.0, 0.0)  # positive angle rotates +x towards +z
_PLANAR_ARMATURE = 0.1  # kg m^2, every joint
_PLANAR_JOINT_DAMPING = 0.1  # N m s / rad, every joint
_PLANAR_RGBA = (0.2, 0.4, 0.8, 1.0)

PLANAR3_HOME_QPOS = (1.25, -1.36, -0.67)
"""Home configuration (rad): end effector at about ``(0.450, 0.000, 0.252)`` m in the base frame,
elbow bent at -1.36 rad, every joint at least 0.32 rad from its limits."""


def build_planar3(name: str = "planar3") -> Arm:
    """Build the planar 3-link arm (hinges about the base's ``-y``) as an :class:`Arm`.

    Links 0.30 / 0.25 / 0.15 m (capsule radii 0.03 / 0.025 / 0.02 m, masses 1.0 / 0.6 / 0.3 kg),
    joint ranges ``[-1.5708, 1.5708]``, ``[-2.5, 2.5]``, ``[-2.0, 2.0]`` rad, position actuators
    ``kp`` 300 / 200 / 100 N m/rad, ``kv`` 15 / 8 / 4 N m s/rad, ``forcerange`` ±40 / 20 / 10 N m,
    ``ctrlrange`` = joint range; joint damping 0.1, armature 0.1; ``compiler angle="radian"``.
    Every joint's effective inertia is at least its armature (0.1), so the explicit velocity gains
    are stable under MuJoCo's default Euler integrator for ``timestep < 2 * 0.1 / 15 = 0.013`` s.
    ``home_qpos`` = :data:`PLANAR3_HOME_QPOS` (end effector about 0.45 m in front
    of the base and 0.25 m above it).

    Args:
        name: the MJCF model name (the namespace of the arm once attached to an arena).

    Example:
        >>> from dm_control import mjcf
        >>> arm = build_planar3("right")
        >>> physics = mjcf.Physics.from_mjcf_model(arm.mjcf_model)
        >>> physics.bind(arm.joints).qpos = arm.home_qpos
        >>> physics.forward()
        >>> physics.bind(arm.end_effector_site).xpos.round(2)  # [3], base frame = world here
        array([0.45, 0.  , 0.25])
    """
    model = mjcf.RootElement(model=name)
    model.compiler.angle = "radian"  # joint ranges below are in radians
    model.worldbody.add(
        "geom",
        name="pedestal",
        type="capsule",
        size=(_PLANAR_PEDESTAL_RADIUS,),
        fromto=(0.0, 0.0, 0.0, 0.0, 0.0, _PLANAR_SHOULDER_HEIGHT),
        rgba=_PLANAR_RGBA,
        contype=0,
        conaffinity=0,
    )
    joints, actuators = [], []
    parent, pos = model.worldbody, (0.0, 0.0, _PLANAR_SHOULDER_HEIGHT)
    for index, link in enumerate(_PLANAR_LINKS):
        body = parent.add("body", name=f"link{index}", pos=pos)
        joint = body.add(
            "joint",
            name=f"joint{index}",
            type="hinge",
            axis=_PLANAR_AXIS,
            range=link.joint_range,
            limited=True,
            damping=_PLANAR_JOINT_DAMPING,
            armature=_PLANAR_ARMATURE,
        )
        body.add(
            "geom",
            name=f"link{index}",
            type="capsule",
            size=(link.radius,),
            fromto=(0.0, 0.0, 0.0, link.length, 0.0, 0.0),
            mass=link.mass,
            rgba=_PLANAR_RGBA,
            contype=LINK_CONTYPE,
            conaffinity=LINK_CONAFFINITY,
        )
        actuators.append(add_position_actuator(model, f"actuator{index}", joint, link))
        joints.append(joint)
        parent, pos = body, (link.length, 0.0, 0.0)
    site = parent.add(
        "site", name=END_EFFECTOR_SITE_NAME, pos=pos, size=(0.01,), rgba=(0.0, 1.0, 0.0, 1.0)
    )
    return Arm(model, joints, actuators, site, PLANAR3_HOME_QPOS)
