"""The cooperative-carry scene: an arena, N arms placed around the workspace and the carried object.

Layout: arm ``k`` sits on the floor at angle ``theta_k = pi + 2 pi k / N`` around the origin, facing
the origin, at the radius that puts its home end effector :data:`_GRASP_RADIUS` from the centre.
With two arms they face each other along ``x``; with three or more they stand around the object.
The object spans the home end effectors: a rod (capsule) for two arms, a plate (cylinder) for more.

In ``kinematic`` scenes the object is a mocap body (no degrees of freedom: its pose is computed from
the end effectors); in ``dynamic`` scenes it is a free body held by each end effector through a weld
equality constraint, with contacts on.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
from dm_control import composer, mjcf

from marl_manip.envs.carry_config import DYNAMICS
from marl_manip.envs.robots import Arm, make_arm

__all__ = [
    "CarryArena",
    "CarriedObject",
    "CarryScene",
    "build_carry_scene",
    "minimal_rotation",
    "DYNAMICS",
]

# Distance (m) from the workspace centre to each home end effector, per robot kind.
_GRASP_RADIUS = {"sawyer": 0.2, "sawyer_menagerie": 0.2, "planar3": 0.15}
_OBJECT_THICKNESS = 0.02  # rod radius / plate half-thickness, m
_OBJECT_MASS = 0.5  # kg
_OBJECT_RGBA = (0.9, 0.6, 0.1, 1.0)
_WELD_SOLREF = (0.02, 1.0)


class CarryArena(composer.Arena):
    """Floor, lights and a camera named ``workspace`` that frames the centre of the scene."""

    def _build(self, name: str = "carry_arena") -> None:
        super()._build(name=name)
        root = self._mjcf_root
        root.option.noslip_iterations = 0  # no frictional grasping here: welds hold the object
        root.visual.quality.offsamples = 0  # fast offscreen rendering on CPU
        root.visual.quality.shadowsize = 0
        checker = root.asset.add(
            "texture",
            name="grid",
            type="2d",
            builtin="checker",
            width=256,
            height=256,
            rgb1=(0.32, 0.36, 0.4),
            rgb2=(0.25, 0.28, 0.32),
        )
        root.asset.add(
            "texture",
            name="sky",
            type="skybox",
            builtin="gradient",
            width=64,
            height=64,
            rgb1=(0.45, 0.55, 0.65),
            rgb2=(0.1, 0.1, 0.12),
        )
        grid = root.asset.add("material", name="grid", texture=checker, texrepeat=(8, 8))
        root.worldbody.add(
            "geom",
            name="floor",
            type="plane",
            size=(4, 4, 0.1),
            material=grid,
            contype=1,
            conaffinity=1,
        )
        root.worldbody.add("light", name="top", pos=(0, 0, 3), dir=(0, 0, -1), castshadow=False)
        root.worldbody.add(
            "light", name="fill", pos=(2, -2, 2.5), dir=(-1, 1, -1), castshadow=False
        )
        self._camera = root.worldbody.add("camera", name="workspace", pos=(0, -2, 1.5))

    def frame_workspace(self, centre: np.ndarray, extent: float) -> None:
        """Point the ``workspace`` camera at ``centre`` from the front, far enough to see
        ``extent`` m."""
        distance = 1.05 * extent + 0.3
        eye = np.array([centre[0], centre[1] - distance, centre[2] + 0.6 * distance])
        z = eye - centre
        z /= np.linalg.norm(z)
        x = np.array([1.0, 0.0, 0.0])
        y = np.cross(z, x)
        self._camera.pos = eye
        self._camera.xyaxes = np.concatenate([x, y])


class CarriedObject(composer.Entity):
    """The carried object: a rod between two grasp points, or a plate under three or more.

    Args:
        n_grasps: number of arms holding it.
        span: rod length, or plate radius (m).
    """

    def _build(self, n_grasps: int, span: float) -> None:
        self._mjcf_root = mjcf.RootElement(model="object")
        body = self._mjcf_root.worldbody.add("body", name="body")
        if n_grasps == 2:
            # A capsule along the body's x axis, which the scene aligns with p^1 - p^2.
            half = span / 2
            body.add(
                "geom",
                name="rod",
                type="capsule",
                fromto=(-half, 0, 0, half, 0, 0),
                size=(_OBJECT_THICKNESS,),
                mass=_OBJECT_MASS,
                rgba=_OBJECT_RGBA,
            )
        else:
            body.add(
                "geom",
                name="plate",
                type="cylinder",
                size=(span, _OBJECT_THICKNESS),
                mass=_OBJECT_MASS,
                rgba=_OBJECT_RGBA,
            )
        self._body = body

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        return self._mjcf_root

    @property
    def body(self) -> mjcf.Element:
        return self._body


@dataclasses.dataclass
class CarryScene:
    """A built scene and the indices the env needs.

    Attributes:
        arena, arms, carried: the entities.
        dynamics: ``"kinematic"`` or ``"dynamic"``.
        home_end_effectors: ``[N, 3]`` end-effector positions (world) at every arm's ``home_qpos``.
        object_home_pos / object_home_quat: object pose at home (``[3]``, ``[4]`` wxyz).
        planar: whether the arms move in vertical planes only.
    """

    arena: CarryArena
    arms: list[Arm]
    carried: CarriedObject
    object_frame: mjcf.Element
    dynamics: str
    robot: str
    home_end_effectors: np.ndarray
    object_home_pos: np.ndarray
    object_home_quat: np.ndarray

    @property
    def n_agents(self) -> int:
        return len(self.arms)

    @property
    def num_joints(self) -> int:
        return self.arms[0].num_joints

    @property
    def planar(self) -> bool:
        return self.robot == "planar3"

    @property
    def home_qpos(self) -> np.ndarray:
        """``[N, J]``."""
        return np.stack([arm.home_qpos for arm in self.arms])

    @property
    def joint_range(self) -> np.ndarray:
        """``[N, J, 2]``."""
        return np.stack([arm.joint_range for arm in self.arms])

    def compile(self) -> mjcf.Physics:
        return mjcf.Physics.from_mjcf_model(self.arena.mjcf_model)

    def indices(self, physics: mjcf.Physics) -> dict[str, np.ndarray]:
        """qpos/dof addresses of the arm joints, actuator ids, end-effector site ids (robot-major),
        and the object's free-joint qpos address (``-1`` when it has none)."""
        joints = [j for arm in self.arms for j in arm.joints]
        bound = physics.bind(joints)
        sites = physics.bind([arm.end_effector_site for arm in self.arms])
        acts = physics.bind([a for arm in self.arms for a in arm.actuators])
        free = self.object_frame.freejoint
        return {
            "qpos_adr": np.asarray(bound.qposadr, dtype=np.int64).reshape(-1),
            "dof_adr": np.asarray(bound.dofadr, dtype=np.int64).reshape(-1),
            "actuator_ids": np.asarray(acts.element_id, dtype=np.int64).reshape(-1),
            "ee_site_ids": np.asarray(sites.element_id, dtype=np.int64).reshape(-1),
            "object_qpos_adr": np.array(
                -1 if free is None else physics.bind(free).qposadr.item(), dtype=np.int64
            ),
            "object_body_id": np.array(physics.bind(self.carried.body).element_id, dtype=np.int64),
        }


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def minimal_rotation(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Unit quaternion (wxyz) of the smallest rotation taking direction ``u [3]`` onto ``v [3]``."""
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    w = 1.0 + float(u @ v)
    if w < 1e-9:  # opposite directions: half a turn about any axis normal to u
        axis = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
        return np.concatenate([[0.0], axis / np.linalg.norm(axis)])
    q = np.concatenate([[w], np.cross(u, v)])
    return q / np.linalg.norm(q)


def _home_reach(robot: str) -> np.ndarray:
    """End-effector position in the arm's base frame at ``home_qpos`` ``[3]``."""
    arm = make_arm(robot, name="probe")
    physics = mjcf.Physics.from_mjcf_model(arm.mjcf_model)
    physics.bind(arm.joints).qpos = arm.home_qpos
    mujoco.mj_kinematics(physics.model.ptr, physics.data.ptr)
    return np.array(physics.bind(arm.end_effector_site).xpos)


def build_carry_scene(
    robot: str = "sawyer", n_agents: int = 2, dynamics: str = "kinematic"
) -> CarryScene:
    """Compose the arena, ``n_agents`` arms of kind ``robot`` and the carried object.

    Raises:
        ValueError: ``n_agents < 2``, an unknown ``dynamics``, or an unknown ``robot`` (from
            :func:`~marl_manip.envs.robots.make_arm`).
    """
    if n_agents < 2:
        raise ValueError(
            f"n_agents must be >= 2 (a cooperative carry needs two arms), got {n_agents}"
        )
    if dynamics not in DYNAMICS:
        raise ValueError(f"unknown dynamics {dynamics!r}; expected one of {DYNAMICS}")
    arms = [make_arm(robot, name=f"arm{k}") for k in range(n_agents)]
    reach = _home_reach(robot)
    radius = reach[0] + _GRASP_RADIUS.get(robot, 0.2)
    arena = CarryArena()
    for k, arm in enumerate(arms):
        theta = np.pi + 2 * np.pi * k / n_agents
        site = arena.mjcf_model.worldbody.add(
            "site",
            name=f"mount{k}",
            pos=(radius * np.cos(theta), radius * np.sin(theta), 0.0),
            quat=_yaw_quat(theta + np.pi),
            size=(0.01,),
            group=5,
        )
        arena.attach(arm, site)

    # Grasp points at home, from forward kinematics of the assembled arms.
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    for arm in arms:
        physics.bind(arm.joints).qpos = arm.home_qpos
    mujoco.mj_kinematics(physics.model.ptr, physics.data.ptr)
    home_ee = np.array(physics.bind([arm.end_effector_site for arm in arms]).xpos).reshape(
        n_agents, 3
    )
    centre = home_ee.mean(0)
    if n_agents == 2:
        span = float(np.linalg.norm(home_ee[0] - home_ee[1]))
        quat = minimal_rotation(np.array([1.0, 0.0, 0.0]), home_ee[0] - home_ee[1])
    else:
        span = float(np.linalg.norm(home_ee - centre, axis=1).max())
        quat = np.array([1.0, 0.0, 0.0, 0.0])
    carried = CarriedObject(n_grasps=n_agents, span=span)
    if dynamics == "kinematic":
        frame = arena.attach(carried)
        frame.mocap = "true"
        frame.pos, frame.quat = centre, quat
    else:
        frame = arena.add_free_entity(carried)
        frame.pos, frame.quat = centre, quat
        _weld_to_end_effectors(arena, arms, carried, physics, centre, quat)
    arena.frame_workspace(centre, extent=2 * radius)
    return CarryScene(
        arena=arena,
        arms=arms,
        carried=carried,
        object_frame=frame,
        dynamics=dynamics,
        robot=robot,
        home_end_effectors=home_ee,
        object_home_pos=centre,
        object_home_quat=quat,
    )


def _weld_to_end_effectors(arena, arms, carried, physics, centre, quat) -> None:
    """One weld per arm between the end effector's body and the object at the home relative pose."""
    obj_rot = np.zeros(9)
    mujoco.mju_quat2Mat(obj_rot, quat)
    obj_rot = obj_rot.reshape(3, 3)
    for arm in arms:
        ee_body = arm.end_effector_site.parent
        b = physics.bind(ee_body)
        body_rot = np.array(b.xmat).reshape(3, 3)
        # Pose of the object relative to the end-effector body (MuJoCo's weld `relpose`: body2
        # in body1).
        rel_pos = body_rot.T @ (centre - np.array(b.xpos))
        rel_quat = np.zeros(4)
        mujoco.mju_mat2Quat(rel_quat, (body_rot.T @ obj_rot).reshape(-1))
        arena.mjcf_model.equality.add(
            "weld",
            body1=ee_body,
            body2=carried.body,
            relpose=np.concatenate([rel_pos, rel_quat]),
            solref=_WELD_SOLREF,
        )
        # The rod's end sits in the gripper: the hand's last two links must not push it off.
        for body in (ee_body, ee_body.parent):
            if body.tag == "body":
                arena.mjcf_model.contact.add("exclude", body1=body, body2=carried.body)
