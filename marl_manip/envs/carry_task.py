"""The cooperative-carry task: episode initialisation, joint-increment dynamics, rewards, success.

:class:`CooperativeCarry` is a ``dm_control.composer.Task`` (run one episode at a time with
``composer.Environment``) whose logic is written batched in torch: the same methods drive the
natively batched TorchRL env (:class:`~marl_manip.envs.CooperativeCarryEnv`), which only adds many
physics instances around them. Shapes: ``B`` episodes, ``N`` robots, ``J`` joints per robot.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch
from dm_control import composer
from dm_control.composer.observation import observable
from dm_env import specs

from marl_manip.envs import rewards as rewards_lib
from marl_manip.envs.action_sets import increment_table
from marl_manip.envs.carry_config import OBSERVATIONS, TARGETS, CarryConfig
from marl_manip.envs.noise import standard_normal
from marl_manip.envs.scene import CarryScene, build_carry_scene, minimal_rotation

__all__ = ["CarryConfig", "CooperativeCarry", "OBSERVATIONS", "TARGETS"]


# The fixed target (paper: the state holds no target) and the box the random targets are drawn from:
# a rigid motion of the home grasp points about the object's centre. Rigid motions keep the object's
# shape, so a target that is reachable by the arms is one the object can actually take.
_FIXED_TARGET = {"translation": (0.05, 0.05, 0.12), "yaw": 0.3, "pitch": 0.0}
_FIXED_TARGET_PLANAR = {"translation": (0.03, 0.0, 0.06), "yaw": 0.0, "pitch": 0.1}
_RANDOM_TRANSLATION = (0.08, 0.08, 0.08)  # +- m per axis
_RANDOM_YAW = 0.3  # +- rad about z
_RANDOM_PITCH = 0.2  # +- rad about y


class CooperativeCarry(composer.Task):
    """N arms carry one object to a target position and posture (the seed paper's task).

    Args:
        config: a :class:`CarryConfig`.
        scene: a prebuilt scene (default: :func:`~marl_manip.envs.scene.build_carry_scene` of the
            config's robot, ``n_agents`` and dynamics).

    The composer hooks (``initialize_episode``, ``before_step``, ``after_step``, ``get_reward``,
    ``should_terminate_episode``) run one episode on one ``physics``; they call the batched methods
    :meth:`sample_initial_joints`, :meth:`sample_targets`, :meth:`next_joints` and :meth:`evaluate`
    with ``B = 1``. A composer action is ``int [N]``, one action index per robot.

    Example:
        >>> from dm_control import composer
        >>> task = CooperativeCarry(CarryConfig(robot="planar3"))
        >>> env = composer.Environment(task, time_limit=1.0, random_state=0)
        >>> ts = env.reset()
        >>> ts = env.step(np.zeros(2, dtype=np.int64))
        >>> ts.reward.shape, sorted(ts.observation)[:2]
        ((2,), ['end_effectors', 'joint_positions'])
    """

    def __init__(
        self, config: CarryConfig = CarryConfig(), scene: CarryScene | None = None
    ) -> None:
        self.config = config
        self.scene = scene or build_carry_scene(config.robot, config.n_agents, config.dynamics)
        n, j = self.scene.n_agents, self.scene.num_joints
        self.increments = increment_table(config.actions, j, config.action_joints)  # [A, J]
        self._moves = self.increments * (config.delta * config.dt)  # [A, J] rad per step
        self.home_qpos = torch.as_tensor(self.scene.home_qpos)  # [N, J]
        rng = torch.as_tensor(self.scene.joint_range)  # [N, J, 2]
        self.joint_low, self.joint_high = rng[..., 0], rng[..., 1]
        self.home_end_effectors = torch.as_tensor(self.scene.home_end_effectors)  # [N, 3]
        self._kappas = rewards_lib.check_kappas(config.kappas or [config.kappa / n] * n, n)
        self._fixed_target = self._rigid_motion(**self._fixed_target_params())  # [1, N, 3]
        if config.dynamics == "kinematic":
            self.set_timesteps(control_timestep=config.dt, physics_timestep=config.dt)
        else:
            self.set_timesteps(
                control_timestep=config.dt, physics_timestep=config.dt / config.substeps
            )
        # Per-episode state of the composer path (B = 1).
        self._generator = torch.Generator().manual_seed(0)
        self._targets = self._fixed_target.clone()
        self._command = self.home_qpos.unsqueeze(0).clone()
        self._indices: dict[str, np.ndarray] | None = None
        self._add_target_markers(n)
        self._observables = {
            "joint_positions": observable.Generic(
                lambda physics: physics.data.qpos[self._indices["qpos_adr"]].copy()
            ),
            "end_effectors": observable.Generic(
                lambda physics: self._end_effectors(physics)[0].numpy().reshape(-1)
            ),
            "targets": observable.Generic(lambda physics: self._targets[0].numpy().reshape(-1)),
        }
        for obs in self._observables.values():
            obs.enabled = True

    # ------------------------------------------------------------------ sizes
    @property
    def n_agents(self) -> int:
        return self.scene.n_agents

    @property
    def num_joints(self) -> int:
        return self.scene.num_joints

    @property
    def num_actions(self) -> int:
        return self.increments.shape[0]

    @property
    def joint_moves(self) -> torch.Tensor:
        """``[A, J]`` float64: each action's joint move in one step, ``increments * delta * dt``
        (rad)."""
        return self._moves

    @property
    def kappas(self) -> torch.Tensor:
        """``[N]`` float64: the per-robot RS-1 posture weights (``kappa / N`` each by default)."""
        return self._kappas

    @property
    def state_dim(self) -> int:
        """``N * (J + 3)``, plus ``N * 3`` target coordinates when ``target="random"``, plus
        ``2 N J`` servo entries when ``observation="servo"``."""
        n, j = self.n_agents, self.num_joints
        servo = 2 * n * j if self.config.observation == "servo" else 0
        return n * (j + 3) + (3 * n if self.config.target == "random" else 0) + servo

    @property
    def root_entity(self) -> composer.Arena:
        return self.scene.arena

    def to(self, device: torch.device | str) -> CooperativeCarry:
        """Move the tensors of the batched task logic to ``device`` (in place; returns ``self``).
        The methods below then compute there, given inputs and a ``torch.Generator`` there."""
        names = (
            "increments",
            "_moves",
            "home_qpos",
            "joint_low",
            "joint_high",
            "home_end_effectors",
        )
        for name in names:
            setattr(self, name, getattr(self, name).to(device))
        self._kappas, self._fixed_target = self._kappas.to(device), self._fixed_target.to(device)
        return self

    # ------------------------------------------------------------------ batched task logic
    def sample_initial_joints(self, batch: int, generator: torch.Generator) -> torch.Tensor:
        """``home + U(-init_noise, init_noise)``, clipped to the joint ranges: ``[batch, N, J]``
        float64."""
        u = torch.rand(
            (batch, self.n_agents, self.num_joints),
            generator=generator,
            dtype=torch.float64,
            device=generator.device,
        )
        q = self.home_qpos + self.config.init_noise * (2 * u - 1)
        return torch.minimum(torch.maximum(q, self.joint_low), self.joint_high)

    def sample_targets(self, batch: int, generator: torch.Generator) -> torch.Tensor:
        """Target end-effector positions ``[batch, N, 3]`` float64 (fixed, or a random rigid
        motion)."""
        if self.config.target == "fixed":
            return self._fixed_target.expand(batch, -1, -1).clone()
        u = torch.rand(
            (batch, 5), generator=generator, dtype=torch.float64, device=generator.device
        )
        u = 2 * u - 1
        trans = u[:, :3] * torch.tensor(_RANDOM_TRANSLATION, dtype=torch.float64, device=u.device)
        yaw, pitch = u[:, 3] * _RANDOM_YAW, u[:, 4] * _RANDOM_PITCH
        if self.scene.planar:
            # Arms in vertical planes through the centre: keep every grasp point in its arm's plane.
            trans[:, 1] = 0.0
            yaw = torch.zeros_like(yaw)
            if self.n_agents > 2:
                trans[:, 0] = 0.0
                pitch = torch.zeros_like(pitch)
        return self._rigid_motion(trans, yaw, pitch)

    def next_joints(
        self,
        q: torch.Tensor,
        actions: torch.Tensor,
        generator: torch.Generator,
        *,
        out: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The paper's dynamics ``q' = clip(q + Delta a * Delta t + eps, joint limits)``.

        Args:
            q: joints ``[B, N, J]`` float64.
            actions: action indices ``[B, N]`` int64 in ``[0, num_actions)``: on the CPU an
                index outside raises ``IndexError`` before anything is drawn or written; on other
                devices the caller validates them.
            generator: source of ``eps ~ N(0, noise_std^2)`` (``torch.randn``'s values).
            out: ``[B, N, J]`` float64 to write the result into (``q`` itself is allowed);
                default a new tensor.

        Returns:
            ``[B, N, J]`` float64 (``out`` when given).
        """
        cfg = self.config
        q = torch.add(q, torch.nn.functional.embedding(actions, self._moves), out=out)
        if cfg.noise_std > 0:
            q.add_(standard_normal(q.shape, generator).mul_(cfg.noise_std))
        return q.clamp_(self.joint_low, self.joint_high)

    def evaluate(
        self, ee: torch.Tensor, targets: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Rewards and success at end effectors ``ee [B, N, 3]`` for ``targets [B, N, 3]``.

        Returns:
            per-robot rewards ``[B, N]`` of the configured structure, and ``success``
            ``bool [B]``: every ``||p^k - p^k_target||_1 <= pos_tol`` and the posture angle
            ``<= ang_tol``.
        """
        cfg = self.config
        dist = rewards_lib.l1_distance(ee, targets)  # [B, N]
        angle = rewards_lib.object_rotation_angle(ee, targets)  # [B]
        rewards = rewards_lib.rewards_from_terms(
            cfg.reward, dist, angle, kappa=cfg.kappa, kappas=self._kappas
        )
        success = (dist <= cfg.pos_tol).all(-1) & (angle <= cfg.ang_tol)
        return rewards, success

    def state(
        self,
        q: torch.Tensor,
        ee: torch.Tensor,
        targets: torch.Tensor,
        command: torch.Tensor | None = None,
        qvel: torch.Tensor | None = None,
        *,
        out: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The common state ``s = (q^1..q^N, p^1..p^N[, targets][, servo])``: ``[B, state_dim]``,
        in ``q``'s dtype or written into ``out [B, state_dim]`` (any dtype: the parts are cast as
        copied).

        With ``observation="servo"``, ``servo = (q_ref - q, qvel * dt)`` (each ``[B, N * J]``) from
        the servo references ``command [B, N, J]`` and joint velocities ``qvel [B, N, J]`` (rad/s);
        ``None`` (the kinematic model, which has no servo) counts as ``q_ref = q``, ``qvel = 0``.
        """
        parts = [q, ee]
        if self.config.target == "random":
            parts.append(targets)
        if self.config.observation == "servo":
            parts.append(torch.zeros_like(q) if command is None else command - q)
            parts.append(torch.zeros_like(q) if qvel is None else qvel * self.config.dt)
        if out is None:
            out = q.new_empty((q.shape[0], self.state_dim))
        start = 0
        for part in parts:  # [B, N, J] or [B, N, 3], arm-major in s
            width = part.shape[1] * part.shape[2]
            out[:, start : start + width].view(part.shape).copy_(part)
            start += width
        return out

    def object_pose(self, ee: np.ndarray, out_pos: np.ndarray, out_quat: np.ndarray) -> None:
        """Object pose from the end effectors ``ee [N, 3]`` of one scene, written into
        ``out_pos [3]`` and ``out_quat [4]`` (wxyz): the centre of the grasp points, and the
        rotation taking the home grasp points onto the current ones (for a rod, the minimal
        rotation of its axis; for a plate, Kabsch) applied to the object's home orientation."""
        centre = ee.mean(0)
        home = self.scene.home_end_effectors
        if self.n_agents == 2:
            delta = minimal_rotation(home[0] - home[1], ee[0] - ee[1])
        else:
            h = (home - home.mean(0)).T @ (ee - centre)
            u, _, vt = np.linalg.svd(h)
            d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
            delta = np.zeros(4)
            mujoco.mju_mat2Quat(delta, (vt.T @ np.diag([1.0, 1.0, d]) @ u.T).reshape(-1))
        mujoco.mju_mulQuat(out_quat, delta, self.scene.object_home_quat)
        out_pos[:] = centre

    # ------------------------------------------------------------------ composer hooks (B = 1)
    def after_compile(self, physics, random_state) -> None:
        self._indices = self.scene.indices(physics)

    def initialize_episode(self, physics, random_state: np.random.RandomState) -> None:
        self._generator.manual_seed(int(random_state.randint(2**31 - 1)))
        q0 = self.sample_initial_joints(1, self._generator)
        self._targets = self.sample_targets(1, self._generator)
        self._command = q0
        self._write_joints(physics, q0[0])
        if self.config.dynamics == "dynamic":
            physics.data.ctrl[self._indices["actuator_ids"]] = q0[0].reshape(-1).numpy()
            self._place_free_object(physics)
        physics.forward()
        self._show_targets(physics)

    def action_spec(self, physics):
        return specs.BoundedArray(
            shape=(self.n_agents,),
            dtype=np.int64,
            minimum=0,
            maximum=self.num_actions - 1,
            name="\t".join(f"arm{k}" for k in range(self.n_agents)),
        )

    def get_reward_spec(self):
        return specs.Array(shape=(self.n_agents,), dtype=np.float64, name="rewards")

    def before_step(self, physics, action, random_state) -> None:
        action = torch.as_tensor(np.asarray(action, dtype=np.int64)).reshape(1, self.n_agents)
        if (action < 0).any() or (action >= self.num_actions).any():
            raise ValueError(f"actions must be in [0, {self.num_actions}), got {action.tolist()}")
        self._command = self.next_joints(self._command, action, self._generator)
        if self.config.dynamics == "dynamic":
            physics.data.ctrl[self._indices["actuator_ids"]] = self._command.reshape(-1).numpy()

    def after_step(self, physics, random_state) -> None:
        if self.config.dynamics == "kinematic":
            # The composer loop ran one physics step; the paper's state is the commanded joints.
            self._write_joints(physics, self._command[0])
            physics.data.qvel[:] = 0.0
            mujoco.mj_kinematics(physics.model.ptr, physics.data.ptr)
            pos, quat = physics.data.mocap_pos[0], physics.data.mocap_quat[0]
            self.object_pose(self._end_effectors(physics)[0].numpy(), pos, quat)

    def get_reward(self, physics) -> np.ndarray:
        return self.evaluate(self._end_effectors(physics), self._targets)[0][0].numpy()

    def should_terminate_episode(self, physics) -> bool:
        return bool(self.evaluate(self._end_effectors(physics), self._targets)[1][0])

    def get_discount(self, physics) -> float:
        # Success is a true terminal state (0); the time limit is a truncation (composer keeps 1).
        return 0.0 if self.should_terminate_episode(physics) else 1.0

    @property
    def task_observables(self):
        return self._observables

    # ------------------------------------------------------------------ helpers
    def _fixed_target_params(self) -> dict:
        params = _FIXED_TARGET_PLANAR if self.scene.planar else _FIXED_TARGET
        trans = torch.tensor([params["translation"]], dtype=torch.float64)
        if self.scene.planar and self.n_agents > 2:
            trans[:, 0] = 0.0
            return {
                "trans": trans,
                "yaw": torch.zeros(1, dtype=torch.float64),
                "pitch": torch.zeros(1, dtype=torch.float64),
            }
        return {
            "trans": trans,
            "yaw": torch.tensor([params["yaw"]], dtype=torch.float64),
            "pitch": torch.tensor([params["pitch"]], dtype=torch.float64),
        }

    def _rigid_motion(
        self, trans: torch.Tensor, yaw: torch.Tensor, pitch: torch.Tensor
    ) -> torch.Tensor:
        """Rotate the home grasp points about their centre (pitch about y, then yaw about z) and
        translate: ``trans [B, 3], yaw [B], pitch [B] -> [B, N, 3]``."""
        cy, sy, cp, sp = yaw.cos(), yaw.sin(), pitch.cos(), pitch.sin()
        zero, one = torch.zeros_like(yaw), torch.ones_like(yaw)
        rz = torch.stack([cy, -sy, zero, sy, cy, zero, zero, zero, one], -1).view(-1, 3, 3)
        ry = torch.stack([cp, zero, sp, zero, one, zero, -sp, zero, cp], -1).view(-1, 3, 3)
        centre = self.home_end_effectors.mean(0)
        rel = self.home_end_effectors - centre  # [N, 3]
        return centre + trans.unsqueeze(1) + rel @ (rz @ ry).transpose(-1, -2)

    def _write_joints(self, physics, q: torch.Tensor) -> None:
        physics.data.qpos[self._indices["qpos_adr"]] = q.reshape(-1).numpy()

    def _end_effectors(self, physics) -> torch.Tensor:
        sites = self._indices["ee_site_ids"]
        return torch.as_tensor(physics.data.site_xpos[sites].copy()).unsqueeze(0)  # [1, N, 3]

    def _place_free_object(self, physics) -> None:
        mujoco.mj_kinematics(physics.model.ptr, physics.data.ptr)
        adr = int(self._indices["object_qpos_adr"])
        pos, quat = np.zeros(3), np.zeros(4)
        self.object_pose(self._end_effectors(physics)[0].numpy(), pos, quat)
        physics.data.qpos[adr : adr + 3], physics.data.qpos[adr + 3 : adr + 7] = pos, quat

    def _add_target_markers(self, n: int) -> None:
        worldbody = self.scene.arena.mjcf_model.worldbody
        # A non-zero initial pos matters: MuJoCo treats a site at its body's origin as "same frame"
        # and then ignores later edits of its position.
        self._target_sites = [
            worldbody.add(
                "site",
                name=f"target{k}",
                pos=self._fixed_target[0, k].numpy(),
                size=(0.03,),
                rgba=(0.1, 0.9, 0.2, 0.6),
                group=0,
            )
            for k in range(n)
        ]

    @property
    def target_sites(self) -> list:
        """The visual target markers, one site per robot (positions set per episode)."""
        return self._target_sites

    def _show_targets(self, physics) -> None:
        physics.bind(self._target_sites).pos = self._targets[0].numpy()
