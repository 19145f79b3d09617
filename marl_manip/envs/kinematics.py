"""Batched forward kinematics in torch, read from a compiled ``MjModel``: kinematic-mode physics.

Each end-effector site hangs at the end of a serial chain of bodies from the world. A hinge (or
slide) joint's transform in its body's frame is affine in ``(sin q, 1 - cos q)`` (or ``q``):
``T(q) = A + sin(q) S + (1 - cos(q)) C + q P``, with constant 4x4 matrices ``A, S, C, P`` that
absorb the body offsets (``body_pos``, ``body_quat``), the joint's axis and anchor
(``jnt_axis``, ``jnt_pos``) and its reference ``qpos0``, exactly as ``mj_kinematics`` composes
them; the site offset (``site_pos``) is the point the last link carries. The site position is
then ``T_0(q_0) (T_1(q_1) (... (T_{L-1}(q_{L-1}) site)))``, evaluated from the tip: per link
one batched ``[9, 4] @ [4, B]`` product per arm (``bmm`` on the homogeneous point) and two fused
multiply-adds, into scratch buffers kept per batch size; the sines and cosines of all joints come
from one ``sin`` of ``(q, q + pi / 2)``. No per-instance Python, no NumPy: everything stays on the
device the module was built on.

Shapes: ``*B`` batch dims, ``N`` sites (arms), ``J`` joints per arm.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

__all__ = ["ForwardKinematics"]

_HINGE, _SLIDE = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)


class ForwardKinematics:
    """World positions of end-effector sites from joint angles: ``q [*B, N, J] -> [*B, N, 3]``.

    Args:
        model: the compiled model (read once, at construction).
        site_ids: ``[N]`` site ids, one per arm.
        qpos_adr: ``[N*J]`` qpos addresses of the joints ``q`` holds, arm-major (``q[..., k, j]``
            is qpos address ``qpos_adr[k*J + j]``). Every hinge or slide joint on a site's chain
            must be one of its arm's ``J`` joints.
        device: where the constants live and the computation runs (default: CPU).
        dtype: ``torch.float64`` (default; agrees with ``mj_kinematics`` to ~1e-15 m) or
            ``torch.float32``.

    Raises:
        ValueError: a chain joint that is neither hinge nor slide, or not among ``qpos_adr``'s
            joints of that arm; ``qpos_adr`` not divisible into ``N`` arms.

    Example:
        >>> from marl_manip.envs import CooperativeCarryEnv
        >>> env = CooperativeCarryEnv(num_envs=4, robot="planar3", seed=0)
        >>> _ = env.reset()
        >>> fk = ForwardKinematics(env.model, env._idx["ee_site_ids"], env._idx["qpos_adr"])
        >>> ee = fk(env.joints)  # [4, 2, 3]
        >>> bool(torch.allclose(ee, env.end_effectors, atol=1e-9))
        True
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        site_ids,
        qpos_adr,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        site_ids = np.asarray(site_ids, dtype=np.int64).reshape(-1)
        qpos_adr = np.asarray(qpos_adr, dtype=np.int64).reshape(-1)
        n = len(site_ids)
        if n < 1 or len(qpos_adr) % n:
            raise ValueError(
                f"qpos_adr ({len(qpos_adr)} addresses) must split into {n} arms of equal size"
            )
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        self.n_sites, self.num_joints = n, len(qpos_adr) // n
        chains = [
            _chain_links(
                model, int(site), qpos_adr[k * self.num_joints : (k + 1) * self.num_joints]
            )
            for k, site in enumerate(site_ids)
        ]
        # One length for all chains: shorter ones get identity links at the root.
        length = max(len(links) for links, _ in chains)
        terms = 4 if any(c[3].any() for links, _ in chains for c, _ in links) else 3
        coeffs = np.zeros((length, n, terms, 4, 4))  # [L, N, (A, S, C[, P]), 4, 4]
        coeffs[:, :, 0] = np.eye(4)
        columns = np.zeros((length, n), dtype=np.int64)
        points = np.zeros((n, 4))
        for k, (links, point) in enumerate(chains):
            pad = length - len(links)
            for i, (c, column) in enumerate(links):
                coeffs[pad + i, k], columns[pad + i, k] = c[:terms], column
            points[k] = point
        # Link i maps a point v [3] of its child frame to u = (A v, S v, C v[, P v]) [3 * terms];
        # with (1 - cos q) C = C - cos(q) C the link is A' v + sin(q) S v + cos(q) C' v [+ q P v],
        # A' = A + C, C' = -C: one sine of (q, q + pi / 2) gives both trigonometric factors.
        coeffs[:, :, 0] += coeffs[:, :, 2]
        coeffs[:, :, 2] *= -1.0
        # Link i: weights [L, N, 3 * terms, 4] on the homogeneous point (v, 1).
        stacked = coeffs[..., :3, :].reshape(length, n, 3 * terms, 4)
        tip = stacked[-1] @ points[..., None]  # the last link acts on the fixed site point
        # The constants as float64 NumPy arrays, the one source of both backends (this module's
        # torch path and the fused CPU step, marl_manip/envs/fused_step.py): the links but the last
        # [L - 1, N, 3 * terms, 4], the last link's terms on the site point [N, 3 * terms], the
        # joint column of every link [L, N].
        self.link_weights, self.tip_terms, self.link_columns = stacked[:-1], tip[..., 0], columns
        self.device = torch.device("cpu") if device is None else torch.device(device)
        self.dtype = dtype

        def constant(array: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(array, dtype=dtype).to(self.device)

        # Per link, split once here (indexing costs a dispatch per call): weights [N, 3 * terms, 4];
        # the last link acts on the constant site point: its terms [N, 3, 1] each.
        self._weights = list(constant(self.link_weights).unbind(0))
        self._tip = constant(self.tip_terms[..., None]).split(3, dim=1)
        self._terms = terms
        self._columns = torch.as_tensor(columns).to(self.device)  # [L, N]: q[..., k, column]
        self._identity_columns = bool((columns == np.arange(length)[:, None]).all())
        self._phase = constant(np.array([[0.0], [np.pi / 2]]))  # [2, 1]: sin(q + phase) = sin, cos
        self._workspaces: dict[int, _Workspace] = {}

    def __call__(self, q: torch.Tensor, *, out: torch.Tensor | None = None) -> torch.Tensor:
        """End-effector positions ``[*B, N, 3]`` at joints ``q [*B, N, J]`` (on this module's
        device, in its dtype); written into ``out [*B, N, 3]`` (any strides that view as
        ``[-1, N, 3]``) and returned when given."""
        if q.shape[-2:] != (self.n_sites, self.num_joints):
            raise ValueError(
                f"q must have shape [*B, {self.n_sites}, {self.num_joints}] (arms, joints), "
                f"got {list(q.shape)}"
            )
        batch = q.shape[:-2]
        q = q.to(self.device, self.dtype).reshape(-1, self.n_sites, self.num_joints)
        work = self._workspace(q.shape[0])
        q = q.permute(2, 1, 0)  # [J, N, M]
        if not self._identity_columns:
            q = torch.gather(q, 0, self._columns[..., None].expand(-1, -1, q.shape[-1]))
        q = q.unsqueeze(-2)  # [L, N, 1, M]
        torch.add(q, self._phase, out=work.trig)
        work.trig.sin_()
        if out is None:
            target = work.v.new_empty(work.v.shape)  # [N, 3, M]
        else:
            if out.shape != (*batch, self.n_sites, 3):
                raise ValueError(
                    f"out must have shape {[*batch, self.n_sites, 3]}, got {list(out.shape)}"
                )
            target = out.view(-1, self.n_sites, 3).permute(1, 2, 0)  # [N, 3, M]
        angles = q.unbind(0) if self._terms == 4 else ()
        # Tip first: v = A' v + sin S v + cos C' v [+ q P v], three rows per term.
        terms, last = self._tip, len(work.sin) - 1
        for link in range(last, -1, -1):
            if link < last:  # u = (A' v, S v, C' v[, P v]) [N, 3 * terms, M]
                torch.bmm(self._weights[link], work.point, out=work.u)
                terms = work.terms
            v = target if link == 0 else work.v
            torch.addcmul(terms[0], work.sin[link], terms[1], out=v)
            v.addcmul_(work.cos[link], terms[2])
            if angles:
                v.addcmul_(angles[link], terms[3])
        if out is None:
            return target.permute(2, 0, 1).reshape(*batch, self.n_sites, 3)
        return out

    def _workspace(self, m: int) -> _Workspace:
        """Scratch buffers for ``m`` chains per arm (kept for the few batch sizes last used)."""
        work = self._workspaces.get(m)
        if work is None:
            if len(self._workspaces) >= _WORKSPACES:
                del self._workspaces[next(iter(self._workspaces))]
            work = _Workspace(len(self._columns), self.n_sites, self._terms, m, self._phase)
            self._workspaces[m] = work
        return work


_WORKSPACES = 4  # batch sizes whose scratch buffers stay allocated (the env's, a reset's, ...)


class _Workspace:
    """Buffers of one batch size ``M``: ``trig [L, N, 2, M]`` (sin and cos of every link's angle),
    ``u [N, 3 * terms, M]`` (a link's terms), ``point [N, 4, M]`` (the homogeneous point carried to
    the root; ``v [N, 3, M]`` its coordinates), and their per-link views (slicing costs a dispatch
    per call)."""

    def __init__(self, length: int, n: int, terms: int, m: int, like: torch.Tensor) -> None:
        self.trig = like.new_empty((length, n, 2, m))
        self.u = like.new_empty((n, 3 * terms, m))
        self.point = like.new_ones((n, 4, m))
        self.v = self.point[:, :3]
        self.terms = self.u.split(3, dim=1)
        self.sin = [self.trig[link, :, 0:1] for link in range(length)]  # [N, 1, M] each
        self.cos = [self.trig[link, :, 1:2] for link in range(length)]


def _chain_links(model: mujoco.MjModel, site: int, arm_qpos_adr: np.ndarray) -> tuple:
    """The chain from the world to ``site``: its links ``[(coefficients [4, 4, 4], column)]``, one
    per joint, root first (``column``: the joint's index among ``arm_qpos_adr``), and the site's
    homogeneous position ``[4]`` in the last joint's frame."""
    bodies = []
    body = int(model.site_bodyid[site])
    while body != 0:
        bodies.append(body)
        body = int(model.body_parentid[body])
    columns = {int(adr): j for j, adr in enumerate(arm_qpos_adr)}
    links, pending = [], np.eye(4)  # pending: constant transform not yet folded into a link
    for body in reversed(bodies):
        pending = pending @ _transform(model.body_pos[body], model.body_quat[body])
        start = int(model.body_jntadr[body])
        for joint in range(start, start + int(model.body_jntnum[body])):
            kind = int(model.jnt_type[joint])
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
            if kind not in (_HINGE, _SLIDE):
                raise ValueError(
                    f"joint {name!r} on the chain of site {site} is a {mujoco.mjtJoint(kind).name};"
                    " expected hinge or slide joints only"
                )
            adr = int(model.jnt_qposadr[joint])
            if adr not in columns:
                raise ValueError(
                    f"joint {name!r} (qpos address {adr}) on the chain of site {site} is not one "
                    f"of that arm's joints (qpos addresses {sorted(columns)})"
                )
            links.append((_joint_coefficients(model, joint, pending), columns[adr]))
            pending = np.eye(4)
    if not links:
        raise ValueError(f"site {site} has no joint on its chain to the world; expected an arm")
    return links, pending @ np.append(model.site_pos[site], 1.0)


def _joint_coefficients(model: mujoco.MjModel, joint: int, before: np.ndarray) -> np.ndarray:
    """``(A, S, C, L) [4, 4, 4]`` with ``before @ T_joint(q) = A + sin(q') S + (1 - cos(q')) C +
    q L``, ``q' = q - qpos0``: a hinge rotates about its axis through its anchor, a slide
    translates along its axis (``mj_kinematics``' convention, in the body frame)."""
    axis, anchor = model.jnt_axis[joint], model.jnt_pos[joint]
    q0 = float(model.qpos0[model.jnt_qposadr[joint]])
    out = np.zeros((4, 4, 4))
    if int(model.jnt_type[joint]) == _SLIDE:
        shift = np.zeros((4, 4))
        shift[:3, 3] = axis
        out[0] = before @ (np.eye(4) - q0 * shift)
        out[3] = before @ shift
        return out
    # Rodrigues: R(t) = I + sin(t) K + (1 - cos(t)) K^2, K the cross-product matrix of the axis,
    # and R(q - q0) = R(q) R(-q0) (one axis): T(q) = anchor R(q) R(-q0) anchor^-1.
    k = np.zeros((4, 4))
    k[:3, :3] = [[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]
    reference = np.eye(4)
    reference[:3, :3] = _rotation(axis, -q0)
    right = reference @ _translation(-anchor)
    left = before @ _translation(anchor)
    for i, term in enumerate((np.eye(4), k, k @ k)):  # A, S, C (S and C have no bottom row)
        out[i] = left @ term @ right
    return out


def _translation(vector) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = vector
    return out


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    quat, mat = np.zeros(4), np.zeros(9)
    mujoco.mju_axisAngle2Quat(quat, axis, angle)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def _transform(pos, quat) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=np.float64))
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = mat.reshape(3, 3), pos
    return out
