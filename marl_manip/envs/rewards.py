"""Reward structures RS-1 and RS-2 of the seed paper (eqs. 1 and 2) as pure batched torch functions.

Notation (paper, section 2): ``p^k`` is robot k's end-effector position,
``d(p, p') = ||p - p'||_1`` and ``a`` is the absolute angle between ``p^1 - p^2`` and
``p^1_target - p^2_target``.

RS-1 (eq. 1)::

    r^1 = -d(p^1, p^1_target) - kappa_1 * a
    r^2 = -d(p^2, p^2_target) - kappa_2 * a

RS-2 (eq. 2)::

    r^1 = -d(p^1, p^1_target) - d(p^2, p^2_target)
    r^2 = -kappa * a

Generalisation to N >= 3 robots (documented choice of this package):

* the posture deviation ``a`` is the rotation angle of the object from its target orientation, where
  the object's orientation is the rigid rotation that best maps the target grasp points onto the
  current ones (Kabsch). For two points this minimal rotation is exactly the paper's angle between
  ``p^1 - p^2`` and its target, so :func:`object_rotation_angle` reduces to :func:`posture_angle`.
* RS-1: ``r^k = -d(p^k, p^k_target) - kappa_k * a`` with one ``kappa_k`` per robot.
* RS-2: robot 1 carries the whole displacement term ``-sum_k d(p^k, p^k_target)``; robots 2..N share
  the posture term, ``r^k = -kappa / (N - 1) * a``.

With ``sum_k kappa_k = kappa`` both structures give the same system reward
``sum_k r^k = -sum_k d(p^k, p^k_target) - kappa * a`` (the y-axis of the paper's Figure 2),
which :func:`system_reward` returns.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from marl_manip.envs.carry_config import REWARD_STRUCTURES

__all__ = [
    "REWARD_STRUCTURES",
    "l1_distance",
    "posture_angle",
    "object_rotation_angle",
    "rs1",
    "rs2",
    "rs1_from_terms",
    "rs2_from_terms",
    "check_kappa",
    "check_kappas",
    "rewards_from_terms",
    "carry_rewards",
    "system_reward",
]


def l1_distance(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """``d(p, q) = ||p - q||_1`` over the last dim.

    Args:
        p, q: positions ``[*B, 3]`` (any trailing size; broadcastable).

    Returns:
        ``[*B]``.

    Examples:
        >>> l1_distance(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([0.0, 0.0, 0.0]))
        tensor(6.)
    """
    return _sum_last((p - q).abs())


def _sum_last(x: torch.Tensor) -> torch.Tensor:
    """``x.sum(-1)``; a short last dim (coordinates) is added up slice by slice: torch's reduction
    over 3 entries costs ~10x more than two elementwise adds at 4,096 rows (one thread)."""
    if x.shape[-1] > _UNROLL:
        return x.sum(-1)
    parts = x.unbind(-1)
    if len(parts) < 2:
        return x.sum(-1)
    total = parts[0] + parts[1]
    for part in parts[2:]:
        total += part
    return total


_UNROLL = 4  # longest last dim _sum_last adds up slice by slice


def _angle_between(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    # atan2(|u x v|, u.v) is accurate near 0 and pi, where arccos of a normalised dot product
    # is not, and is 0 (not NaN) when either vector is zero.
    cross = torch.linalg.vector_norm(torch.linalg.cross(u, v, dim=-1), dim=-1)
    return torch.atan2(cross, _sum_last(u * v))


def posture_angle(
    p1: torch.Tensor, p2: torch.Tensor, p1_target: torch.Tensor, p2_target: torch.Tensor
) -> torch.Tensor:
    """The paper's ``a``: absolute angle (radians, in ``[0, pi]``) between ``p1 - p2`` and
    ``p1_target - p2_target``.

    Args:
        p1, p2, p1_target, p2_target: positions ``[*B, 3]``.

    Returns:
        ``[*B]``.

    Examples:
        >>> x, y, o = torch.tensor([1.0, 0, 0]), torch.tensor([0, 1.0, 0]), torch.zeros(3)
        >>> posture_angle(x, o, y, o)  # a quarter turn
        tensor(1.5708)
    """
    return _angle_between(p1 - p2, p1_target - p2_target)


def _kabsch_rotation(points: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Proper rotation ``R [*B, 3, 3]`` minimising
    ``sum_k ||R (t_k - t_mean) - (p_k - p_mean)||^2``."""
    p = points - points.mean(-2, keepdim=True)
    t = target - target.mean(-2, keepdim=True)
    h = t.transpose(-1, -2) @ p  # [*B, 3, 3]
    u, _, vh = torch.linalg.svd(h)
    det = torch.linalg.det(vh.transpose(-1, -2) @ u.transpose(-1, -2))
    ones = torch.ones_like(det)
    fix = torch.diag_embed(torch.stack([ones, ones, torch.sign(det) + (det == 0)], -1))
    return vh.transpose(-1, -2) @ fix @ u.transpose(-1, -2)


def object_rotation_angle(points: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Rotation angle (radians, ``[0, pi]``) of the carried object from its target orientation.

    Args:
        points: current grasp points (end effectors) ``[*B, N, 3]``.
        target: target grasp points ``[*B, N, 3]``.

    Returns:
        ``[*B]``. For ``N == 2`` this is exactly :func:`posture_angle` of the two points.
    """
    if points.shape != target.shape:
        raise ValueError(
            f"points and target must have the same shape, got {tuple(points.shape)} and "
            f"{tuple(target.shape)}"
        )
    if points.shape[-2] < 2:
        raise ValueError(f"need at least 2 grasp points, got shape {tuple(points.shape)}")
    if points.shape[-2] == 2:  # posture_angle, as p^2 - p^1 against its target: the same angle
        return _angle_between(points.diff(dim=-2).squeeze(-2), target.diff(dim=-2).squeeze(-2))
    rot = _kabsch_rotation(points, target)
    trace = rot.diagonal(dim1=-2, dim2=-1).sum(-1)
    # (trace - 1) / 2 is cos(angle); clamp float residue outside [-1, 1] instead of returning NaN.
    return torch.acos(((trace - 1) / 2).clamp(-1.0, 1.0))


def rs1(
    p: torch.Tensor, p_target: torch.Tensor, kappas: Sequence[float] | torch.Tensor
) -> torch.Tensor:
    """RS-1 (eq. 1): ``r^k = -d(p^k, p^k_target) - kappa_k * a``.

    Args:
        p: end effectors ``[*B, N, 3]``; p_target: targets ``[*B, N, 3]``.
        kappas: ``N`` positive weights (the paper's ``kappa_1, kappa_2``).

    Returns:
        rewards ``[*B, N]``.

    Examples:
        >>> p = torch.tensor([[0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]])
        >>> rs1(p, p + torch.tensor([0.0, 0.0, 0.1]), kappas=(0.5, 0.5))
        tensor([-0.1000, -0.1000])
    """
    kappas = check_kappas(kappas, p.shape[-2]).to(p)
    return rs1_from_terms(l1_distance(p, p_target), object_rotation_angle(p, p_target), kappas)


def rs2(p: torch.Tensor, p_target: torch.Tensor, kappa: float) -> torch.Tensor:
    """RS-2 (eq. 2): robot 1 gets ``-sum_k d(p^k, p^k_target)``, the others ``-kappa / (N-1) * a``.

    Args:
        p: end effectors ``[*B, N, 3]``; p_target: targets ``[*B, N, 3]``.
        kappa: positive posture weight.

    Returns:
        rewards ``[*B, N]``; for ``N == 2`` exactly ``(-d1 - d2, -kappa * a)``.
    """
    check_kappa(kappa)
    return rs2_from_terms(l1_distance(p, p_target), object_rotation_angle(p, p_target), kappa)


def rs1_from_terms(dist: torch.Tensor, angle: torch.Tensor, kappas: torch.Tensor) -> torch.Tensor:
    """RS-1 from its constituents: distances ``[*B, N]``, posture angle ``[*B]``, ``kappas [N]``."""
    return torch.addcmul(dist, kappas, angle.unsqueeze(-1)).neg_()  # -(d + kappa a): 2 ops, not 3


def rs2_from_terms(dist: torch.Tensor, angle: torch.Tensor, kappa: float) -> torch.Tensor:
    """RS-2 from its constituents: distances ``[*B, N]``, posture angle ``[*B]`` -> ``[*B, N]``."""
    n = dist.shape[-1]
    posture = (-kappa / (n - 1)) * angle.unsqueeze(-1).expand(*angle.shape, n - 1)
    return torch.cat([-dist.sum(-1, keepdim=True), posture], -1)


def rewards_from_terms(
    structure: str,
    dist: torch.Tensor,
    angle: torch.Tensor,
    *,
    kappa: float,
    kappas: torch.Tensor | None,
) -> torch.Tensor:
    """Per-robot rewards ``[*B, N]`` of the named structure from its terms: distances
    ``dist [*B, N]`` and posture angle ``angle [*B]``; RS-1 weighs the angle by ``kappas [N]``
    (checked, e.g. by :func:`check_kappas`), RS-2 by ``kappa``."""
    if structure == "rs1":
        return rs1_from_terms(dist, angle, kappas)
    if structure == "rs2":
        return rs2_from_terms(dist, angle, kappa)
    raise ValueError(f"unknown reward structure {structure!r}; expected one of {REWARD_STRUCTURES}")


def carry_rewards(
    structure: str,
    p: torch.Tensor,
    p_target: torch.Tensor,
    *,
    kappa: float,
    kappas: Sequence[float] | None = None,
) -> torch.Tensor:
    """Per-robot rewards ``[*B, N]`` of the named structure (``"rs1"`` or ``"rs2"``).

    For RS-1, ``kappas`` defaults to ``kappa / N`` each, so that ``sum_k kappa_k = kappa`` as in the
    paper.
    """
    weights = None
    if structure == "rs1":
        n = p.shape[-2]
        weights = check_kappas(kappas if kappas is not None else [kappa / n] * n, n).to(p)
    elif structure == "rs2":
        check_kappa(kappa)
    dist, angle = l1_distance(p, p_target), object_rotation_angle(p, p_target)
    return rewards_from_terms(structure, dist, angle, kappa=kappa, kappas=weights)


def system_reward(rewards: torch.Tensor) -> torch.Tensor:
    """The system-wide reward ``sum_k r^k`` (``[*B, N] -> [*B]``), Figure 2's y-axis."""
    return rewards.sum(-1)


def check_kappa(kappa: float) -> None:
    """Raises ``ValueError`` unless the RS-2 posture weight ``kappa`` is positive."""
    if not kappa > 0:
        raise ValueError(f"kappa must be > 0, got {kappa}")


def check_kappas(kappas, n: int) -> torch.Tensor:
    """``kappas`` as a float64 tensor ``[n]``; raises ``ValueError`` unless there are ``n``
    positive values."""
    kappas = torch.as_tensor(kappas, dtype=torch.float64)
    if kappas.shape != (n,):
        raise ValueError(f"expected {n} kappas (one per robot), got shape {tuple(kappas.shape)}")
    if not bool((kappas > 0).all()):
        raise ValueError(f"every kappa must be > 0, got {kappas.tolist()}")
    return kappas
