"""Verification of candidate equilibria: payoff normalisation, regrets and the Nash gap.

Every solver maps each player's payoffs to ``[0, 1]`` with :func:`normalize_payoffs` before it
works (equilibria are invariant to a positive affine map of one player's payoffs), and every
returned pair goes through :func:`bimatrix_gap`.
"""

from __future__ import annotations

import math

import torch


def normalize_payoffs(m: torch.Tensor, n_event_dims: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Map each game's payoffs to ``[0, 1]``.

    Args:
        m: payoffs ``[*B, *event]`` of one player.
        n_event_dims: number of trailing action dims.

    Returns:
        ``(normalized [*B, *event], payoff_range [*B])``; a constant game maps to all zeros and
        has range 0. Division (not reciprocal-multiply) keeps tiny ranges finite.
    """
    batch, event = m.shape[: m.dim() - n_event_dims], m.shape[m.dim() - n_event_dims :]
    flat = m.reshape(*batch, math.prod(event))  # explicit size: the batch may be empty
    lo = flat.amin(-1)
    rng = flat.amax(-1) - lo
    view = (*rng.shape, *([1] * n_event_dims))
    safe = torch.where(rng > 0, rng, torch.ones_like(rng))
    normalized = (m - lo.reshape(view)) / safe.reshape(view)
    return normalized, rng


def bimatrix_regrets(
    m1: torch.Tensor, m2: torch.Tensor, pi1: torch.Tensor, pi2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Regrets ``[*B]`` of both players for the pair ``(pi1 [*B, A1], pi2 [*B, A2])``.

    ``regret1 = max_i (M¹ pi2)_i - pi1ᵀ M¹ pi2`` and ``regret2 = max_j (pi1ᵀ M²)_j - pi1ᵀ M² pi2``,
    clamped at 0 (a distribution never beats its best response; negative values are rounding).
    """
    u1 = (m1 @ pi2.unsqueeze(-1)).squeeze(-1)  # [*B, A1]
    u2 = (pi1.unsqueeze(-2) @ m2).squeeze(-2)  # [*B, A2]
    v1 = (pi1 * u1).sum(-1)
    v2 = (pi2 * u2).sum(-1)
    r1 = (u1.amax(-1) - v1).clamp_min(0)
    r2 = (u2.amax(-1) - v2).clamp_min(0)
    return r1, r2


def bimatrix_gap(
    m1: torch.Tensor,
    m2: torch.Tensor,
    pi1: torch.Tensor,
    pi2: torch.Tensor,
    tol: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Verify candidate pairs in float64.

    Args:
        m1, m2: payoffs ``[*B, A1, A2]``.
        pi1, pi2: strategies ``[*B, A1]``, ``[*B, A2]``.
        tol: relative tolerance; a game passes when each player's regret is at most ``tol`` times
            that player's payoff range (``NASH_TOL = 1e-6`` by default upstream).

    Returns:
        ``(values [*B, 2], nash_gap [*B] in payoff units, converged bool[*B])``.
    """
    m1 = m1.double()
    m2 = m2.double()
    pi1 = pi1.double()
    pi2 = pi2.double()
    n1, rng1 = normalize_payoffs(m1, 2)
    n2, rng2 = normalize_payoffs(m2, 2)
    r1, r2 = bimatrix_regrets(n1, n2, pi1, pi2)
    # Relative regrets: the normalised games have range 1 (or 0 for a constant player).
    converged = (r1 <= tol) & (r2 <= tol)
    gap = torch.maximum(r1 * rng1, r2 * rng2)
    v1 = (pi1.unsqueeze(-2) @ m1 @ pi2.unsqueeze(-1)).reshape(pi1.shape[:-1])
    v2 = (pi1.unsqueeze(-2) @ m2 @ pi2.unsqueeze(-1)).reshape(pi1.shape[:-1])
    return torch.stack([v1, v2], -1), gap, converged
