"""Robot arm entities for the cooperative-carry task, built by :func:`make_arm`.

Kinds (:data:`ARM_KINDS`):

- ``"sawyer"``: built-in Rethink Sawyer, 7 joints, Menagerie's kinematics and inertias, primitive
  geometry (``sawyer.py``).
- ``"sawyer_menagerie"``: the Menagerie Sawyer with its meshes, from a local checkout
  (``menagerie.py``; raises ``FileNotFoundError`` when there is none).
- ``"planar3"``: a planar 3-link arm moving in its base's ``x-z`` plane (``planar.py``).

Every arm is an :class:`Arm` whose base frame is its model's worldbody origin and which faces
``+x``. Attach one with ``arena.attach(arm, site)``.

Example:
    >>> from dm_control import mjcf
    >>> from marl_manip.envs.robots import make_arm
    >>> arena = mjcf.RootElement(model="arena")
    >>> for name, x in (("left", -0.5), ("right", 0.5)):
    ...     site = arena.worldbody.add("site", name=f"{name}_base", pos=(x, 0, 0))
    ...     _ = site.attach(make_arm("planar3", name).mjcf_model)
    >>> physics = mjcf.Physics.from_mjcf_model(arena)
    >>> physics.model.njnt, physics.model.nu
    (6, 6)
"""

from __future__ import annotations

from collections.abc import Callable

from marl_manip.envs.carry_config import ARM_KINDS
from marl_manip.envs.robots.base import (
    END_EFFECTOR_SITE_NAME,
    LINK_CONAFFINITY,
    LINK_CONTYPE,
    Arm,
    ArmObservables,
)
from marl_manip.envs.robots.menagerie import (
    build_menagerie_sawyer,
    find_menagerie_sawyer_xml,
    menagerie_search_dirs,
)
from marl_manip.envs.robots.planar import PLANAR3_HOME_QPOS, build_planar3
from marl_manip.envs.robots.sawyer import SAWYER_HOME_QPOS, build_sawyer

_BUILDERS: dict[str, Callable[[str], Arm]] = dict(
    zip(ARM_KINDS, (build_sawyer, build_menagerie_sawyer, build_planar3), strict=True)
)  # in ARM_KINDS' order


def make_arm(kind: str, name: str) -> Arm:
    """Build an arm entity of the given kind whose MJCF model is called ``name``.

    Args:
        kind: one of :data:`ARM_KINDS` (``"sawyer"``, ``"sawyer_menagerie"``, ``"planar3"``).
        name: the model name; two arms in one arena need distinct names.

    Raises:
        ValueError: unknown ``kind`` (the message lists the valid kinds).
        TypeError: ``name`` is not a non-empty string.
        FileNotFoundError: ``kind="sawyer_menagerie"`` and no Menagerie checkout was found.

    Example:
        >>> arm = make_arm("sawyer", "left")
        >>> arm.num_joints, arm.mjcf_model.model
        (7, 'left')
    """
    if kind not in _BUILDERS:
        raise ValueError(f"unknown arm kind {kind!r}; expected one of {ARM_KINDS}")
    if not isinstance(name, str) or not name:
        raise TypeError(f"arm name must be a non-empty str; got {name!r}")
    return _BUILDERS[kind](name)


__all__ = [
    "ARM_KINDS",
    "END_EFFECTOR_SITE_NAME",
    "LINK_CONAFFINITY",
    "LINK_CONTYPE",
    "PLANAR3_HOME_QPOS",
    "SAWYER_HOME_QPOS",
    "Arm",
    "ArmObservables",
    "build_menagerie_sawyer",
    "build_planar3",
    "build_sawyer",
    "find_menagerie_sawyer_xml",
    "make_arm",
    "menagerie_search_dirs",
]
