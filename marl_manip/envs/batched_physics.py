"""Many ``MjData`` of one compiled scene: the physics behind the batched env in dynamic mode.

Arrays cross to the caller as NumPy float64 buffers; the end effectors come from the env's torch
forward kinematics of the joints returned here.
"""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["BatchedPhysics"]

# MuJoCo warnings that mean the simulation state is no longer trustworthy.
_FAILURE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
)


class BatchedPhysics:
    """``num_envs`` independent ``MjData`` of one ``MjModel``.

    Args:
        model: the compiled scene.
        num_envs: number of physics instances ``B``.
        arm_qpos_adr: ``[N*J]`` qpos addresses of the arm joints, robot-major.
        arm_actuator_ids: ``[N*J]`` actuator ids, same order as the joints.
        object_qpos_adr: qpos address of the object's free joint (``-1``: none).

    Buffers exchanged with the caller are NumPy float64: joints ``[B, N*J]``.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        num_envs: int,
        *,
        arm_qpos_adr: np.ndarray,
        arm_actuator_ids: np.ndarray,
        object_qpos_adr: int = -1,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.model = model
        self.num_envs = num_envs
        self.datas = [mujoco.MjData(model) for _ in range(num_envs)]
        self._qadr = np.asarray(arm_qpos_adr)
        self._act = np.asarray(arm_actuator_ids)
        self._obj = int(object_qpos_adr)
        self._ctrl_is_arms = np.array_equal(self._act, np.arange(model.nu))

    # ------------------------------------------------------------------ dynamic mode
    def step_servos(self, ctrl: np.ndarray, substeps: int, active: np.ndarray) -> np.ndarray:
        """Set position-servo targets ``ctrl [B, N*J]`` and run ``substeps`` of ``mj_step`` on every
        ``active`` instance. Returns ``failed [B]`` (bool): a MuJoCo divergence warning was raised
        or the state is not finite; failed instances are left as they are, for the caller to
        reset."""
        model = self.model
        failed = np.zeros(self.num_envs, dtype=bool)
        for i in np.flatnonzero(active):
            data = self.datas[i]
            before = sum(data.warning[w].number for w in _FAILURE_WARNINGS)
            if self._ctrl_is_arms:
                data.ctrl[:] = ctrl[i]
            else:
                data.ctrl[self._act] = ctrl[i]
            for _ in range(substeps):
                mujoco.mj_step(model, data)
            after = sum(data.warning[w].number for w in _FAILURE_WARNINGS)
            failed[i] = after != before or not np.isfinite(data.qpos).all()
        return failed

    def joints(self) -> np.ndarray:
        """Current arm joint angles ``[B, N*J]``."""
        return np.stack([data.qpos[self._qadr] for data in self.datas])

    def reset_instances(
        self, env_ids, q: np.ndarray, free_qpos: np.ndarray | None = None, settle_steps: int = 0
    ) -> None:
        """Reset instances ``env_ids`` to joints ``q [len(env_ids), N*J]`` (servo targets too);
        ``free_qpos [len(env_ids), 7]`` places the free object where the scene has one. Then
        ``settle_steps`` of ``mj_step`` while the servos hold ``q`` bring the instance to rest in
        its welds (which keep a small pre-load where noisy joints ``q`` do not fit the home
        grasp)."""
        for row, i in enumerate(env_ids):
            data = self.datas[i]
            mujoco.mj_resetData(self.model, data)
            data.qpos[self._qadr] = q[row]
            if free_qpos is not None:
                data.qpos[self._obj : self._obj + 7] = free_qpos[row]
            data.ctrl[self._act] = q[row]
            mujoco.mj_forward(self.model, data)
            for _ in range(settle_steps):  # the servos hold `q` against gravity meanwhile
                mujoco.mj_step(self.model, data)
