"""A scripted reference controller that shows the task is solvable with the discrete action set.

Each robot, independently, linearises its end-effector position with the site Jacobian
``J^k = dp^k/dq^k`` (``mj_jacSite``) and takes the action whose increment, after clipping to the
joint limits, brings the predicted end effector closest to its target, with a damping term
``lambda ||Delta q||^2`` (the damped least-squares objective restricted to the action set). The
targets are a rigid motion of the grasp points, so reaching every position target also reaches the
posture. It reads privileged state (the targets and the physics) from the env, so it is a reference,
not a learner.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch
from tensordict import TensorDictBase

from marl_manip.envs.carry_env import KEYS, CooperativeCarryEnv

__all__ = ["JacobianOracle"]

DAMPING = 1e-3
"""``lambda`` of the damped objective ``||e - J Delta q||^2 + lambda ||Delta q||^2``, m^2/rad^2."""


class JacobianOracle:
    """Policy ``td -> td`` writing ``("agents", "action") [B, N]`` for a
    :class:`CooperativeCarryEnv`.

    Args:
        env: the env whose physics and targets the oracle reads.
        damping: ``lambda`` (default :data:`DAMPING`).

    Example:
        >>> env = CooperativeCarryEnv(num_envs=2, robot="planar3", seed=0)
        >>> rollout = env.rollout(200, policy=JacobianOracle(env))
        >>> bool(rollout["next", "success"].any())
        True
    """

    def __init__(self, env: CooperativeCarryEnv, damping: float = DAMPING) -> None:
        self.env = env
        self.damping = damping
        task = env.task
        step = task.config.delta * task.config.dt
        self._moves = task.increments * step  # [A, J]
        self._dofs = env._idx["dof_adr"].reshape(task.n_agents, task.num_joints)
        self._qpos = env._idx["qpos_adr"]
        self._sites = env._idx["ee_site_ids"]
        self._data = mujoco.MjData(env.model)  # the arms at each instance's joints, in turn
        self._jac = np.zeros((3, env.model.nv))

    def jacobians(self) -> torch.Tensor:
        """End-effector Jacobians w.r.t. each robot's own joints: ``[B, N, 3, J]`` float64, on the
        env's device."""
        env, model, data = self.env, self.env.model, self._data
        joints = env.joints
        q = joints.reshape(env.batch_size[0], -1).cpu().numpy()
        out = np.zeros((env.batch_size[0], env.n_agents, 3, env.task.num_joints))
        for b in range(len(q)):
            data.qpos[self._qpos] = q[b]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)  # mj_jacSite reads cdof and subtree_com
            for k, site in enumerate(self._sites):
                mujoco.mj_jacSite(model, data, self._jac, None, int(site))
                out[b, k] = self._jac[:, self._dofs[k]]
        return torch.from_numpy(out).to(joints.device)

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        env, task = self.env, self.env.task
        q = env.joints  # [B, N, J]
        error = env.targets - env.end_effectors  # [B, N, 3]
        q_next = (q.unsqueeze(2) + self._moves).clamp(  # [B, N, A, J]
            task.joint_low.unsqueeze(1), task.joint_high.unsqueeze(1)
        )
        dq = q_next - q.unsqueeze(2)
        predicted = torch.einsum("bnij,bnaj->bnai", self.jacobians(), dq)  # [B, N, A, 3]
        cost = (error.unsqueeze(2) - predicted).square().sum(-1) + self.damping * dq.square().sum(
            -1
        )
        tensordict.set(KEYS.action, cost.argmin(-1).to(env.device or "cpu"))
        return tensordict
