"""The common interface of every robot arm entity: joints, actuators, end-effector site.

An :class:`Arm` wraps an already-built MJCF model (the builders live in ``sawyer.py``,
``planar.py`` and ``menagerie.py``) and exposes, in base-to-tip order, its hinge joints, one
position actuator per joint, the joint ranges and a nominal ``home_qpos``.

Frame convention shared by all arms: the arm's base frame is its model's worldbody origin,
``+z`` is up and the arm faces ``+x`` (at ``home_qpos`` the end effector is in front of the
base, along ``+x``).

Collision convention (all arms): link geoms have ``contype=1, conaffinity=0``
(:data:`LINK_CONTYPE`, :data:`LINK_CONAFFINITY`). MuJoCo makes a contact between two geoms when
``(contype_a & conaffinity_b) or (contype_b & conaffinity_a)``, so an arm link touches the floor
and the carried object (default ``contype=conaffinity=1``), but never another arm link, of the same
arm or of the other arm. Purely visual geoms have ``contype=conaffinity=0``.

Angles: every arm model sets ``compiler angle="radian"`` (as Menagerie and ``composer.Arena``
do). Attaching one to an arena whose compiler says ``angle="degree"`` raises ``ValueError``
(``Conflicting values for attribute `angle```); an arena that leaves it unset becomes radian.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from dm_control import composer, mjcf
from dm_control.composer.observation import observable

LINK_CONTYPE = 1
"""``contype`` of every arm link geom (see the module docstring)."""
LINK_CONAFFINITY = 0
"""``conaffinity`` of every arm link geom: 0, so arm links never collide with arm links."""

END_EFFECTOR_SITE_NAME = "end_effector"
"""Name of the end-effector site inside every arm model."""


def add_position_actuator(
    model: mjcf.RootElement, name: str, joint: mjcf.Element, link
) -> mjcf.Element:
    """Adds the position actuator ``name`` driving ``joint`` with ``link``'s gains and limits.

    ``link`` has ``kp`` (N m / rad), ``kv`` (N m s / rad), ``joint_range`` (the control range,
    rad) and ``force_limit`` (N m, the symmetric torque limit).
    """
    return model.actuator.add(
        "position",
        name=name,
        joint=joint,
        kp=link.kp,
        kv=link.kv,
        ctrlrange=link.joint_range,
        ctrllimited=True,
        forcerange=(-link.force_limit, link.force_limit),
        forcelimited=True,
    )


class ArmObservables(composer.Observables):
    """Proprioception every arm provides: joint positions/velocities and end-effector position.

    Shapes (per arm, unbatched): ``joints_pos [J]``, ``joints_vel [J]``,
    ``end_effector_pos [3]`` (world frame, metres).
    """

    @composer.observable
    def joints_pos(self):
        return observable.MJCFFeature("qpos", self._entity.joints)

    @composer.observable
    def joints_vel(self):
        return observable.MJCFFeature("qvel", self._entity.joints)

    @composer.observable
    def end_effector_pos(self):
        return observable.MJCFFeature("xpos", self._entity.end_effector_site)


class Arm(composer.Entity):
    """A serial robot arm: ``J`` hinge joints, ``J`` position actuators and an end-effector site.

    Args:
        mjcf_model: the arm's ``mjcf.RootElement``; its ``model`` attribute is the entity name
            (used by ``mjcf`` to namespace the arm when it is attached to an arena).
        joints: the ``J`` hinge joints, base to tip.
        actuators: the ``J`` position actuators, ``actuators[i]`` drives ``joints[i]``.
        end_effector_site: the site whose position is the end-effector position.
        home_qpos: ``[J]`` nominal configuration, radians, inside the joint ranges.

    Raises:
        ValueError: if the lists have different lengths, an actuator drives the wrong joint, a
            joint is not a limited hinge, or ``home_qpos`` has the wrong shape or lies outside the
            joint ranges.

    Example:
        >>> import numpy as np
        >>> from dm_control import mjcf
        >>> from marl_manip.envs.robots import make_arm
        >>> arm = make_arm("planar3", name="left")
        >>> arm.num_joints, arm.joint_range.shape, arm.home_qpos.shape
        (3, (3, 2), (3,))
        >>> physics = mjcf.Physics.from_mjcf_model(arm.mjcf_model)
        >>> physics.bind(arm.joints).qpos = arm.home_qpos
        >>> physics.forward()
        >>> physics.bind(arm.end_effector_site).xpos.shape  # world frame, [3]
        (3,)
    """

    def _build(
        self,
        mjcf_model: mjcf.RootElement,
        joints: Sequence[mjcf.Element],
        actuators: Sequence[mjcf.Element],
        end_effector_site: mjcf.Element,
        home_qpos: Sequence[float],
    ) -> None:
        joints, actuators = list(joints), list(actuators)
        if len(joints) == 0 or len(joints) != len(actuators):
            raise ValueError(
                f"an Arm needs one actuator per joint and at least one joint; "
                f"got {len(joints)} joints and {len(actuators)} actuators"
            )
        for i, (joint, actuator) in enumerate(zip(joints, actuators, strict=True)):
            if joint.type not in (None, "hinge"):
                raise ValueError(f"joint {i} ({joint.name!r}) is {joint.type!r}; expected 'hinge'")
            if joint.range is None:
                raise ValueError(
                    f"joint {i} ({joint.name!r}) has no range; expected a limited joint"
                )
            if actuator.joint is not joint:
                driven = getattr(actuator.joint, "name", actuator.joint)
                raise ValueError(
                    f"actuator {i} ({actuator.name!r}) drives {driven!r}; expected {joint.name!r}"
                )
        self._mjcf_model = mjcf_model
        self._joints = joints
        self._actuators = actuators
        self._end_effector_site = end_effector_site
        self._joint_range = np.array([joint.range for joint in joints], dtype=np.float64)
        home = np.asarray(home_qpos, dtype=np.float64)
        if home.shape != (len(joints),):
            raise ValueError(f"home_qpos has shape {home.shape}; expected ({len(joints)},)")
        lo, hi = self._joint_range[:, 0], self._joint_range[:, 1]
        if not np.all((lo <= home) & (home <= hi)):
            raise ValueError(
                f"home_qpos {home.tolist()} is outside the joint ranges "
                f"{self._joint_range.tolist()}"
            )
        self._home_qpos = home
        self._home_qpos.setflags(write=False)
        self._joint_range.setflags(write=False)

    def _build_observables(self) -> ArmObservables:
        return ArmObservables(self)

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        """The arm's MJCF root; its ``model`` name is the ``name`` the arm was built with."""
        return self._mjcf_model

    @property
    def joints(self) -> list[mjcf.Element]:
        """The ``J`` hinge joints, base to tip."""
        return list(self._joints)

    @property
    def actuators(self) -> list[mjcf.Element]:
        """The ``J`` position actuators; ``actuators[i]`` drives ``joints[i]``."""
        return list(self._actuators)

    @property
    def end_effector_site(self) -> mjcf.Element:
        """The site named ``end_effector`` whose position is the end-effector position."""
        return self._end_effector_site

    @property
    def joint_range(self) -> np.ndarray:
        """``[J, 2]`` float64 joint limits ``(low, high)``, radians (read-only)."""
        return self._joint_range

    @property
    def home_qpos(self) -> np.ndarray:
        """``[J]`` float64 nominal configuration inside :attr:`joint_range` (read-only)."""
        return self._home_qpos

    @property
    def num_joints(self) -> int:
        """``J``, the number of joints (and actuators)."""
        return len(self._joints)
