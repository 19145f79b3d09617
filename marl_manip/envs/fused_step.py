"""The kinematic step of :class:`~marl_manip.envs.CooperativeCarryEnv` on the CPU as one compiled
(numba) pass: joints, forward kinematics, rewards, success, state and observation; in dynamic mode
the same arithmetic around the physics (:class:`FusedDynamicStep`: the servo references before it,
the measured joints and everything after).

The torch step is about 60 small ops of a few microseconds each at 64 envs; this pass does the
same arithmetic per env in one call that writes into the step's output tensors. It computes
exactly what these do, in the same order of operations:

- :meth:`~marl_manip.envs.carry_task.CooperativeCarry.next_joints`:
  ``q' = clip(q + move[a] + noise_std * eps)``; ``eps`` is drawn by the caller with
  :func:`~marl_manip.envs.noise.standard_normal` (the generator stays the torch one);
- :class:`~marl_manip.envs.kinematics.ForwardKinematics` (its float64 constants
  ``link_weights``, ``tip_terms``, ``link_columns``: one source for both);
- :meth:`~marl_manip.envs.carry_task.CooperativeCarry.evaluate` (RS-1 or RS-2, success) for two
  arms (the posture angle of two points, :func:`~marl_manip.envs.rewards.posture_angle`);
- :meth:`~marl_manip.envs.carry_task.CooperativeCarry.state` and the env's observation and flags.

It differs from the torch path by rounding only: scalar ``sin``, ``cos``, ``atan2`` and dot
products round differently from torch's vectorised ones (the float64 end effectors agree to
~1e-16 m, tested to 1e-9 together with the rewards; float32 outputs to an ulp). Used for CPU envs
with two arms when numba imports (``step_backend="auto"``); every other case runs the torch step.

Shapes: ``B`` envs, ``N`` arms, ``J`` joints per arm, ``L`` links per chain, ``R = 3 * terms``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from marl_manip.envs import rewards as rewards_lib
from marl_manip.envs.carry_task import CooperativeCarry
from marl_manip.envs.kinematics import ForwardKinematics
from marl_manip.envs.noise import standard_normal

try:  # numba is a dependency; the torch step runs where it does not import
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    AVAILABLE = False

__all__ = ["AVAILABLE", "FusedDynamicStep", "FusedKinematicStep", "StepOutputs", "supports"]

# Codes of the reward structures in the kernel.
_RS = {name: code for code, name in enumerate(rewards_lib.REWARD_STRUCTURES)}


def supports(task: CooperativeCarry, device: torch.device) -> str | None:
    """``None`` where the fused step can run this task on ``device``, else why not."""
    if not AVAILABLE:
        return "numba does not import"
    if device.type != "cpu":
        return f"the env's device is {device}, not the CPU"
    if task.n_agents != 2:
        return f"n_agents is {task.n_agents}, not 2 (the object's angle needs Kabsch above 2)"
    return None


class StepOutputs(NamedTuple):
    """One step's output tensors: ``obs [B, N, O]``, ``state [B, S]``, ``reward [B, N, 1]``
    (``None`` at a reset), ``system [B, 1]`` float32; the flags ``done``, ``terminated``,
    ``truncated``, ``failure`` ``[B, 1]`` and per agent ``agent_done``, ``agent_terminated``,
    ``agent_truncated`` ``[B, N, 1]`` bool."""

    obs: torch.Tensor
    state: torch.Tensor
    reward: torch.Tensor | None
    system: torch.Tensor
    done: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    failure: torch.Tensor
    agent_done: torch.Tensor
    agent_terminated: torch.Tensor
    agent_truncated: torch.Tensor


class _EpisodeArrays(NamedTuple):
    """The env's episode state as the kernels see it: joints ``q [B, N, J]`` float64, end effectors
    ``ee`` and ``targets [N, 3, B]`` float64, step counters ``steps int64[B]``, physics-failure
    flags ``failed bool[B]``, and the servo references ``command`` and measured velocities
    ``qvel [B, N, J]`` float64 (read only for the servo state columns)."""

    q: np.ndarray
    ee: np.ndarray
    targets: np.ndarray
    steps: np.ndarray
    failed: np.ndarray
    command: np.ndarray
    qvel: np.ndarray


class _KinematicsArrays(NamedTuple):
    """What :func:`_forward_kinematics` reads besides the joints: ``trig [L, N, 2, B]`` the sines
    and cosines of every link's angle; the constants of
    :class:`~marl_manip.envs.kinematics.ForwardKinematics` ``weights [L - 1, N, R, 4]``,
    ``tip [N, R]``, ``columns [L, N]``; and ``u [R, B]`` scratch."""

    trig: np.ndarray
    weights: np.ndarray
    tip: np.ndarray
    columns: np.ndarray
    u: np.ndarray


class _TaskConstants(NamedTuple):
    """The task's constants in the rewards, success and state: ``kappas [N]`` (RS-1's posture
    weights), the success tolerances ``pos_tol`` (m) and ``ang_tol`` (rad), RS-2's
    ``posture_weight = kappa / (N - 1)``, the step ``dt`` (s), the ``horizon`` (steps), the reward
    structure's ``reward_code`` (its index in ``rewards.REWARD_STRUCTURES``), and whether the state
    holds the targets (``random_target``) and the servo columns (``servo``)."""

    kappas: np.ndarray
    pos_tol: float
    ang_tol: float
    posture_weight: float
    dt: float
    horizon: int
    reward_code: int
    random_target: bool
    servo: bool


class FusedKinematicStep:
    """The kinematic step of one env's episode state, on the CPU, in one compiled pass.

    Args:
        task: the env's task (its config, increments, joint limits and kappas are read here).
        fk: the env's forward kinematics (its constants are read here).
        q: the env's joints ``[B, N, J]`` float64, updated in place.
        ee: the env's end effectors ``[B, N, 3]`` float64 (``[N, 3, B]`` memory), written.
        targets: the env's targets ``[B, N, 3]`` float64 (``[N, 3, B]`` memory).
        steps: the env's step counters ``[B]`` int64, incremented.
        failed: the env's physics-failure flags ``[B]`` bool (read into the failure flag).

    Raises:
        ValueError: a task :func:`supports` rejects.
    """

    def __init__(
        self,
        task: CooperativeCarry,
        fk: ForwardKinematics,
        q: torch.Tensor,
        ee: torch.Tensor,
        targets: torch.Tensor,
        steps: torch.Tensor,
        failed: torch.Tensor,
    ) -> None:
        reason = supports(task, q.device)
        if reason is not None:
            raise ValueError(f"the fused kinematic step cannot run this env: {reason}")
        cfg = task.config
        self._task, self._generator_shape = task, tuple(q.shape)
        self._state_dim, self._noise_std = task.state_dim, float(cfg.noise_std)
        # NumPy views of the env's state (the tensors are updated in place, never replaced).
        self._q, self._steps, self._failed = q.numpy(), steps.numpy(), failed.numpy()
        self._ee = ee.permute(1, 2, 0).numpy()  # [N, 3, B], contiguous
        self._targets = targets.permute(1, 2, 0).numpy()
        self._moves = task.joint_moves.numpy()  # [A, J]
        self._low, self._high = task.joint_low.numpy(), task.joint_high.numpy()  # [N, J]
        self._weights, self._tip = fk.link_weights, fk.tip_terms
        self._columns = fk.link_columns
        # The servo state columns: the kinematic model has no servo (zeros, as its torch step).
        self._servo = cfg.dynamics == "dynamic" and cfg.observation == "servo"
        self._task_constants = _TaskConstants(
            kappas=task.kappas.numpy(),
            pos_tol=float(cfg.pos_tol),
            ang_tol=float(cfg.ang_tol),
            posture_weight=float(cfg.kappa / (task.n_agents - 1)),
            dt=float(cfg.dt),
            horizon=int(cfg.horizon),
            reward_code=_RS[cfg.reward],
            random_target=cfg.target == "random",
            servo=self._servo,
        )
        self._command, self._qvel = self._q, self._q  # read only where the servo columns are
        self._no_noise = np.zeros((1, 1, 1))
        # Every link's (angle, angle + pi / 2), then their sines [L, N, 2, B].
        self._trig_tensor = q.new_empty((len(self._columns), task.n_agents, 2, q.shape[0]))
        self._trig = self._trig_tensor.numpy()
        self._u = np.empty((self._tip.shape[1], q.shape[0]))  # a link's terms [R, B]
        # The kernel's views, bound once (the arrays are updated in place).
        self._episode = _EpisodeArrays(
            self._q, self._ee, self._targets, self._steps, self._failed, self._command, self._qvel
        )
        self._kinematics = _KinematicsArrays(
            self._trig, self._weights, self._tip, self._columns, self._u
        )

    def check_actions(self, actions: np.ndarray) -> int:
        """``-1`` when every action is in ``[0, num_actions)``, else the flat index of the first
        one outside."""
        return _first_out_of_range(actions, self._moves.shape[0])

    def __call__(self, actions: np.ndarray, generator: torch.Generator) -> StepOutputs:
        """One step under ``actions`` ``int64 [B, N]`` (in range: :meth:`check_actions`), the
        noise drawn from ``generator``; the env's state is updated in place."""
        self._move(self._q, actions, generator)
        return self._evaluated()

    def _move(self, q: np.ndarray, actions: np.ndarray, generator: torch.Generator) -> None:
        """``q [B, N, J]`` <- the task's next joints under ``actions``, and its links' angles
        into the trig buffer."""
        if self._noise_std > 0:
            noise = standard_normal(self._generator_shape, generator).numpy()
        else:
            noise = self._no_noise
        _next_joints(
            q,
            actions,
            noise,
            self._noise_std,
            self._moves,
            self._low,
            self._high,
            self._columns,
            self._trig,
        )

    def _evaluated(self) -> StepOutputs:
        """The step's outputs from the joints and the trig buffer's angles."""
        b, n, _ = self._generator_shape
        # Fresh arrays every step (a rollout keeps every step's); NumPy allocates them and torch
        # wraps them, cheaper than torch.empty and .numpy() (the kernel needs arrays).
        f32, flag = np.float32, np.bool_
        out = (
            np.empty((b, n, self._state_dim + n), f32),
            np.empty((b, self._state_dim), f32),
            np.empty((b, n, 1), f32),
            np.empty((b, 1), f32),
            np.empty((b, 1), flag),
            np.empty((b, 1), flag),
            np.empty((b, 1), flag),
            np.empty((b, 1), flag),
            np.empty((b, n, 1), flag),
            np.empty((b, n, 1), flag),
            np.empty((b, n, 1), flag),
        )
        self._trig_tensor.sin_()  # torch's vectorised sine, as the torch step's
        # Plain tuples at the call: numba's dispatcher types a plain tuple in C, a named one in
        # Python (~10 us per call, the kernel's own time at 64 envs); the kernel names them.
        _evaluate(tuple(self._episode), tuple(self._kinematics), tuple(self._task_constants), out)
        return StepOutputs._make(map(torch.from_numpy, out))


class FusedDynamicStep(FusedKinematicStep):
    """Dynamic mode's step of one env's episode state around its physics, on the CPU:
    :meth:`move_references` before the physics steps, :meth:`after_physics` after.

    Args:
        task, fk, q, ee, targets, steps, failed: as :class:`FusedKinematicStep` (``q``: the
            measured joints, written from the physics; ``failed``: read for the newly failed
            instances too).
        command: the env's servo references ``[B, N, J]`` float64, updated in place.
        qvel: the env's measured joint velocities ``[B, N, J]`` float64, written where the
            observation is ``"servo"``.
    """

    def __init__(
        self,
        task: CooperativeCarry,
        fk: ForwardKinematics,
        q: torch.Tensor,
        ee: torch.Tensor,
        targets: torch.Tensor,
        steps: torch.Tensor,
        failed: torch.Tensor,
        command: torch.Tensor,
        qvel: torch.Tensor,
    ) -> None:
        super().__init__(task, fk, q, ee, targets, steps, failed)
        self._command, self._qvel = command.numpy(), qvel.numpy()
        self._episode = self._episode._replace(command=self._command, qvel=self._qvel)

    def move_references(self, actions: np.ndarray, generator: torch.Generator) -> None:
        """The servo references take the task's next joints under ``actions`` (in range), the
        noise drawn from ``generator`` (as the kinematic step's joints do)."""
        self._move(self._command, actions, generator)

    def after_physics(self, joints: np.ndarray, velocities: np.ndarray) -> StepOutputs:
        """The step's outputs once the physics stepped: ``joints``, ``velocities [B, N*J]`` the
        instances' measured ones; a failed instance (``failed``, this step's failures included)
        keeps its last valid joints and velocities, gets no success and is truncated."""
        _take_joints(
            self._q,
            self._qvel,
            joints,
            velocities,
            self._failed,
            self._servo,
            self._columns,
            self._trig,
        )
        return self._evaluated()


def _jit(fn):
    return numba.njit(cache=True, nogil=True)(fn) if AVAILABLE else fn


def _jit_inline(fn):
    """:func:`_jit`, inlined into its caller by numba (a call that passes arrays costs their
    reference counting, more than a helper's arithmetic for one env)."""
    return numba.njit(cache=True, nogil=True, inline="always")(fn) if AVAILABLE else fn


@_jit
def _first_out_of_range(actions, num_actions):
    flat = actions.reshape(-1)
    for i in range(flat.shape[0]):
        if flat[i] < 0 or flat[i] >= num_actions:
            return i
    return -1


@_jit
def _next_joints(q, actions, noise, noise_std, moves, low, high, columns, trig):
    """``q [B, N, J]`` <- ``clip(q + moves[actions] + noise_std * noise, low, high)`` in place
    (next_joints; ``noise`` unused where ``noise_std`` is 0), and every link's angle ``a`` into
    ``trig [L, N, 2, B]`` as ``(a, a + pi / 2)``: their sines are the sines and cosines the
    forward kinematics needs (its torch path's formulation)."""
    b_size, n, j_size = q.shape
    for b in range(b_size):
        for k in range(n):
            move = moves[actions[b, k]]
            for j in range(j_size):
                value = q[b, k, j] + move[j]
                if noise_std > 0:
                    value = value + noise[b, k, j] * noise_std
                q[b, k, j] = min(max(value, low[k, j]), high[k, j])
            _link_angles(q, b, k, columns, trig)


@_jit
def _take_joints(q, qvel, joints, velocities, failed, servo, columns, trig):
    """``q``, ``qvel [B, N, J]`` <- the measured ``joints``, ``velocities [B, N*J]`` where not
    ``failed [B]`` (``qvel`` only with ``servo``); every link's angle into ``trig`` (as
    :func:`_next_joints`)."""
    b_size, n, j_size = q.shape
    for b in range(b_size):
        for k in range(n):
            if not failed[b]:
                for j in range(j_size):
                    q[b, k, j] = joints[b, k * j_size + j]
                    if servo:
                        qvel[b, k, j] = velocities[b, k * j_size + j]
            _link_angles(q, b, k, columns, trig)


@_jit
def _link_angles(q, b, k, columns, trig):
    """Arm ``k`` of env ``b``: every link's angle ``a`` of ``q [B, N, J]`` into
    ``trig [L, N, 2, B]`` as ``(a, a + pi / 2)``."""
    for link in range(columns.shape[0]):
        angle = q[b, k, columns[link, k]]
        trig[link, k, 0, b] = angle
        trig[link, k, 1, b] = angle + _HALF_PI


_HALF_PI = math.pi / 2


@_jit
def _forward_kinematics(q, trig, weights, tip, columns, u, ee):
    """:class:`~marl_manip.envs.kinematics.ForwardKinematics` of joints ``q [B, N, J]`` into
    ``ee [N, 3, B]``, with ``trig [L, N, 2, B]`` the sines and cosines of every link's angle, its
    constants ``weights [L - 1, N, R, 4]``, ``tip [N, R]``, ``columns [L, N]`` and ``u [R, B]``
    scratch. From the tip, every env at once per link (the loops over envs are innermost and
    vectorise): ``v = A' v + sin S v + cos C' v [+ q P v]`` with ``u = W (v, 1)``."""
    b_size, n = q.shape[0], q.shape[1]
    links = columns.shape[0]
    terms = tip.shape[1] // 3
    last = links - 1
    for k in range(n):
        v = ee[k]  # [3, B]
        for link in range(last, -1, -1):
            if link == last:
                for r in range(3 * terms):
                    t = tip[k, r]
                    for b in range(b_size):
                        u[r, b] = t
            else:
                for r in range(3 * terms):
                    w0, w1, w2, w3 = (
                        weights[link, k, r, 0],
                        weights[link, k, r, 1],
                        weights[link, k, r, 2],
                        weights[link, k, r, 3],
                    )
                    for b in range(b_size):
                        u[r, b] = w0 * v[0, b] + w1 * v[1, b] + w2 * v[2, b] + w3
            for x in range(3):
                for b in range(b_size):
                    v[x, b] = u[x, b] + trig[link, k, 0, b] * u[3 + x, b]
                    v[x, b] += trig[link, k, 1, b] * u[6 + x, b]
            if terms == 4:
                column = columns[link, k]
                for x in range(3):
                    for b in range(b_size):
                        v[x, b] += q[b, k, column] * u[9 + x, b]


@_jit
def _evaluate(episode_fields, kinematics_fields, constants_fields, out_fields):
    """Forward kinematics, rewards, success, flags, state and observation of the joints
    ``episode.q [B, N, J]`` (already stepped), with ``kinematics.trig`` holding the sines and
    cosines of every link's angle; a failed env gets no success and is truncated. The arguments
    are the fields of an :class:`_EpisodeArrays`, a :class:`_KinematicsArrays`, a
    :class:`_TaskConstants` and a :class:`StepOutputs` of arrays, as plain tuples. Writes
    ``episode.ee``, ``episode.steps`` and the outputs."""
    episode = _EpisodeArrays(*episode_fields)
    k = _KinematicsArrays(*kinematics_fields)
    constants = _TaskConstants(*constants_fields)
    out = StepOutputs(*out_fields)
    _forward_kinematics(episode.q, k.trig, k.weights, k.tip, k.columns, k.u, episode.ee)
    dist = np.empty(episode.q.shape[1])
    for b in range(episode.q.shape[0]):
        posture = _distances_and_posture(episode.ee, episode.targets, b, dist)
        _write_rewards(b, dist, posture, constants, out.reward, out.system)
        _write_flags(b, dist, posture, episode, constants, out)
        _write_state(b, episode, constants, out.state)
        _write_observations(b, out.state, out.obs)


@_jit_inline
def _distances_and_posture(ee, targets, b, dist):
    """Env ``b``: ``dist [N]`` <- each arm's ``||p^k - p^k_target||_1``, coordinates added in order
    (rewards.l1_distance); returns the posture angle of two points, ``p^2 - p^1`` against its
    target (object_rotation_angle)."""
    for k in range(dist.shape[0]):
        d = abs(ee[k, 0, b] - targets[k, 0, b]) + abs(ee[k, 1, b] - targets[k, 1, b])
        dist[k] = d + abs(ee[k, 2, b] - targets[k, 2, b])
    a0, a1, a2 = ee[1, 0, b] - ee[0, 0, b], ee[1, 1, b] - ee[0, 1, b], ee[1, 2, b] - ee[0, 2, b]
    t0 = targets[1, 0, b] - targets[0, 0, b]
    t1 = targets[1, 1, b] - targets[0, 1, b]
    t2 = targets[1, 2, b] - targets[0, 2, b]
    c0, c1, c2 = a1 * t2 - a2 * t1, a2 * t0 - a0 * t2, a0 * t1 - a1 * t0
    cross = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    return math.atan2(cross, a0 * t0 + a1 * t1 + a2 * t2)


@_jit_inline
def _write_rewards(b, dist, posture, constants, reward, system):
    """Env ``b``: ``reward [B, N, 1]`` <- each arm's reward (rewards_from_terms: RS-1 when
    ``reward_code`` is 0, else RS-2), ``system [B, 1]`` <- their float32 sum."""
    n = dist.shape[0]
    total = np.float32(0.0)
    for k in range(n):
        if constants.reward_code == 0:
            r = -(dist[k] + constants.kappas[k] * posture)
        elif k == 0:
            r = 0.0
            for i in range(n):
                r -= dist[i]
        else:
            r = -constants.posture_weight * posture
        reward[b, k, 0] = np.float32(r)
        total += np.float32(r)
    system[b, 0] = total


@_jit_inline
def _write_flags(b, dist, posture, episode, constants, out):
    """Env ``b``: success terminates, the horizon truncates, and so does a physics failure; the
    step counter advances. Writes the root and per-agent flags of ``out``."""
    failed = episode.failed[b]
    success = posture <= constants.ang_tol and not failed
    for k in range(dist.shape[0]):
        success = success and dist[k] <= constants.pos_tol
    episode.steps[b] += 1
    truncated = episode.steps[b] >= constants.horizon or failed
    done = success or truncated
    out.done[b, 0], out.terminated[b, 0] = done, success
    out.truncated[b, 0], out.failure[b, 0] = truncated, failed
    for k in range(dist.shape[0]):
        out.agent_done[b, k, 0] = done
        out.agent_terminated[b, k, 0] = success
        out.agent_truncated[b, k, 0] = truncated


@_jit_inline
def _write_state(b, episode, constants, state):
    """Env ``b``: ``state [B, S]`` <- ``(q, p[, targets][, servo])`` as float32, zero-padded; the
    servo columns are ``(command - q, qvel * dt)``."""
    q, ee, targets = episode.q, episode.ee, episode.targets
    n, j_size = q.shape[1], q.shape[2]
    col = 0
    for k in range(n):
        for j in range(j_size):
            state[b, col] = np.float32(q[b, k, j])
            col += 1
    for k in range(n):
        for x in range(3):
            state[b, col] = np.float32(ee[k, x, b])
            col += 1
    if constants.random_target:
        for k in range(n):
            for x in range(3):
                state[b, col] = np.float32(targets[k, x, b])
                col += 1
    if constants.servo:
        for k in range(n):
            for j in range(j_size):
                state[b, col] = np.float32(episode.command[b, k, j] - q[b, k, j])
                col += 1
        for k in range(n):
            for j in range(j_size):
                state[b, col] = np.float32(episode.qvel[b, k, j] * constants.dt)
                col += 1
    for x in range(col, state.shape[1]):
        state[b, x] = 0.0


@_jit_inline
def _write_observations(b, state, obs):
    """Env ``b``: each agent's observation ``obs [B, N, S + N]`` <- the state and its one-hot
    agent index."""
    n, state_dim = obs.shape[1], state.shape[1]
    for k in range(n):
        for x in range(state_dim):
            obs[b, k, x] = state[b, x]
        for i in range(n):
            obs[b, k, state_dim + i] = 1.0 if i == k else 0.0
