"""Discrete joint-increment action sets: each action index maps to a direction in ``{-1, 0, +1}^J``.

The paper's dynamics ``q_{t+1} = q_t + Delta a * Delta t + eps`` use a discrete joint increment
``Delta a``; an action set is the table of allowed increment directions, scaled by ``delta``
(rad/s).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch

from marl_manip.envs.carry_config import ACTION_SETS

__all__ = ["ACTION_SETS", "increment_table"]


def increment_table(
    kind: str, num_joints: int, joints: Sequence[int] | None = None
) -> torch.Tensor:
    """Build the direction table ``[A, J]`` (float64, entries in ``{-1, 0, 1}``) of an action set.

    * ``"single_joint"``: ``A = 2J + 1``. Action 0 is the no-op; action ``1 + 2j`` moves joint ``j``
      by ``+delta``, action ``2 + 2j`` by ``-delta``.
    * ``"factored"``: ``A = 3^|joints|``, every combination of ``{-1, 0, +1}`` on the chosen
      ``joints`` (default: all); the other joints stay still. Action 0 is the no-op.

    Examples:
        >>> increment_table("single_joint", 2)
        tensor([[ 0.,  0.],
                [ 1.,  0.],
                [-1.,  0.],
                [ 0.,  1.],
                [ 0., -1.]], dtype=torch.float64)
        >>> increment_table("factored", 3, joints=[0, 2]).shape
        torch.Size([9, 3])
    """
    if num_joints < 1:
        raise ValueError(f"num_joints must be >= 1, got {num_joints}")
    if kind == "single_joint":
        if joints is not None:
            raise ValueError("`joints` only applies to actions='factored'")
        table = torch.zeros(2 * num_joints + 1, num_joints, dtype=torch.float64)
        for j in range(num_joints):
            table[1 + 2 * j, j] = 1.0
            table[2 + 2 * j, j] = -1.0
        return table
    if kind == "factored":
        joints = list(range(num_joints)) if joints is None else list(joints)
        bad = [j for j in joints if not 0 <= j < num_joints]
        if bad or len(set(joints)) != len(joints) or not joints:
            raise ValueError(
                f"factored joints must be distinct indices in [0, {num_joints}), got {joints}"
            )
        # Order (0, +1, -1) per joint so that the all-zero combination is action 0.
        combos = torch.tensor(list(itertools.product((0.0, 1.0, -1.0), repeat=len(joints))))
        table = torch.zeros(len(combos), num_joints, dtype=torch.float64)
        table[:, joints] = combos.to(torch.float64)
        return table
    raise ValueError(f"unknown action set {kind!r}; expected one of {ACTION_SETS}")
