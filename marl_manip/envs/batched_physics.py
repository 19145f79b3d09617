"""Many ``MjData`` of one compiled scene, stepped on a pool of threads: dynamic mode's physics.

Every instance's state lives in one NumPy array ``[B, nstate]`` (``mj_getState`` layout,
``mjSTATE_FULLPHYSICS``: time, qpos, qvel, act, history, plugin state) and its controls in another
``[B, nu]``. A step advances all of them at once with one call of a persistent
``mujoco.rollout.Rollout`` (MuJoCo's C++ batch stepping: ``nstep`` substeps inside MuJoCo, the GIL
released, instances spread over a persistent pool of threads, each with its own scratch
``MjData``) straight from and into preallocated arrays: no per-instance Python, no copies in or out
of ``MjData``. An instance's result depends only on its own state and controls, never on the
thread that stepped it, so any thread count gives the same numbers.

Each instance also has its own ``MjData`` (:attr:`BatchedPhysics.datas`), kept in step with the
arrays lazily: reading :attr:`~BatchedPhysics.datas` first writes the latest states into them, and
the next step reads them back, so what a caller reads there is current and what it writes there
(a state, a control) is what the next step starts from.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout

from marl_manip.checks import is_int

__all__ = ["BatchedPhysics"]

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # time, qpos, qvel, act, history, plugin state
_CONTROL = mujoco.mjtState.mjSTATE_CTRL  # what a rollout's control arrays hold
_TIME = 0  # the first entry of a FULLPHYSICS state
_CLOCK_TOL = 0.5  # in timesteps: a rollout's clock that fell behind this much stopped on a warning


class BatchedPhysics:
    """``num_envs`` independent instances of one ``MjModel``, stepped ``threads`` at a time.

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
        if not is_int(threads) or threads < 1:
            raise ValueError(f"threads must be an int >= 1, got {threads!r}")
        self.model = model
        self.num_envs = num_envs
        self.threads = threads
        self._datas = [mujoco.MjData(model) for _ in range(num_envs)]
        qadr = np.asarray(arm_qpos_adr)
        self._qadr, self._act = qadr, np.asarray(arm_actuator_ids)
        self._dadr = qadr if arm_dof_adr is None else np.asarray(arm_dof_adr)
        self._obj = int(object_qpos_adr)
        # Columns of the arm joints' positions and velocities in a state row.
        qpos0 = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_TIME)
        self._qpos_cols = qpos0 + self._qadr
        self._qvel_cols = qpos0 + model.nq + self._dadr
        self._pool = rollout.Rollout(nthread=threads if threads > 1 else 0)
        self._scratch = [mujoco.MjData(model) for _ in range(threads)]  # one per pool thread
        self._models = [model] * num_envs  # the rollout takes one model per instance
        nstate = mujoco.mj_stateSize(model, _STATE)
        self._state = np.zeros((num_envs, nstate))  # every instance's state, in step order
        self._ctrl = np.zeros((num_envs, model.nu))  # and its servo targets
        self._warmstart = np.zeros((num_envs, model.nv))  # every rollout starts its solver cold
        self._buffers: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # per nstep: ctrl, states
        self._views: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}  # (n, nstep)
        # Which copy is behind: the MjData (after a step) or the arrays (after `datas` was read).
        self._datas_behind = False
        self._arrays_behind = True
        self._pull()

    @property
    def datas(self) -> list[mujoco.MjData]:
        """Every instance's ``MjData``, holding its current state and controls (derived
        quantities as the last ``mj_forward`` on it left them). Writes to a state or a control here
        are what the next step starts from; read this property again after a step."""
        if self._datas_behind:
            for i, data in enumerate(self._datas):
                mujoco.mj_setState(self.model, data, self._state[i], _STATE)
                data.ctrl[:] = self._ctrl[i]
            self._datas_behind = False
        self._arrays_behind = True  # the caller may write to them
        return self._datas

    def step_servos(self, ctrl: np.ndarray, substeps: int, active: np.ndarray) -> np.ndarray:
        """Set position-servo targets ``ctrl [B, N*J]`` and run ``substeps`` of ``mj_step`` on every
        ``active`` instance. Returns ``failed [B]`` (bool): MuJoCo raised a warning (a diverged
        state, which it resets, or a full constraint buffer) or the state is not finite; failed
        instances are left as they are, for the caller to reset."""
        self._pull()
        failed = np.zeros(self.num_envs, dtype=bool)
        if active.all():
            self._ctrl[:, self._act] = ctrl
            failed[:] = self._advance(None, substeps)
        else:
            ids = np.flatnonzero(active)
            self._ctrl[np.ix_(ids, self._act)] = ctrl[ids]
            failed[ids] = self._advance(ids, substeps)
        return failed

    def joints(self) -> np.ndarray:
        """Current arm joint angles ``[B, N*J]``."""
        self._pull()
        return self._state[:, self._qpos_cols]

    def joint_velocities(self) -> np.ndarray:
        """Current arm joint velocities ``[B, N*J]`` (rad/s)."""
        self._pull()
        return self._state[:, self._qvel_cols]

    def reset_instances(
        self, env_ids, q: np.ndarray, free_qpos: np.ndarray | None = None, settle_steps: int = 0
    ) -> None:
        """Reset instances ``env_ids`` to joints ``q [len(env_ids), N*J]`` (servo targets too);
        ``free_qpos [len(env_ids), 7]`` places the free object where the scene has one. Then
        ``settle_steps`` of ``mj_step`` while the servos hold ``q`` bring the instance to rest in
        its welds (which keep a small pre-load where noisy joints ``q`` do not fit the home
        grasp); the instances' ``MjData`` are then up to date (``mj_forward``)."""
        ids = np.asarray(env_ids, dtype=np.int64)
        self._pull()
        model = self.model
        for row, i in enumerate(ids):
            data = self._datas[i]
            mujoco.mj_resetData(model, data)
            data.qpos[self._qadr] = q[row]
            if free_qpos is not None:
                data.qpos[self._obj : self._obj + 7] = free_qpos[row]
            data.ctrl[self._act] = q[row]
            mujoco.mj_getState(model, data, self._state[i], _STATE)
            self._ctrl[i] = data.ctrl
        if settle_steps and len(ids):  # the servos hold `q` against gravity meanwhile
            self._advance(ids, settle_steps)
        for i in ids:
            mujoco.mj_setState(model, self._datas[i], self._state[i], _STATE)
            mujoco.mj_forward(model, self._datas[i])

    def close(self) -> None:
        """Stop the thread pool (the ``MjData`` stay readable)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def _pull(self) -> None:
        """Read the states and controls back from the ``MjData`` if a caller had them."""
        if self._arrays_behind:
            for i, data in enumerate(self._datas):
                mujoco.mj_getState(self.model, data, self._state[i], _STATE)
                self._ctrl[i] = data.ctrl
            self._arrays_behind = False

    def _advance(self, ids: np.ndarray | None, nstep: int) -> np.ndarray:
        """``nstep`` of ``mj_step`` on instances ``ids`` (``None``: all) with their controls held,
        in one threaded rollout from and into the state arrays. Returns ``failed [len(ids)]``."""
        if self._pool is None:
            raise RuntimeError("BatchedPhysics was closed; its thread pool is gone")
        state0 = self._state if ids is None else self._state[ids]
        n = len(state0)
        if n == 0:
            return np.zeros(0, dtype=bool)
        ctrl, states = self._rollout_buffers(n, nstep)
        ctrl[:] = (self._ctrl if ids is None else self._ctrl[ids])[:, None, :]
        self._pool.rollout(
            self._models[:n],
            self._scratch,
            state0,
            ctrl,
            control_spec=_CONTROL,
            skip_checks=True,
            nstep=nstep,
            initial_warmstart=self._warmstart[:n],
            state=states,
            sensordata=None,
            chunk_size=1,
        )
        final = states[:, -1]
        # mujoco.rollout ends an instance's rollout at its first warning and repeats that state to
        # the end: its clock stops short of the nstep timesteps a clean rollout runs.
        timestep = self.model.opt.timestep
        behind = state0[:, _TIME] + nstep * timestep - final[:, _TIME]
        failed = (behind > _CLOCK_TOL * timestep) | ~np.isfinite(final).all(1)
        if ids is None:
            self._state[:] = final
        else:
            self._state[ids] = final
        self._datas_behind = True
        return failed

    def _rollout_buffers(self, n: int, nstep: int) -> tuple[np.ndarray, np.ndarray]:
        """C-contiguous ``ctrl [n, nstep, nu]`` and ``states [n, nstep, nstate]`` for a rollout
        of ``n`` instances (views of buffers kept per ``nstep``: the rollout writes its outputs
        through the pointers it is given, so they must not be copies)."""
        views = self._views.get((n, nstep))
        if views is not None:
            return views
        if nstep not in self._buffers:
            b = self.num_envs
            self._buffers[nstep] = (
                np.empty(b * nstep * self.model.nu),
                np.empty(b * nstep * self._state.shape[1]),
            )
        ctrl, states = self._buffers[nstep]
        nu, nstate = self.model.nu, self._state.shape[1]
        views = (
            ctrl[: n * nstep * nu].reshape(n, nstep, nu),
            states[: n * nstep * nstate].reshape(n, nstep, nstate),
        )
        self._views[(n, nstep)] = views
        return views
