"""Polymatrix games: per-player utilities plus pairwise payoff tables, and their verification.

A polymatrix game with ``N`` players of ``A`` actions each is given by

- ``utility [*B, N, A]``: ``utility[..., k, a]`` is player ``k``'s own term for playing ``a``;
- ``pairwise [*B, N, N, A, A]``: ``pairwise[..., k, j, a, b]`` is player ``k``'s term when ``k``
  plays ``a`` and ``j`` plays ``b``. The diagonal blocks ``pairwise[..., k, k, :, :]`` are ignored
  (treated as zero).

Player ``k``'s payoff for the joint action ``(a_1, ..., a_N)`` is
``utility[k, a_k] + sum_{j != k} pairwise[k, j, a_k, a_j]``. Against mixed strategies
``pi [*B, N, A]`` (independent across players) it is linear in each other player's strategy, so a
best response costs ``O(N * A^2)`` per player instead of ``O(A^N)``.

Everything here is computed from the payoffs alone (no solver state), so
:func:`polymatrix_gap` verifies any candidate profile independently of how it was found.
"""

from __future__ import annotations

import torch

from ._validation import check_finite, check_tensor

__all__ = [
    "check_polymatrix",
    "polymatrix_payoff_ranges",
    "polymatrix_payoff_vectors",
    "polymatrix_joint_payoff",
    "polymatrix_gap",
    "verify_profiles",
    "polymatrix_to_normal_form",
]

# A strategy row may miss the simplex by this much (absolute, per entry and in its sum) before
# polymatrix_gap refuses it: float32 strategies that sum to 1 up to rounding pass, a row summing
# to 0.99 does not.
DISTRIBUTION_TOL: float = 1e-5


def check_polymatrix(utility: object, pairwise: object) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate a batch of polymatrix games and return ``(utility, pairwise)``.

    Args:
        utility: ``[*B, N, A]``.
        pairwise: ``[*B, N, N, A, A]``, same batch, ``N``, ``A``, dtype and device.

    Raises:
        TypeError: not a float32/float64 tensor, or the dtypes differ.
        ValueError: wrong number of dims, mismatched ``N``/``A``/batch, devices differ, fewer than
            two players or no action, NaN or infinite payoffs (the first bad game is named).
    """
    utility = check_tensor(utility, "utility")
    pairwise = check_tensor(pairwise, "pairwise")
    if utility.dim() < 2:
        raise ValueError(f"utility must have shape [*B, N, A]; got shape {tuple(utility.shape)}")
    n, a = utility.shape[-2], utility.shape[-1]
    batch = utility.shape[:-2]
    expected = (*batch, n, n, a, a)
    if tuple(pairwise.shape) != expected:
        raise ValueError(
            f"pairwise must have shape [*B, N, N, A, A] = {expected} to match utility "
            f"[*B, N, A] = {tuple(utility.shape)}; got {tuple(pairwise.shape)}"
        )
    if utility.dtype != pairwise.dtype:
        raise TypeError(
            f"utility and pairwise must have the same dtype; got {utility.dtype} and "
            f"{pairwise.dtype}"
        )
    if utility.device != pairwise.device:
        raise ValueError(
            f"utility and pairwise must be on one device; got {utility.device} and "
            f"{pairwise.device}"
        )
    if n < 2 or a < 1:
        raise ValueError(
            f"a polymatrix game needs N >= 2 players and A >= 1 actions; got N={n}, A={a}"
        )
    check_finite(utility, "utility", 2)
    check_finite(pairwise, "pairwise", 4)
    return utility, pairwise


def _off_diagonal(pairwise: torch.Tensor) -> torch.Tensor:
    """``pairwise [G, N, N, A, A]`` with its ignored diagonal blocks set to zero."""
    n = pairwise.shape[-3]
    keep = ~torch.eye(n, dtype=torch.bool, device=pairwise.device)
    return pairwise * keep[:, :, None, None].to(pairwise.dtype)


def polymatrix_payoff_vectors(
    utility: torch.Tensor, pairwise: torch.Tensor, strategies: torch.Tensor
) -> torch.Tensor:
    """Expected payoff of each own action against the others' mixtures.

    Args:
        utility: ``[*B, N, A]``.
        pairwise: ``[*B, N, N, A, A]`` (diagonal blocks ignored).
        strategies: ``[*B, N, A]``.

    Returns:
        ``[*B, N, A]``: ``utility[k, a] + sum_{j != k} sum_b pairwise[k, j, a, b] pi_j(b)``.
    """
    return utility + torch.einsum("...kjab,...jb->...ka", _off_diagonal(pairwise), strategies)


def polymatrix_joint_payoff(
    utility: torch.Tensor, pairwise: torch.Tensor, actions: torch.Tensor
) -> torch.Tensor:
    """Each player's payoff ``[*B, N]`` at the joint action ``actions int64 [*B, N]``.

    ``utility[k, a_k] + sum_{j != k} pairwise[k, j, a_k, a_j]``, by gathers (differentiable in
    the payoffs, ``O(N^2)`` per game).
    """
    n, a = utility.shape[-2], utility.shape[-1]
    own = utility.gather(-1, actions.unsqueeze(-1)).squeeze(-1)  # [*B, N]
    lead = actions.shape[:-1]
    rows = actions[..., :, None, None, None].expand(*lead, n, n, 1, a)  # a_k for row k
    picked = pairwise.gather(-2, rows)  # [*B, N, N, 1, A]: pairwise[k, j, a_k, :]
    cols = actions[..., None, :, None, None].expand(*lead, n, n, 1, 1)  # a_j for column j
    pair = picked.gather(-1, cols).reshape(*lead, n, n)
    keep = ~torch.eye(n, dtype=torch.bool, device=pairwise.device)
    return own + (pair * keep).sum(-1)


def polymatrix_payoff_ranges(
    utility: torch.Tensor, pairwise: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact smallest and largest payoff ``[*B, N]`` of each player over all joint actions.

    Given its own action ``a``, player ``k``'s payoff is a sum of terms that each depend on one
    other player's action, so ``max = max_a (utility[k, a] + sum_j max_b pairwise[k, j, a, b])``
    (and likewise the min) without enumerating the ``A^N`` joint actions.
    """
    off = _off_diagonal(pairwise)
    hi = (utility + off.amax(-1).sum(-2)).amax(-1)
    lo = (utility + off.amin(-1).sum(-2)).amin(-1)
    return lo, hi


def check_distributions(strategies: torch.Tensor, batch: torch.Size) -> None:
    """Raise ``ValueError`` naming the first game whose strategies are not distributions."""
    finite = torch.isfinite(strategies).flatten(-2).all(-1)
    nonneg = (strategies >= -DISTRIBUTION_TOL).flatten(-2).all(-1)
    sums = ((strategies.sum(-1) - 1).abs() <= DISTRIBUTION_TOL).all(-1)
    ok = finite & nonneg & sums
    if bool(ok.all()):
        return
    first = int(torch.nonzero(~ok.reshape(-1))[0, 0])
    index = tuple(int(i) for i in torch.unravel_index(torch.tensor(first), batch))
    row = strategies.reshape(-1, *strategies.shape[-2:])[first]
    raise ValueError(
        f"strategies must be probability distributions over each player's actions "
        f"(non-negative, summing to 1 within {DISTRIBUTION_TOL}); game {index} has rows "
        f"summing to {row.sum(-1).tolist()} with min entry {float(row.min())}"
    )


def polymatrix_gap(
    utility: torch.Tensor, pairwise: torch.Tensor, strategies: torch.Tensor, tol: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Verify candidate profiles in float64, from the payoffs alone.

    Args:
        utility: ``[*B, N, A]``.
        pairwise: ``[*B, N, N, A, A]``.
        strategies: ``[*B, N, A]``; each row must be a distribution.
        tol: relative tolerance: a game passes when each player's regret is at most ``tol`` times
            that player's payoff range (exact, from :func:`polymatrix_payoff_ranges`).

    Returns:
        ``(values [*B, N], nash_gap [*B] in payoff units, converged bool[*B])`` where
        ``nash_gap = max_k (max_a v_k(a) - pi_k . v_k)`` with ``v_k`` the payoff vectors.

    Raises:
        ValueError: shapes disagree or a strategy row is not a distribution (the game is named).
    """
    utility, pairwise = check_polymatrix(utility, pairwise)
    strategies = check_tensor(strategies, "strategies")
    if strategies.shape != utility.shape:
        raise ValueError(
            f"strategies must have shape [*B, N, A] = {tuple(utility.shape)}; "
            f"got {tuple(strategies.shape)}"
        )
    return verify_profiles(utility, pairwise, strategies, tol)


def verify_profiles(
    utility: torch.Tensor, pairwise: torch.Tensor, strategies: torch.Tensor, tol: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`polymatrix_gap` for payoffs already validated by :func:`check_polymatrix`.

    The solver's own call (it checked its input once); the strategies are still checked to be
    distributions and everything else is recomputed from the payoffs.
    """
    check_distributions(strategies, utility.shape[:-2])
    u, p, s = utility.double(), pairwise.double(), strategies.double()
    vectors = polymatrix_payoff_vectors(u, p, s)  # [*B, N, A]
    values = (vectors * s).sum(-1)  # [*B, N]
    regret = (vectors.amax(-1) - values).clamp_min(0)  # a mixture never beats its best response
    lo, hi = polymatrix_payoff_ranges(u, p)
    rng = hi - lo
    # Relative regret per player; a constant player (range 0) always passes.
    converged = (regret <= tol * rng).all(-1)
    return values, regret.amax(-1), converged


def polymatrix_to_normal_form(utility: torch.Tensor, pairwise: torch.Tensor) -> torch.Tensor:
    """The full payoff tensor ``[*B, N, A, ..., A]`` (``N`` action dims) of polymatrix games.

    ``out[..., k, a_1, ..., a_N] = utility[k, a_k] + sum_{j != k} pairwise[k, j, a_k, a_j]``.
    Its size is ``N * A^N`` per game: for tests and small games only.
    """
    utility, pairwise = check_polymatrix(utility, pairwise)
    n, a = utility.shape[-2], utility.shape[-1]
    lead = utility.dim() - 2
    players = []
    for k in range(n):
        view = [1] * n
        view[k] = a
        total = utility[..., k, :].reshape(*utility.shape[:lead], *view)
        for j in range(n):
            if j == k:
                continue
            view = [1] * n
            view[k], view[j] = a, a
            block = pairwise[..., k, j, :, :]
            if j < k:  # the tensor's dims are in player order: put j's dim first
                block = block.transpose(-1, -2)
            total = total + block.reshape(*utility.shape[:lead], *view)
        players.append(total.expand(*utility.shape[:lead], *([a] * n)))
    return torch.stack(players, lead)
