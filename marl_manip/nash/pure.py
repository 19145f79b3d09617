"""Vectorised enumeration of pure equilibria from best-response masks.

A joint action ``(i, j)`` is a pure equilibrium when ``i`` is a best response of player 1 to ``j``
and ``j`` one of player 2 to ``i``, up to ``TIE_TOL`` (relative to each player's payoff range).
All ``A1 * A2`` joint actions of all games are checked at once, in the input dtype: cost
``O(B * A1 * A2)``.

Reachable equilibria: every pure equilibrium (none is missed); mixed ones never.
"""

from __future__ import annotations

import torch

from .selection import select_candidates
from .tolerances import TIE_TOL


def best_response_masks(
    m1: torch.Tensor,
    m2: torch.Tensor,
    rng1: torch.Tensor,
    rng2: torch.Tensor,
    tie_tol: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pure-equilibrium mask of games ``[G, A1, A2]``.

    Args:
        m1, m2: payoffs ``[G, A1, A2]``.
        rng1, rng2: each player's payoff range ``[G]`` (max - min).
        tie_tol: relative tie tolerance.

    Returns:
        ``(mask bool[G, A1, A2], col_best [G, 1, A2], row_best [G, A1, 1])`` where ``col_best``
        is player 1's best payoff against each column and ``row_best`` player 2's against each
        row.
    """
    col_best = m1.amax(-2, keepdim=True)
    row_best = m2.amax(-1, keepdim=True)
    # Within tie_tol of the best response (relative to the player's range) counts as best.
    mask = (m1 >= col_best - (tie_tol * rng1)[:, None, None]) & (
        m2 >= row_best - (tie_tol * rng2)[:, None, None]
    )
    return mask, col_best, row_best


def select_pure(
    m1: torch.Tensor, m2: torch.Tensor, mask: torch.Tensor, selection: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat index ``int64[G]`` (``i * A2 + j``) of the selected pure equilibrium, and ``found``.

    ``"first"`` is the first equilibrium in row-major order; ``"welfare"`` maximises
    ``M¹ + M²``, ``"player1"``/``"player2"`` that player's payoff (ties: first in row-major order).
    """
    g, a1, a2 = m1.shape
    flat = mask.reshape(g, a1 * a2)
    if selection == "first":
        score = torch.zeros_like(m1)
    else:
        score = {"welfare": m1 + m2, "player1": m1, "player2": m2}[selection]
    # select_candidates keeps a valid maximiser even when its score is -inf (an overflowing sum).
    return select_candidates(score.reshape(g, a1 * a2), flat)


def pure_equilibria(m1: torch.Tensor, m2: torch.Tensor, tie_tol: float = TIE_TOL) -> torch.Tensor:
    """Mask ``bool[*B, A1, A2]`` of the pure equilibria of games ``m1, m2 [*B, A1, A2]``.

    Two payoffs closer than ``tie_tol`` (``TIE_TOL = 1e-9``) times that player's payoff range
    count as tied, so every joint action of a constant game is an equilibrium.

    Example:
        >>> import torch
        >>> pd = torch.tensor([[3.0, 0.0], [5.0, 1.0]])  # prisoner's dilemma, row player
        >>> pure_equilibria(pd, pd.T)
        tensor([[False, False],
                [False,  True]])
    """
    *batch, a1, a2 = m1.shape
    x1 = m1.reshape(-1, a1, a2)
    x2 = m2.reshape(-1, a1, a2)
    lo1, hi1 = x1.reshape(x1.shape[0], a1 * a2).aminmax(dim=-1)
    lo2, hi2 = x2.reshape(x2.shape[0], a1 * a2).aminmax(dim=-1)
    mask, _, _ = best_response_masks(x1, x2, hi1 - lo1, hi2 - lo2, tie_tol)
    return mask.reshape(*batch, a1, a2)


#: The keys of :func:`pure_profiles`, in the order ``solve_bimatrix`` unpacks them.
PROFILE_KEYS: tuple[str, ...] = ("pi1", "pi2", "values", "gap", "converged")


def pure_profiles(
    index: torch.Tensor,
    found: torch.Tensor,
    stats: dict,
    num_actions: tuple[int, int],
    dtype: torch.dtype,
    tol: float,
) -> dict:
    """One-hot strategies and verification of the selected joint actions of games ``[G]``.

    Args:
        index: flat ``i * A2 + j`` of each game's joint action ``int64[G]``.
        found: ``bool[G]``; games without one get zero strategies and ``converged=False``.
        stats: ``rng1``, ``rng2``, ``regret1``, ``regret2``, ``v1``, ``v2`` (float64 ``[G]``;
            the regrets and payoffs are 0 where not ``found``).
        num_actions: ``(A1, A2)``.
        dtype: dtype of the strategies.
        tol: relative Nash-gap tolerance.

    Returns:
        ``pi1 [G, A1]``, ``pi2 [G, A2]``, ``values [G, 2]``, ``gap [G]`` (the larger regret) and
        ``converged bool[G]`` (each regret at most ``tol`` times that player's range).
    """
    a1, a2 = num_actions
    hit = found.to(dtype).unsqueeze(1)
    pi1 = torch.zeros(index.shape[0], a1, dtype=dtype, device=index.device)
    pi2 = torch.zeros(index.shape[0], a2, dtype=dtype, device=index.device)
    pi1.scatter_(1, (index // a2).unsqueeze(1), hit)
    pi2.scatter_(1, (index % a2).unsqueeze(1), hit)
    r1, r2 = stats["regret1"], stats["regret2"]
    return {
        "pi1": pi1,
        "pi2": pi2,
        "values": torch.stack([stats["v1"], stats["v2"]], -1),
        "gap": torch.maximum(r1, r2),
        "converged": found & (r1 <= tol * stats["rng1"]) & (r2 <= tol * stats["rng2"]),
    }


def pure_stage_torch(
    m1: torch.Tensor, m2: torch.Tensor, tie_tol: float, selection: str, tol: float
) -> dict:
    """Pure-equilibrium stage of games ``[G, A1, A2]`` with torch ops (any device).

    Returns a dict of ``[G]`` tensors: ``index`` (flat ``i * A2 + j`` of the selected pure
    equilibrium, 0 where none), ``found``, ``bad`` (NaN/inf payoffs or an infinite range),
    ``rng1``/``rng2`` (payoff ranges, float64), ``regret1``/``regret2`` and ``v1``/``v2`` (each
    player's regret of the selected joint action and its payoff, float64, 0 where none), and the
    :func:`pure_profiles` of the selected joint actions: ``pi1 [G, A1]``, ``pi2 [G, A2]``,
    ``values [G, 2]``, ``gap``, ``converged``.
    """
    g, a1, a2 = m1.shape
    lo1, hi1 = m1.reshape(g, a1 * a2).aminmax(dim=-1)
    lo2, hi2 = m2.reshape(g, a1 * a2).aminmax(dim=-1)
    rng1, rng2 = hi1 - lo1, hi2 - lo2
    # A NaN or inf payoff makes the game's range non-finite.
    bad = ~(torch.isfinite(rng1) & torch.isfinite(rng2))
    mask, col_best, row_best = best_response_masks(m1, m2, rng1, rng2, tie_tol)
    index, found = select_pure(m1, m2, mask, selection)
    ar = torch.arange(g, device=m1.device)
    r, c = index // a2, index % a2
    v1 = m1[ar, r, c].double()
    v2 = m2[ar, r, c].double()
    stats = {
        "rng1": rng1.double(),
        "rng2": rng2.double(),
        "regret1": torch.where(found, col_best[ar, 0, c].double() - v1, 0.0),
        "regret2": torch.where(found, row_best[ar, r, 0].double() - v2, 0.0),
        "v1": torch.where(found, v1, 0.0),
        "v2": torch.where(found, v2, 0.0),
    }
    return {
        "index": index,
        "found": found,
        "bad": bad,
        **stats,
        **pure_profiles(index, found, stats, (a1, a2), m1.dtype, tol),
    }
