"""The MuJoCo Menagerie Sawyer (meshes and all), loaded from a local checkout; nothing downloads.

Where it looks, in order (:func:`menagerie_search_dirs`):

1. ``$MENAGERIE_ROOT`` (when set), a clone of https://github.com/google-deepmind/mujoco_menagerie;
2. ``$XDG_CACHE_HOME/mujoco_menagerie`` (``XDG_CACHE_HOME`` defaults to ``~/.cache``);
3. ``~/.cache/robot_descriptions/mujoco_menagerie`` (where the ``robot_descriptions`` package
   keeps its clone).

The first directory holding :data:`MENAGERIE_SAWYER_XML` wins. To get one::

    git clone https://github.com/google-deepmind/mujoco_menagerie
    export MENAGERIE_ROOT=$PWD/mujoco_menagerie

The Menagerie model has the same kinematics as the built-in ``sawyer.py`` arm (whose numbers come
from this very file), so it shares :data:`~marl_manip.envs.robots.sawyer.SAWYER_HOME_QPOS`.
Changes made to the loaded model, so it has the common :class:`Arm` interface: its model name is
set to ``name``; an ``end_effector`` site is added at Menagerie's ``attachment_site`` (the flange)
unless one exists; its keyframes are removed (their ``qpos`` would not fit an arena holding two
arms); its ``collision`` geom class gets the common collision convention
(``contype=1, conaffinity=0``, see ``base.py``). Left as Menagerie has them: its
``<option integrator="implicit"/>`` (attaching the arm sets the arena's integrator to implicit,
or raises if the arena chose another), its ``compiler angle="radian"``, its light, its
``frictionloss`` and its ``general`` servo actuators (``biasprm = (0, -kp, -kv)``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from dm_control import mjcf

from marl_manip.envs.robots.base import (
    END_EFFECTOR_SITE_NAME,
    LINK_CONAFFINITY,
    LINK_CONTYPE,
    Arm,
)
from marl_manip.envs.robots.sawyer import SAWYER_HOME_QPOS

MENAGERIE_ROOT_ENV = "MENAGERIE_ROOT"
"""Environment variable naming a mujoco_menagerie checkout."""
MENAGERIE_SAWYER_XML = Path("rethink_robotics_sawyer") / "sawyer.xml"
"""The Sawyer model, relative to a mujoco_menagerie checkout."""

_SAWYER_JOINT_NAMES = tuple(f"right_j{i}" for i in range(7))
_SAWYER_FLANGE_BODY = "right_l6"
_SAWYER_FLANGE_SITE = "attachment_site"
_SAWYER_COLLISION_CLASS = "collision"


def menagerie_search_dirs(environ: Mapping[str, str] | None = None) -> list[Path]:
    """The candidate mujoco_menagerie checkouts, in search order (they need not exist).

    Args:
        environ: the environment to read ``MENAGERIE_ROOT``, ``XDG_CACHE_HOME`` and ``HOME``
            from; defaults to ``os.environ``.

    Example:
        >>> dirs = menagerie_search_dirs({"MENAGERIE_ROOT": "/opt/menagerie", "HOME": "/home/me"})
        >>> [str(d) for d in dirs]  # doctest: +NORMALIZE_WHITESPACE
        ['/opt/menagerie', '/home/me/.cache/mujoco_menagerie',
         '/home/me/.cache/robot_descriptions/mujoco_menagerie']
    """
    environ = os.environ if environ is None else environ
    home = Path(environ["HOME"]) if environ.get("HOME") else Path.home()
    cache = Path(environ["XDG_CACHE_HOME"]) if environ.get("XDG_CACHE_HOME") else home / ".cache"
    dirs = []
    if environ.get(MENAGERIE_ROOT_ENV):
        dirs.append(Path(environ[MENAGERIE_ROOT_ENV]).expanduser())
    dirs.append(cache / "mujoco_menagerie")
    dirs.append(home / ".cache" / "robot_descriptions" / "mujoco_menagerie")
    return list(dict.fromkeys(dirs))  # drop duplicates (XDG_CACHE_HOME unset), keep order


def find_menagerie_sawyer_xml(environ: Mapping[str, str] | None = None) -> Path:
    """The first ``rethink_robotics_sawyer/sawyer.xml`` found in :func:`menagerie_search_dirs`.

    Raises:
        FileNotFoundError: none of the candidates holds it; the message lists every path tried
            and how to get a checkout.
    """
    tried = [root / MENAGERIE_SAWYER_XML for root in menagerie_search_dirs(environ)]
    for path in tried:
        if path.is_file():
            return path
    looked = "\n".join(f"  {path}" for path in tried)
    raise FileNotFoundError(
        f"robot='sawyer_menagerie' needs a local MuJoCo Menagerie checkout; looked for "
        f"{MENAGERIE_SAWYER_XML} at:\n{looked}\nGet one with\n"
        f"  git clone https://github.com/google-deepmind/mujoco_menagerie\n"
        f"and set {MENAGERIE_ROOT_ENV} to the cloned directory "
        f"(or use robot='sawyer', the built-in model that needs no download)."
    )


def build_menagerie_sawyer(name: str = "sawyer", xml_path: str | os.PathLike | None = None) -> Arm:
    """Load the Menagerie Sawyer with ``mjcf.from_path`` and wrap it as an :class:`Arm`.

    Args:
        name: the MJCF model name (the namespace of the arm once attached to an arena).
        xml_path: the ``sawyer.xml`` to load; default :func:`find_menagerie_sawyer_xml`.

    Raises:
        FileNotFoundError: no checkout was found (see :func:`find_menagerie_sawyer_xml`).
        ValueError: the file lacks a joint ``right_j0 .. right_j6`` or an actuator for one.
    """
    path = Path(xml_path) if xml_path is not None else find_menagerie_sawyer_xml()
    model = mjcf.from_path(str(path))
    model.model = name
    for key in model.find_all("key"):
        key.remove()
    collision = model.find("default", _SAWYER_COLLISION_CLASS)
    if collision is not None:
        collision.geom.contype = LINK_CONTYPE
        collision.geom.conaffinity = LINK_CONAFFINITY

    joints = []
    for joint_name in _SAWYER_JOINT_NAMES:
        joint = model.find("joint", joint_name)
        if joint is None:
            raise ValueError(f"{path} has no joint {joint_name!r}; expected {_SAWYER_JOINT_NAMES}")
        joints.append(joint)
    by_joint = {id(actuator.joint): actuator for actuator in model.find_all("actuator")}
    missing = [joint.name for joint in joints if id(joint) not in by_joint]
    if missing:
        raise ValueError(f"{path} has no actuator for joints {missing}")
    actuators = [by_joint[id(joint)] for joint in joints]

    site = model.find("site", END_EFFECTOR_SITE_NAME)
    if site is None:
        flange = model.find("site", _SAWYER_FLANGE_SITE)
        body = model.find("body", _SAWYER_FLANGE_BODY)
        if body is None:
            raise ValueError(f"{path} has no body {_SAWYER_FLANGE_BODY!r} for the end effector")
        pos, quat = (flange.pos, flange.quat) if flange is not None else ((0, 0, 0), (1, 0, 0, 0))
        site = body.add("site", name=END_EFFECTOR_SITE_NAME, pos=pos, quat=quat)
    return Arm(model, joints, actuators, site, SAWYER_HOME_QPOS)
