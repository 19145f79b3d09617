"""Verification of candidate equilibria: distributions, payoff normalisation, regrets, Nash gap.

Every solver maps each player's payoffs to ``[0, 1]`` with :func:`normalize_payoffs` before it
works (equilibria are invariant to a positive affine map of one player's payoffs), and every
returned profile goes through :func:`bimatrix_gap` (two players) or :func:`profile_gap` (N
players). A profile verifies when each strategy is a probability distribution
(:func:`is_distribution`, within ``DIST_TOL``) *and* each player's regret is at most ``tol`` times
that player's payoff range; regrets alone would pass all-zero "strategies" with gap 0.
"""

from __future__ import annotations

import math

import torch

from .tolerances import DIST_TOL

__all__ = [
    "distribution_error",
    "is_distribution",
    "normalize_payoffs",
    "bimatrix_regrets",
    "bimatrix_gap",
    "payoff_vector",
    "profile_regrets",
    "profile_gap",
]


def distribution_error(pi: torch.Tensor) -> torch.Tensor:
    """How far strategies ``pi [*B, A]`` are from distributions, ``[*B]`` float64: the larger of
    ``|sum(pi) - 1|`` and the most negative entry's magnitude; ``inf`` where an entry is NaN or
    infinite."""
    pi = pi.double()
    err = torch.maximum((pi.sum(-1) - 1).abs(), (-pi).amax(-1).clamp_min(0))
    return torch.where(torch.isfinite(pi).all(-1), err, torch.full_like(err, math.inf))


def is_distribution(pi: torch.Tensor, tol: float = DIST_TOL) -> torch.Tensor:
    """``bool[*B]``: each row of ``pi [*B, A]`` is a distribution within ``tol`` (every entry
    ``>= -tol``, entries summing to 1 within ``tol``, all finite)."""
    return distribution_error(pi) <= tol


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
    dist_tol: float = DIST_TOL,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Verify candidate pairs in float64.

    Args:
        m1, m2: payoffs ``[*B, A1, A2]``.
        pi1, pi2: strategies ``[*B, A1]``, ``[*B, A2]``.
        tol: relative tolerance; a game passes when each player's regret is at most ``tol`` times
            that player's payoff range (``NASH_TOL = 1e-6`` by default upstream).
        dist_tol: both strategies must be distributions within this (:func:`is_distribution`).

    Returns:
        ``(values [*B, 2], nash_gap [*B] in payoff units, converged bool[*B])``; a pair that is
        not a pair of distributions has ``converged=False`` and ``nash_gap=inf``.
    """
    m1 = m1.double()
    m2 = m2.double()
    pi1 = pi1.double()
    pi2 = pi2.double()
    n1, rng1 = normalize_payoffs(m1, 2)
    n2, rng2 = normalize_payoffs(m2, 2)
    r1, r2 = bimatrix_regrets(n1, n2, pi1, pi2)
    dist = is_distribution(pi1, dist_tol) & is_distribution(pi2, dist_tol)
    # Relative regrets: the normalised games have range 1 (or 0 for a constant player).
    converged = (r1 <= tol) & (r2 <= tol) & dist
    gap = torch.maximum(r1 * rng1, r2 * rng2)
    gap = torch.where(dist, gap, torch.full_like(gap, math.inf))
    v1 = (pi1.unsqueeze(-2) @ m1 @ pi2.unsqueeze(-1)).reshape(pi1.shape[:-1])
    v2 = (pi1.unsqueeze(-2) @ m2 @ pi2.unsqueeze(-1)).reshape(pi1.shape[:-1])
    return torch.stack([v1, v2], -1), gap, converged


def payoff_vector(u_i: torch.Tensor, sigmas: list[torch.Tensor], i: int) -> torch.Tensor:
    """Player ``i``'s expected payoff ``[G, A_i]`` of each own action against the others' mixtures
    (``u_i [G, A1, ..., AN]``, ``sigmas[j] [G, A_j]``)."""
    n = len(sigmas)
    acts = "abcdefghijklmnopqrstuvwxy"[:n]
    others = [j for j in range(n) if j != i]
    spec = f"z{acts}," + ",".join(f"z{acts[j]}" for j in others) + f"->z{acts[i]}"
    return torch.einsum(spec, u_i, *[sigmas[j] for j in others])


def profile_regrets(
    u: torch.Tensor, sigmas: list[torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-player regrets and values ``[G, N]`` of the profile ``sigmas`` (``[G, A_i]`` each) in
    games ``u [G, N, A1, ..., AN]``; regrets clamped at 0."""
    vec = [payoff_vector(u[:, i], sigmas, i) for i in range(len(sigmas))]
    values = torch.stack([(v * s).sum(-1) for v, s in zip(vec, sigmas, strict=True)], -1)
    best = torch.stack([v.amax(-1) for v in vec], -1)
    return (best - values).clamp_min(0), values


def profile_gap(
    payoffs: torch.Tensor, sigmas: list[torch.Tensor], tol: float, dist_tol: float = DIST_TOL
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Verify N-player profiles in float64 (the N-player :func:`bimatrix_gap`).

    Args:
        payoffs: ``[G, N, A1, ..., AN]``.
        sigmas: ``N`` strategies ``[G, A_i]``.
        tol: relative regret tolerance (per player, times that player's payoff range).
        dist_tol: every strategy must be a distribution within this.

    Returns:
        ``(values [G, N], nash_gap [G] in payoff units, converged bool[G])``; profiles that are
        not distributions have ``converged=False`` and ``nash_gap=inf``.
    """
    raw = payoffs.double()
    sigmas = [s.double() for s in sigmas]
    n = len(sigmas)
    parts = [normalize_payoffs(raw[:, i], n) for i in range(n)]
    norm = torch.stack([p[0] for p in parts], 1)
    ranges = torch.stack([p[1] for p in parts], 1)  # [G, N]
    reg, _ = profile_regrets(norm, sigmas)
    _, values = profile_regrets(raw, sigmas)
    dist = torch.stack([is_distribution(s, dist_tol) for s in sigmas], -1).all(-1)
    converged = (reg <= tol).all(-1) & dist
    gap = torch.where(
        dist, (reg * ranges).amax(-1), torch.full_like(dist, math.inf, dtype=raw.dtype)
    )
    return values, gap, converged
