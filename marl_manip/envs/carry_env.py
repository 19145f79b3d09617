"""``CooperativeCarryEnv``: the cooperative-carry task as a natively batched TorchRL multi-agent
env.

Layout (TorchRL's multi-agent convention, as ``VmasEnv``): a group ``"agents"`` of size ``N`` holds
the per-robot entries, the shared ``done`` sits at the root and is repeated under the group so that
per-agent losses (TorchRL's ``DQNLoss`` with ``set_keys``,
:class:`~marl_manip.losses.IndependentQLoss`) find it where they look. With ``B = num_envs``:

=============================  =========================  ==========================================
key                            shape, dtype               meaning
=============================  =========================  ==========================================
``("agents", "observation")``  ``[B, N, state_dim + N]``  common state ``s`` + one-hot agent index
                               f32
``"state"``                    ``[B, state_dim]`` f32     ``s = (q^1..q^N, p^1..p^N[, targets])``;
                                                          ``observation="servo"`` appends the servo
                                                          lag ``q_ref - q`` and ``qvel * dt``
``("agents", "action")``       ``[B, N]`` int64           action index per robot (Categorical)
``("agents", "reward")``       ``[B, N, 1]`` f32          ``r^k`` (RS-1 or RS-2)
``"system_reward"``            ``[B, 1]`` f32             ``sum_k r^k`` (Figure 2's y-axis)
``"success"``                  ``[B, 1]`` bool            target position and posture reached
``"physics_failure"``          ``[B, 1]`` bool            MuJoCo diverged (dynamic mode; truncates)
``"done"``                     ``[B, 1]`` bool            root; the same ``[B, N, 1]`` in
                                                          ``"agents"``
``"terminated"``               ``[B, 1]`` bool            as ``"done"``
``"truncated"``                ``[B, 1]`` bool            as ``"done"``
=============================  =========================  ==========================================

Success terminates an episode; the horizon truncates it, and so does a physics failure (the instance
keeps its last valid state, so the failure earns nothing and losses bootstrap from a finite state).
Partial resets follow TorchRL's ``"_reset"`` masks (root or group level).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import _update_during_reset

from marl_manip.checks import is_int
from marl_manip.envs.batched_physics import BatchedPhysics
from marl_manip.envs.carry_task import CarryConfig, CooperativeCarry
from marl_manip.envs.fused_step import (
    FusedDynamicStep,
    FusedKinematicStep,
    StepOutputs,
    supports,
)
from marl_manip.envs.kinematics import ForwardKinematics
from marl_manip.envs.torch_threads import torch_threads

__all__ = ["CooperativeCarryEnv", "CarryKeys"]


@dataclasses.dataclass(frozen=True)
class CarryKeys:
    """Every TensorDict key the env reads or writes (see the module docstring for shapes)."""

    group: str = "agents"
    observation: tuple[str, str] = ("agents", "observation")
    action: tuple[str, str] = ("agents", "action")
    reward: tuple[str, str] = ("agents", "reward")
    state: str = "state"
    system_reward: str = "system_reward"
    success: str = "success"
    physics_failure: str = "physics_failure"
    done: str = "done"
    terminated: str = "terminated"
    truncated: str = "truncated"
    reset: str = "_reset"


KEYS = CarryKeys()
_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION  # a physics instance's full state (resume)
_SETTLE_TIME = 0.2  # s of simulated time after a dynamic reset (servos hold the initial joints)
STEP_BACKENDS = ("auto", "torch", "fused")


class CooperativeCarryEnv(EnvBase):
    """N robot arms carry one object to a target position and posture; ``num_envs`` copies in one
    env.

    Args:
        num_envs: batch size ``B`` (independent physics instances of one compiled scene).
        config: a :class:`~marl_manip.envs.CarryConfig`; or pass its fields as keyword
            arguments (``robot="planar3", n_agents=3, dynamics="dynamic", reward="rs2", ...``);
            ``physics_threads=k`` sets the threads stepping dynamic mode's MuJoCo instances
            (default: the cores available; the numbers do not depend on it). Those cores are the
            physics pool's: a dynamic env's reset and step run their own torch ops with torch at
            one intra-op thread (:func:`~marl_manip.envs.torch_threads.torch_threads`) and give
            the caller's thread count back on return.
        device: where the episode state lives and the outputs go (default: CPU). A kinematic step
            runs there entirely (torch forward kinematics, no NumPy); dynamic mode steps MuJoCo on
            the CPU and moves its joints there.
        seed: seeds the env's generator (initial joints, targets, noise).
        step_backend: how a step computes (in dynamic mode: all but the physics): ``"torch"``
            (batched torch ops on the env's device), ``"fused"`` (compiled CPU passes,
            :mod:`marl_manip.envs.fused_step`: CPU, two arms, numba) or ``"auto"`` (default:
            ``"fused"`` where it can run, else ``"torch"``). Both give the same rollouts up to
            float rounding.

    Raises:
        ValueError: an unknown keyword, an invalid config value, ``num_envs < 1``, an unknown
            ``step_backend`` or ``"fused"`` where it cannot run; at ``step``, an action of the
            wrong shape, dtype or range.

    Example:
        >>> env = CooperativeCarryEnv(num_envs=4, robot="planar3", seed=0)
        >>> td = env.rand_step(env.reset())
        >>> td["agents", "observation"].shape, td["next", "agents", "reward"].shape
        (torch.Size([4, 2, 14]), torch.Size([4, 2, 1]))
        >>> td["next", "done"].shape, td["next", "agents", "done"].shape
        (torch.Size([4, 1]), torch.Size([4, 2, 1]))
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}
    batch_locked = True

    def __init__(
        self,
        num_envs: int = 1,
        *,
        config: CarryConfig | None = None,
        device=None,
        seed: int | None = None,
        step_backend: str = "auto",
        **config_kwargs,
    ) -> None:
        if not is_int(num_envs) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if step_backend not in STEP_BACKENDS:
            raise ValueError(
                f"unknown step_backend {step_backend!r}; expected one of {STEP_BACKENDS}"
            )
        self.config = _make_config(config, config_kwargs)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self._device = torch.device("cpu") if self.device is None else self.device
        self.task = CooperativeCarry(self.config).to(self._device)
        self._mj_physics = self.task.scene.compile()
        self._idx = self.task.scene.indices(self._mj_physics)
        # The end effectors come from torch forward kinematics in both modes; dynamic mode also
        # keeps one MjData per instance (a kinematic one needs none: 14 MB each).
        self._fk = ForwardKinematics(
            self.model, self._idx["ee_site_ids"], self._idx["qpos_adr"], device=self._device
        )
        self.physics: BatchedPhysics | None = None
        if self.config.dynamics == "dynamic":
            self.physics = BatchedPhysics(
                self.model,
                num_envs,
                arm_qpos_adr=self._idx["qpos_adr"],
                arm_actuator_ids=self._idx["actuator_ids"],
                arm_dof_adr=self._idx["dof_adr"],
                object_qpos_adr=int(self._idx["object_qpos_adr"]),
                threads=self.config.physics_threads or _available_cores(),
            )
        n, j = self.task.n_agents, self.task.num_joints
        self.n_agents, self.num_actions = n, self.task.num_actions
        self._generator = torch.Generator(device=self._device)
        # No seed: draw one from torch's global RNG, so distinct envs differ and torch.manual_seed
        # still makes a program reproducible.
        self._generator.manual_seed(int(torch.randint(2**62, ())) if seed is None else seed)
        # Episode state, [B, ...], float64 on the env's device.
        self._q = self.task.home_qpos.expand(num_envs, n, j).clone()
        self._command = self._q.clone()  # dynamic mode: the servos' reference joints
        self._qvel = torch.zeros_like(self._q)  # dynamic mode: the measured joint velocities
        # End effectors and targets [B, N, 3] are views of [N, 3, B] memory: the layout the
        # forward kinematics writes in, and one layout for the ops that mix them.
        self._ee = _arm_major(self._fk(self._q))
        # Placeholder targets until the first reset (drawn apart: set_seed(s) must match seed=s).
        self._targets = _arm_major(
            self.task.sample_targets(num_envs, torch.Generator(device=self._device).manual_seed(0))
        )
        self._steps = torch.zeros(num_envs, dtype=torch.int64, device=self._device)
        self._failed = torch.zeros(num_envs, dtype=torch.bool, device=self._device)
        # Dynamic mode on the CPU: the servo references [B, N*J] and failure flags [B] as NumPy
        # views for the physics (the tensors are updated in place, never replaced).
        self._cpu_views = None
        if self.physics is not None and self._device.type == "cpu":
            self._cpu_views = (self._command.view(num_envs, -1).numpy(), self._failed.numpy())
        # Every step's observation starts as a copy of this one [B, N, state_dim + N]: zeros, and
        # the one-hot agent index in the last N columns.
        self._obs_template = torch.zeros(
            (num_envs, n, self.task.state_dim + n), dtype=torch.float32, device=self._device
        )
        self._obs_template[..., self.task.state_dim :] = torch.eye(n, device=self._device)
        self._fused = self._make_fused_step(step_backend)
        self._make_specs()
        self._renderer: mujoco.Renderer | None = None
        self._render_data: mujoco.MjData | None = None  # kinematic mode: the rendered instance
        # Dynamic resets let the arms settle into the welds for this long before the episode starts.
        self._settle_steps = round(_SETTLE_TIME / self.model.opt.timestep)

    def _make_fused_step(self, backend: str) -> FusedKinematicStep | None:
        reason = supports(self.task, self._device)
        if backend == "torch" or (backend == "auto" and reason is not None):
            return None
        if reason is not None:
            raise ValueError(f"step_backend='fused' cannot run this env: {reason}")
        state = (self.task, self._fk, self._q, self._ee, self._targets, self._steps, self._failed)
        if self.physics is None:
            return FusedKinematicStep(*state)
        return FusedDynamicStep(*state, self._command, self._qvel)

    @property
    def step_backend(self) -> str:
        """``"fused"`` or ``"torch"``: how this env's steps compute."""
        return "torch" if self._fused is None else "fused"

    @property
    def model(self) -> mujoco.MjModel:
        """The compiled scene (one ``MjModel`` shared by every instance)."""
        return self._mj_physics.model.ptr

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        n, obs_dim, state_dim = (
            self.n_agents,
            self.task.state_dim + self.n_agents,
            self.task.state_dim,
        )
        # One Composite per agent, stacked into the group: [N] unbatched, [B, N] batched.
        agent_obs = torch.stack([Composite(observation=Unbounded((obs_dim,))) for _ in range(n)], 0)
        agent_action = torch.stack(
            [
                Composite(action=Categorical(self.num_actions, shape=(), dtype=torch.int64))
                for _ in range(n)
            ],
            0,
        )
        agent_reward = torch.stack([Composite(reward=Unbounded((1,))) for _ in range(n)], 0)
        flag = Categorical(2, shape=(1,), dtype=torch.bool)
        agent_flags = torch.stack(
            [
                Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone())
                for _ in range(n)
            ],
            0,
        )
        self.observation_spec_unbatched = Composite(
            {
                KEYS.group: agent_obs,
                KEYS.state: Unbounded((state_dim,)),
                KEYS.system_reward: Unbounded((1,)),
                KEYS.success: flag.clone(),
                KEYS.physics_failure: flag.clone(),
            }
        )
        self.action_spec_unbatched = Composite({KEYS.group: agent_action})
        self.reward_spec_unbatched = Composite({KEYS.group: agent_reward})
        self.done_spec_unbatched = Composite(
            {
                KEYS.done: flag.clone(),
                KEYS.terminated: flag.clone(),
                KEYS.truncated: flag.clone(),
                KEYS.group: agent_flags,
            }
        )

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._generator.manual_seed(seed)

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        with self._own_torch_threads():
            return self._reset_instances(tensordict)

    def _own_torch_threads(self):
        """Where the env's torch ops run: dynamic mode's (a few small elementwise ops a step, which
        torch's whole thread team would wake for and then spin on the physics pool's cores) on
        the calling thread, a kinematic env's at the caller's torch thread count."""
        return torch_threads(1) if self.physics is not None else contextlib.nullcontext()

    def _reset_instances(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        mask = self._reset_mask(tensordict)
        ids = torch.nonzero(mask).squeeze(-1)
        if len(ids):
            q0 = self.task.sample_initial_joints(len(ids), self._generator)
            self._targets[ids] = self.task.sample_targets(len(ids), self._generator)
            self._command[ids] = q0
            self._steps[ids] = 0
            self._failed[ids] = False
            if self.physics is not None:
                ids_np = ids.cpu().numpy()
                self.physics.reset_instances(
                    ids_np,
                    q0.reshape(len(ids), -1).cpu().numpy(),
                    self._free_object_poses(q0),
                    settle_steps=self._settle_steps,
                )
                q0 = torch.from_numpy(self.physics.joints()[ids_np]).to(self._device).view_as(q0)
                if self.config.observation == "servo":
                    self._qvel[ids] = self._measured_velocities()[ids]
            self._q[ids] = q0
            self._ee[ids] = self._fk(q0)
        no = torch.zeros_like(mask)
        return self._output(None, no, no)

    def _reset_mask(self, tensordict: TensorDictBase | None) -> torch.Tensor:
        if tensordict is None:
            return torch.ones(self.batch_size[0], dtype=torch.bool, device=self._device)
        root = tensordict.get(KEYS.reset, None)
        if root is not None:
            return root.reshape(self.batch_size[0], -1).any(-1).to(self._device)
        group = tensordict.get((KEYS.group, KEYS.reset), None)
        if group is not None:
            return group.reshape(self.batch_size[0], -1).any(-1).to(self._device)
        return torch.ones(self.batch_size[0], dtype=torch.bool, device=self._device)

    def _free_object_poses(self, q0: torch.Tensor) -> np.ndarray:
        """Object pose ``[len, 7]`` matching the end effectors at joints ``q0 [len, N, J]``."""
        ee = self._fk(q0).cpu().numpy()
        out = np.zeros((len(q0), 7))
        for row in range(len(q0)):
            self.task.object_pose(ee[row], out[row, :3], out[row, 3:])
        return out

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        with self._own_torch_threads():
            return self._transition(tensordict)

    def _transition(self, tensordict: TensorDictBase) -> TensorDictBase:
        # The episode state is updated in place: EnvBase.__setattr__ is costly per step.
        actions = self._check_actions(tensordict.get(KEYS.action, None))
        if self._fused is not None:
            actions = actions.contiguous().numpy()
            if self._fused.check_actions(actions) >= 0:
                raise self._action_range_error(torch.from_numpy(actions))
            if self.physics is None:
                return self._pack(self._fused(actions, self._generator))
            self._fused.move_references(actions, self._generator)
            self._step_physics()
            physics = self.physics
            return self._pack(
                self._fused.after_physics(physics.joints(), physics.joint_velocities())
            )
        if self.physics is None:
            self._next_joints(self._q, actions)
            self._fk(self._q, out=self._ee)
            self._steps.add_(1)
            rewards, success = self.task.evaluate(self._ee, self._targets)
            # No physics, no failure: the episode ends at success or at the horizon.
            return self._output(rewards, success, self._steps >= self.config.horizon)
        # The servo reference integrates the increments (as a joint position controller does); the
        # state is the measured joints.
        self._next_joints(self._command, actions)
        self._step_physics()
        q = torch.from_numpy(self.physics.joints()).to(self._device).view_as(self._q)
        # A diverged instance keeps its last valid state and its episode is cut there (truncated):
        # the learner neither gains nor loses by the divergence, and bootstraps from a finite
        # state.
        self._q.copy_(torch.where(self._failed[:, None, None], self._q, q))
        if self.config.observation == "servo":
            qvel = self._measured_velocities()
            self._qvel.copy_(torch.where(self._failed[:, None, None], self._qvel, qvel))
        self._fk(self._q, out=self._ee)
        self._steps.add_(1)
        rewards, success = self.task.evaluate(self._ee, self._targets)
        truncated = (self._steps >= self.config.horizon) | self._failed
        return self._output(rewards, success & ~self._failed, truncated)

    def _step_physics(self) -> None:
        """The physics instances follow the servo references for a control period; the ones that
        fail now join ``_failed`` (failed ones are not stepped again until their reset)."""
        if self._cpu_views is not None:  # NumPy views of the CPU episode state: no torch op
            command, failed = self._cpu_views
            failed |= self.physics.step_servos(command, self.config.substeps, ~failed)
            return
        failed = self.physics.step_servos(
            self._command.view(self.batch_size[0], -1).cpu().numpy(),
            self.config.substeps,
            (~self._failed).cpu().numpy(),
        )
        self._failed.logical_or_(torch.from_numpy(failed).to(self._device))

    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # _output writes every reward and done entry at its full shape and dtype: there is nothing
        # to reshape or complete (EnvBase's version walks the specs for that at every step).
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict)
        return next_tensordict

    def _reset_proc_data(self, tensordict, tensordict_reset):
        # _output writes every done entry at its full shape, all False after a reset: EnvBase's
        # completion (_complete_done) and its done-after-reset check have nothing to do; what
        # remains is the merge of a partial reset into the input tensordict.
        if self.run_type_checks:
            return super()._reset_proc_data(tensordict, tensordict_reset)
        if tensordict is not None:
            return _update_during_reset(tensordict_reset, tensordict, self.reset_keys)
        return tensordict_reset

    def _measured_velocities(self) -> torch.Tensor:
        """The physics instances' joint velocities ``[B, N, J]`` float64 on the env's device."""
        qvel = torch.from_numpy(self.physics.joint_velocities()).to(self._device)
        return qvel.view_as(self._q)

    def _check_actions(self, actions: torch.Tensor | None) -> torch.Tensor:
        if actions is None:
            raise KeyError(
                f"the input tensordict has no action at {KEYS.action}; expected int64 "
                f"[{self.batch_size[0]}, {self.n_agents}]"
            )
        expected = (*self.batch_size, self.n_agents)
        if tuple(actions.shape) != expected:
            raise ValueError(
                f"{KEYS.action} must have shape {expected} (one action index per agent), "
                f"got {tuple(actions.shape)}"
            )
        if actions.dtype.is_floating_point or actions.dtype in (torch.bool, torch.complex64):
            raise ValueError(f"{KEYS.action} must be an integer tensor, got dtype {actions.dtype}")
        return actions.to(self._device, torch.int64)  # the range: see _next_joints

    def _next_joints(self, q: torch.Tensor, actions: torch.Tensor) -> None:
        """``q [B, N, J]`` <- the task's next joints under ``actions [B, N]``, in place.

        On the CPU the increment lookup checks the action range itself (``embedding`` raises
        ``IndexError`` on any index outside its table, negatives included, before ``q`` or the
        generator is touched): no op per step for it. On other devices an index out of range is
        a device-side assert, so one ``aminmax`` checks first.

        Raises:
            ValueError: an action outside ``[0, num_actions)``, naming the first such env and agent.
        """
        if self._device.type != "cpu":
            low, high = torch.aminmax(actions)
            if low.item() < 0 or high.item() >= self.num_actions:
                raise self._action_range_error(actions)
        try:
            self.task.next_joints(q, actions, self._generator, out=q)
        except IndexError:
            raise self._action_range_error(actions) from None

    def _action_range_error(self, actions: torch.Tensor) -> ValueError:
        bad = (actions < 0) | (actions >= self.num_actions)
        env, agent = (int(i) for i in torch.nonzero(bad)[0])
        return ValueError(
            f"action {int(actions[env, agent])} of env {env}, agent {agent} is out of range; "
            f"expected an index in [0, {self.num_actions})"
        )

    def _output(
        self, rewards: torch.Tensor | None, success: torch.Tensor, truncated: torch.Tensor
    ) -> TensorDictBase:
        """Assemble observation, reward and done entries from the current episode state
        (``rewards [B, N]``, or ``None`` at reset: no reward, a zero system reward; ``success`` and
        ``truncated`` ``bool [B]``; success terminates)."""
        b, n = self.batch_size[0], self.n_agents
        servo = {} if self.physics is None else {"command": self._command, "qvel": self._qvel}
        state = self._q.new_empty((b, self.task.state_dim), dtype=torch.float32)
        self.task.state(self._q, self._ee, self._targets, **servo, out=state)
        obs = self._obs_template.clone()
        obs[..., : state.shape[1]] = state.unsqueeze(1)
        flags = torch.stack([success | truncated, success, truncated, self._failed]).unsqueeze(-1)
        agent_flags = flags[:3].expand(3, b, n).clone().unsqueeze(-1)  # writable per agent
        if rewards is None:
            reward, system = None, torch.zeros(b, 1, device=self._device)
        else:
            reward = rewards.to(torch.float32).unsqueeze(-1)
            system = reward.sum(1)
        return self._pack(
            StepOutputs(obs, state, reward, system, *flags.unbind(0), *agent_flags.unbind(0))
        )

    def _pack(self, out: StepOutputs) -> TensorDictBase:
        """The step's TensorDict of ``out``'s tensors (no reward at a reset); success is the
        terminated tensor."""
        b, n = self.batch_size[0], self.n_agents
        group = {
            "observation": out.obs,
            KEYS.done: out.agent_done,
            KEYS.terminated: out.agent_terminated,
            KEYS.truncated: out.agent_truncated,
        }
        if out.reward is not None:
            group["reward"] = out.reward
        # Every entry is built on the env's device with the right shape: skip the checks.
        return TensorDict._new_unsafe(
            {
                KEYS.group: TensorDict._new_unsafe(group, batch_size=(b, n), device=self.device),
                KEYS.state: out.state,
                KEYS.system_reward: out.system,
                KEYS.success: out.terminated,
                KEYS.physics_failure: out.failure,
                KEYS.done: out.done,
                KEYS.terminated: out.terminated,
                KEYS.truncated: out.truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    # ------------------------------------------------------------------ episode state (resume)
    def get_episode_state(self) -> dict[str, torch.Tensor]:
        """Everything the next ``step``/``reset`` depends on, as CPU tensors: the episode state
        ``[B, ...]``, the generator's state and, in dynamic mode, each physics instance's full
        integration state (``mj_getState``, ``mjSTATE_INTEGRATION``; ``[B, 0]`` in kinematic mode,
        whose state is the joints). :meth:`set_episode_state` on an env of the same config and
        ``num_envs`` makes its following steps repeat this env's, bit for bit."""
        physics = np.zeros((self.batch_size[0], self._physics_state_size()))
        if self.physics is not None:
            for i, data in enumerate(self.physics.datas):
                mujoco.mj_getState(self.model, data, physics[i], _INTEGRATION)
        own = {
            name: getattr(self, f"_{name}").to("cpu", copy=True)
            for name in ("q", "command", "qvel", "targets", "steps", "failed", "ee")
        }
        return {
            **own,
            "generator": self._generator.get_state(),
            "physics": torch.from_numpy(physics),
        }

    def set_episode_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore a state from :meth:`get_episode_state`.

        Raises:
            ValueError: a state from an env of another batch size or scene (the shapes differ).
        """
        expected = (self.batch_size[0], self._physics_state_size())
        if tuple(state["physics"].shape) != expected or state["q"].shape != self._q.shape:
            raise ValueError(
                f"episode state of shape q {tuple(state['q'].shape)}, physics "
                f"{tuple(state['physics'].shape)} does not fit this env; expected q "
                f"{tuple(self._q.shape)}, physics {expected}"
            )
        for name in ("q", "command", "targets", "steps", "failed", "ee"):
            getattr(self, f"_{name}").copy_(state[name])
        # States saved before the servo observation existed hold no velocities: zero ones.
        self._qvel.copy_(state.get("qvel", torch.zeros_like(self._qvel)))
        self._generator.set_state(state["generator"])
        if self.physics is not None:
            physics = state["physics"].numpy()
            for i, data in enumerate(self.physics.datas):
                mujoco.mj_setState(self.model, data, physics[i], _INTEGRATION)
                mujoco.mj_kinematics(self.model, data)  # positions only: the state stays as is

    def _physics_state_size(self) -> int:
        return 0 if self.physics is None else mujoco.mj_stateSize(self.model, _INTEGRATION)

    # ------------------------------------------------------------------ privileged views
    @property
    def end_effectors(self) -> torch.Tensor:
        """Current end-effector positions ``[B, N, 3]`` (float64 copy)."""
        return self._ee.clone(memory_format=torch.contiguous_format)

    @property
    def targets(self) -> torch.Tensor:
        """Current target end-effector positions ``[B, N, 3]`` (float64 copy)."""
        return self._targets.clone(memory_format=torch.contiguous_format)

    @property
    def joints(self) -> torch.Tensor:
        """Current joint angles ``[B, N, J]`` (float64 copy)."""
        return self._q.clone()

    # ------------------------------------------------------------------ rendering
    def render(
        self, env_index: int = 0, *, height: int = 240, width: int = 320, camera: str = "workspace"
    ) -> np.ndarray:
        """RGB frame ``uint8 [height, width, 3]`` of instance ``env_index`` from the named camera.

        Headless: set ``MUJOCO_GL=egl`` or ``osmesa`` before mujoco is imported (the
        ``marl-manip`` command sets ``egl`` when it is unset; the package itself never does).
        """
        if not 0 <= env_index < self.batch_size[0]:
            raise ValueError(f"env_index must be in [0, {self.batch_size[0]}), got {env_index}")
        model = self.model
        if self.physics is not None:
            data = self.physics.datas[env_index]
        else:
            if self._render_data is None:
                self._render_data = mujoco.MjData(model)
            data = self._render_data
            data.qpos[self._idx["qpos_adr"]] = self._q[env_index].reshape(-1).cpu().numpy()
        if self._renderer is None or (self._renderer.height, self._renderer.width) != (
            height,
            width,
        ):
            model.vis.global_.offheight = max(model.vis.global_.offheight, height)
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
            try:
                self._renderer = mujoco.Renderer(model, height=height, width=width)
            except mujoco.FatalError as err:
                raise RuntimeError(
                    f"offscreen rendering failed ({err}); "
                    f"MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}. Set MUJOCO_GL=egl (or osmesa) "
                    "in the environment before mujoco is first imported (the marl-manip command "
                    "sets egl when it is unset; a library user sets it)."
                ) from err
        if self.physics is None:
            self.task.object_pose(
                self._ee[env_index].cpu().numpy(), data.mocap_pos[0], data.mocap_quat[0]
            )
        for k, site in enumerate(self.task.target_sites):
            model.site_pos[self._mj_physics.bind(site).element_id] = (
                self._targets[env_index, k].cpu().numpy()
            )
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_camlight(model, data)  # camera and light poses: mj_kinematics leaves them stale
        self._renderer.update_scene(data, camera=camera)
        return self._renderer.render()

    def close(self, *, raise_if_closed: bool = True) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self.physics is not None:
            self.physics.close()
        super().close(raise_if_closed=raise_if_closed)


def _arm_major(points: torch.Tensor) -> torch.Tensor:
    """A copy of ``points [B, N, 3]`` laid out as ``[N, 3, B]`` (``B`` innermost)."""
    return points.permute(1, 2, 0).contiguous().permute(2, 0, 1)


def _available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS reports one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _make_config(config: CarryConfig | None, kwargs: dict) -> CarryConfig:
    fields = {f.name for f in dataclasses.fields(CarryConfig)}
    unknown = sorted(set(kwargs) - fields)
    if unknown:
        raise ValueError(
            f"unknown CooperativeCarryEnv argument(s) {unknown}; valid: {sorted(fields)}"
        )
    base = config or CarryConfig()
    return dataclasses.replace(base, **kwargs) if kwargs else base
