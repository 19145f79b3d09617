"""Batched support enumeration: the exact reference solver for small bimatrix games.

For every pair of supports ``(S1, S2)`` (all sizes, including unequal ones so that degenerate games
are covered) the indifference equations

    ``M¹[S1, S2] y = v·1,  1ᵀy = 1``   and   ``M²[S1, S2]ᵀ x = w·1,  1ᵀx = 1``

are solved for all games and all pairs of that size at once (minimum-norm least squares via the
pseudo-inverse, so singular systems of degenerate games stay finite), and the candidate is kept
when ``x, y >= 0`` and both regrets are at most ``tol`` on the *whole* game. Cost grows as
``(2**A1 - 1) * (2**A2 - 1)`` support pairs, so games above
``SUPPORT_ENUMERATION_MAX_PAIRS = 70_000`` pairs (larger than 8×8) are refused.

Reachable equilibria: every equilibrium of a nondegenerate game (all are found and the
``selection`` rule picks one); in degenerate games with a continuum of equilibria, the
minimum-norm point of each support pair's solution set.
"""

from __future__ import annotations

import itertools

import torch

from .selection import selection_score
from .tolerances import SUPPORT_ENUMERATION_MAX_PAIRS

# Candidates with an entry below -_NONNEG_TOL are not distributions (x >= 0 fails).
_NONNEG_TOL = 1e-9


def _supports(n: int, k: int, device: torch.device) -> torch.Tensor:
    """All ``k``-subsets of ``range(n)`` as ``int64[C(n, k), k]`` in lexicographic order."""
    return torch.tensor(list(itertools.combinations(range(n), k)), dtype=torch.long, device=device)


def _indifferent_strategy(sub: torch.Tensor) -> torch.Tensor:
    """Solve ``sub @ y = v·1, 1ᵀy = 1`` for ``y [..., k2]`` given ``sub [..., k1, k2]``."""
    *batch, k1, k2 = sub.shape
    a = sub.new_zeros(*batch, k1 + 1, k2 + 1)
    a[..., :k1, :k2] = sub
    a[..., :k1, k2] = -1.0
    a[..., k1, :k2] = 1.0
    b = sub.new_zeros(*batch, k1 + 1, 1)
    b[..., k1, 0] = 1.0
    sol = torch.linalg.pinv(a) @ b
    return sol[..., :k2, 0]


def support_enumeration_flat(
    m1: torch.Tensor,
    m2: torch.Tensor,
    n1: torch.Tensor,
    n2: torch.Tensor,
    selection: str,
    tol: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Enumerate supports of a flat float64 batch ``[G, A1, A2]``.

    Args:
        m1, m2: raw payoffs (selection scores).
        n1, n2: payoffs normalised per player to ``[0, 1]``.
        selection: selection rule.
        tol: relative Nash-gap tolerance a candidate must meet.

    Returns:
        ``(pi1 [G, A1], pi2 [G, A2], found bool[G], num_equilibria int64[G])`` where
        ``num_equilibria`` counts the verified support pairs (an equilibrium with a degenerate
        support can be counted once per pair that yields it).

    Raises:
        ValueError: more than ``SUPPORT_ENUMERATION_MAX_PAIRS`` support pairs.
    """
    g, a1, a2 = m1.shape
    pairs = (2**a1 - 1) * (2**a2 - 1)
    if pairs > SUPPORT_ENUMERATION_MAX_PAIRS:
        raise ValueError(
            f"support enumeration of a {a1}x{a2} game needs {pairs} support pairs, more than "
            f"SUPPORT_ENUMERATION_MAX_PAIRS={SUPPORT_ENUMERATION_MAX_PAIRS}; use "
            "method='lemke_howson'"
        )
    device = m1.device
    best_pi1 = m1.new_full((g, a1), 1.0 / a1)
    best_pi2 = m1.new_full((g, a2), 1.0 / a2)
    best_score = m1.new_full((g,), float("-inf"))
    found = torch.zeros(g, dtype=torch.bool, device=device)
    count = torch.zeros(g, dtype=torch.long, device=device)
    for k1 in range(1, a1 + 1):
        s1 = _supports(a1, k1, device)  # [P1, k1]
        for k2 in range(1, a2 + 1):
            s2 = _supports(a2, k2, device)  # [P2, k2]
            p1, p2 = s1.shape[0], s2.shape[0]
            rows = s1[:, None, :, None].expand(p1, p2, k1, k2)
            cols = s2[None, :, None, :].expand(p1, p2, k1, k2)
            sub1 = n1[:, rows, cols]  # [G, P1, P2, k1, k2]
            sub2 = n2[:, rows, cols]
            y = _indifferent_strategy(sub1)  # [G, P1, P2, k2]
            x = _indifferent_strategy(sub2.transpose(-1, -2))  # [G, P1, P2, k1]
            nonneg = (x >= -_NONNEG_TOL).all(-1) & (y >= -_NONNEG_TOL).all(-1)
            x = x.clamp_min(0)
            y = y.clamp_min(0)
            sx = x.sum(-1, keepdim=True)
            sy = y.sum(-1, keepdim=True)
            ok_sum = (sx[..., 0] > 0.5) & (sy[..., 0] > 0.5)
            x = x / torch.where(sx > 0, sx, torch.ones_like(sx))
            y = y / torch.where(sy > 0, sy, torch.ones_like(sy))
            pi1 = m1.new_zeros(g, p1, p2, a1)
            pi1.scatter_(-1, s1[None, :, None, :].expand(g, p1, p2, k1), x)
            pi2 = m1.new_zeros(g, p1, p2, a2)
            pi2.scatter_(-1, s2[None, None, :, :].expand(g, p1, p2, k2), y)
            pi1 = pi1.reshape(g, p1 * p2, a1)
            pi2 = pi2.reshape(g, p1 * p2, a2)
            u1 = torch.einsum("gij,gpj->gpi", n1, pi2)
            u2 = torch.einsum("gij,gpi->gpj", n2, pi1)
            r1 = u1.amax(-1) - (u1 * pi1).sum(-1)
            r2 = u2.amax(-1) - (u2 * pi2).sum(-1)
            valid = (
                nonneg.reshape(g, p1 * p2) & ok_sum.reshape(g, p1 * p2) & (r1 <= tol) & (r2 <= tol)
            )  # [G, P]
            v1 = torch.einsum("gpi,gij,gpj->gp", pi1, m1, pi2)
            v2 = torch.einsum("gpi,gij,gpj->gp", pi1, m2, pi2)
            score = selection_score(torch.stack([v1, v2], -1), selection)
            score = torch.where(valid, score, torch.full_like(score, float("-inf")))
            cand_score, cand = score.max(-1)
            has = valid.any(-1)
            # Strict improvement keeps the first equilibrium in enumeration order on ties.
            better = has & (~found | (cand_score > best_score))
            idx = torch.arange(g, device=device)
            best_pi1 = torch.where(better[:, None], pi1[idx, cand], best_pi1)
            best_pi2 = torch.where(better[:, None], pi2[idx, cand], best_pi2)
            best_score = torch.where(better, cand_score, best_score)
            found = found | has
            count = count + valid.sum(-1)
    return best_pi1, best_pi2, found, count
