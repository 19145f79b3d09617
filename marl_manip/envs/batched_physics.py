"""Many ``MjData`` of one compiled scene, stepped on a pool of threads: dynamic mode's physics.

Each instance's truth is its ``MjData``. A step copies every instance's state out
(``mj_getState``), advances all of them at once with ``mujoco.rollout`` (MuJoCo's C++ batch
stepping: ``nstep`` substeps inside MuJoCo, the GIL released, instances spread over a persistent
pool of threads, each with its own scratch ``MjData``) and copies the final states back
(``mj_setState``). An instance's result depends only on its own state and controls, never on the
thread that stepped it, so any thread count gives the same numbers. Arrays cross to the caller as
NumPy float64; the end effectors come from the env's torch forward kinematics of the joints.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout

__all__ = ["BatchedPhysics"]

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # time, qpos, qvel, act, plugin state
_TIME = 0  # the first entry of a FULLPHYSICS state
_CLOCK_TOL = 0.5  # in timesteps: a rollout's clock that fell behind this much stopped on a warning


class BatchedPhysics:
    """``num_envs`` independent ``MjData`` of one ``MjModel``, stepped ``threads`` at a time.

    Args:
        model: the compiled scene.
        num_envs: number of physics instances ``B``.
        arm_qpos_adr: ``[N*J]`` qpos addresses of the arm joints, robot-major.
        arm_actuator_ids: ``[N*J]`` actuator ids, same order as the joints.
        arm_dof_adr: ``[N*J]`` dof (qvel) addresses of the arm joints, same order (default: the
            qpos addresses, as for hinge joints ahead of any free joint).
        object_qpos_adr: qpos address of the object's free joint (``-1``: none).
        threads: size of the stepping thread pool (1: step on the calling thread).

    Buffers exchanged with the caller are NumPy float64: joints ``[B, N*J]``. Call :meth:`close`
    to stop the pool.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        num_envs: int,
        *,
        arm_qpos_adr: np.ndarray,
        arm_actuator_ids: np.ndarray,
        arm_dof_adr: np.ndarray | None = None,
        object_qpos_adr: int = -1,
        threads: int = 1,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
            raise ValueError(f"threads must be an int >= 1, got {threads!r}")
        self.model = model
        self.num_envs = num_envs
        self.threads = threads
        self.datas = [mujoco.MjData(model) for _ in range(num_envs)]
        self._qadr = np.asarray(arm_qpos_adr)
        self._act = np.asarray(arm_actuator_ids)
        self._dadr = self._qadr if arm_dof_adr is None else np.asarray(arm_dof_adr)
        self._obj = int(object_qpos_adr)
        self._pool = rollout.Rollout(nthread=threads if threads > 1 else 0)
        self._scratch = [mujoco.MjData(model) for _ in range(threads)]  # one per pool thread
        self._states = np.zeros((num_envs, mujoco.mj_stateSize(model, _STATE)))
        self._ctrl = np.zeros((num_envs, 1, model.nu))  # held over a rollout's steps
        self._warmstart = np.zeros((num_envs, model.nv))  # every rollout starts its solver cold

    def step_servos(self, ctrl: np.ndarray, substeps: int, active: np.ndarray) -> np.ndarray:
        """Set position-servo targets ``ctrl [B, N*J]`` and run ``substeps`` of ``mj_step`` on every
        ``active`` instance. Returns ``failed [B]`` (bool): MuJoCo raised a warning (a diverged
        state, which it resets, or a full constraint buffer) or the state is not finite; failed
        instances are left as they are, for the caller to reset."""
        ids = np.flatnonzero(active)
        for i in ids:
            self.datas[i].ctrl[self._act] = ctrl[i]
        failed = np.zeros(self.num_envs, dtype=bool)
        failed[ids] = self._advance(ids, substeps)
        return failed

    def joints(self) -> np.ndarray:
        """Current arm joint angles ``[B, N*J]``."""
        return np.stack([data.qpos[self._qadr] for data in self.datas])

    def joint_velocities(self) -> np.ndarray:
        """Current arm joint velocities ``[B, N*J]`` (rad/s)."""
        return np.stack([data.qvel[self._dadr] for data in self.datas])

    def reset_instances(
        self, env_ids, q: np.ndarray, free_qpos: np.ndarray | None = None, settle_steps: int = 0
    ) -> None:
        """Reset instances ``env_ids`` to joints ``q [len(env_ids), N*J]`` (servo targets too);
        ``free_qpos [len(env_ids), 7]`` places the free object where the scene has one. Then
        ``settle_steps`` of ``mj_step`` while the servos hold ``q`` bring the instance to rest in
        its welds (which keep a small pre-load where noisy joints ``q`` do not fit the home
        grasp); the instances' ``MjData`` are then up to date (``mj_forward``)."""
        ids = np.asarray(env_ids, dtype=np.int64)
        for row, i in enumerate(ids):
            data = self.datas[i]
            mujoco.mj_resetData(self.model, data)
            data.qpos[self._qadr] = q[row]
            if free_qpos is not None:
                data.qpos[self._obj : self._obj + 7] = free_qpos[row]
            data.ctrl[self._act] = q[row]
        if settle_steps:  # the servos hold `q` against gravity meanwhile
            self._advance(ids, settle_steps)
        for i in ids:
            mujoco.mj_forward(self.model, self.datas[i])

    def close(self) -> None:
        """Stop the thread pool (the ``MjData`` stay readable)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def _advance(self, ids: np.ndarray, nstep: int) -> np.ndarray:
        """``nstep`` of ``mj_step`` on instances ``ids`` with their ``ctrl`` held, in one threaded
        rollout; their final states are written back. Returns ``failed [len(ids)]``."""
        model, n = self.model, len(ids)
        if n == 0:
            return np.zeros(0, dtype=bool)
        if self._pool is None:
            raise RuntimeError("BatchedPhysics was closed; its thread pool is gone")
        states, ctrl = self._states[:n], self._ctrl[:n]
        for row, i in enumerate(ids):
            mujoco.mj_getState(model, self.datas[i], states[row], _STATE)
            ctrl[row, 0] = self.datas[i].ctrl
        trajectory, _ = self._pool.rollout(
            model,
            self._scratch if self.threads > 1 else self._scratch[0],
            states,
            ctrl,
            nstep=nstep,
            initial_warmstart=self._warmstart[:n],
        )
        final = trajectory[:, -1]
        # mujoco.rollout ends an instance's rollout at its first warning and repeats that state to
        # the end: its clock stops short of the nstep timesteps a clean rollout runs.
        behind = states[:, _TIME] + nstep * model.opt.timestep - final[:, _TIME]
        failed = (behind > _CLOCK_TOL * model.opt.timestep) | ~np.isfinite(final).all(1)
        for row, i in enumerate(ids):
            mujoco.mj_setState(model, self.datas[i], final[row], _STATE)
        return failed
