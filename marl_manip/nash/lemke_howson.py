"""Batched Lemke–Howson with the lexicographic minimum-ratio test, in torch.

The formulation follows QuantEcon's ``lemke_howson`` (von Stengel's tableau form). With payoffs
mapped to ``[1, 2]`` (positive, so both best-response polytopes are bounded), player 1's polytope
``{x >= 0 : M²ᵀx <= 1}`` and player 2's ``{y >= 0 : M¹y <= 1}`` are kept as two tableaux per game::

    T0 [G, A2, A1 + A2 + 1] = [ M²ᵀ | I_A2 | 1 ]   basis0 = slacks  A1 .. A1+A2-1
    T1 [G, A1, A1 + A2 + 1] = [ I_A1 | M¹  | 1 ]   basis1 = slacks  0  .. A1-1

Labels ``0 .. A1-1`` are player 1's actions, ``A1 .. A1+A2-1`` player 2's. From an initial
``label`` the path drops that label and pivots alternately in ``T0`` and ``T1`` (complementary
pivoting) until the label leaves a basis again; the normalised basic values are then an
equilibrium. All games of a batch pivot in lockstep: one half-step is a handful of batched tensor
ops on ``[G_active, rows, cols]``, finished games are dropped from the working set as they end.

Leaving row (the lexicographic minimum-ratio test): among rows with a pivot-column entry above
``PIVOT_TOL = 1e-10``, take the smallest ratio ``rhs / entry``; ratios within ``RATIO_TOL =
1e-13`` of it are tied, and ties are broken by comparing ``T[:, j] / entry`` for the slack columns
``j`` in increasing order (the rows of ``[rhs | basis inverse]`` are linearly independent, so this
lexicographic order is strict). A naive first-index tie break can cycle on degenerate games; the
lexicographic rule cannot (see ``tests/nash/test_lemke_howson.py``). The pivot row is *divided* by
the pivot entry (no reciprocal-multiply, so tiny pivots stay finite) and the pivot column is reset
to an exact unit vector after each pivot.

Reachable equilibria: the path from label ``k`` ends at one equilibrium determined by ``k`` (in
nondegenerate games, those reachable from the artificial equilibrium; the A1 + A2 labels reach at
most A1 + A2 distinct ones, and some equilibria, e.g. the middle one of a 3-equilibrium 2×2 game,
are unreachable by any label).
"""

from __future__ import annotations

import torch

from .numba_backend import lemke_howson_numba
from .tolerances import MAX_PIVOTS, PIVOT_TOL, RATIO_TOL

# Compact the working set once at least this fraction of its games has finished.
_COMPACT_FRACTION = 0.25


def _extract(t0, t1, b0, b1, m: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mixed actions from finished tableaux.

    Args:
        t0: ``[g, n, C]``, t1: ``[g, m, C]``; b0: ``int64[g, n]``, b1: ``int64[g, m]``.

    Returns:
        ``(x [g, m], y [g, n])`` normalised to sum 1 (uniform if a path failed to leave 0).
    """
    g = t0.shape[0]
    out = t0.new_zeros(g, m + n + 1)
    # Player 1's variables are basic in T0 with labels < m; other rows go to the dump slot m + n.
    idx0 = torch.where(b0 < m, b0, torch.full_like(b0, m + n))
    out.scatter_add_(1, idx0, t0[:, :, -1])
    idx1 = torch.where(b1 >= m, b1, torch.full_like(b1, m + n))
    out.scatter_add_(1, idx1, t1[:, :, -1])
    x = out[:, :m].clamp_min(0)
    y = out[:, m : m + n].clamp_min(0)
    sx = x.sum(1, keepdim=True)
    sy = y.sum(1, keepdim=True)
    x = torch.where(sx > 0, x / torch.where(sx > 0, sx, 1.0), 1.0 / m)
    y = torch.where(sy > 0, y / torch.where(sy > 0, sy, 1.0), 1.0 / n)
    return x, y


def _leaving_row(
    t: torch.Tensor,
    col: torch.Tensor,
    slack_start: int,
    pivot_tol: float,
    ratio_tol: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Lexicographic minimum-ratio test for every game of the working set.

    Args:
        t: tableaux ``[g, R, C]`` (not modified).
        col: pivot-column entries ``[g, R]``.
        slack_start: first slack column of this tableau (its ``R`` slack columns are contiguous).

    Returns:
        ``(row int64[g], found bool[g])``; ``found`` is False where no entry exceeds ``pivot_tol``
        (an unbounded ray, impossible for positive payoffs except through rounding).
    """
    eligible = col > pivot_tol  # only strictly positive entries bound the step
    safe = torch.where(eligible, col, torch.ones_like(col))
    inf = torch.tensor(float("inf"), dtype=t.dtype, device=t.device)
    ratio = torch.where(eligible, t[:, :, -1] / safe, inf)
    rmin = ratio.amin(1, keepdim=True)
    cand = eligible & (ratio <= rmin + ratio_tol)  # within RATIO_TOL of the minimum: tied
    tied = cand.sum(1) > 1
    if bool(tied.any()):
        sel = torch.nonzero(tied).squeeze(1)
        sub_cand = cand[sel]
        sub_t = t[sel]
        sub_safe = safe[sel]
        for j in range(slack_start, slack_start + t.shape[1]):
            # The slack column of the entering variable gives ratio 1 for every row: no-op.
            r = torch.where(sub_cand, sub_t[:, :, j] / sub_safe, inf)
            sub_cand = sub_cand & (r <= r.amin(1, keepdim=True) + ratio_tol)
            if bool((sub_cand.sum(1) <= 1).all()):
                break
        cand = cand.clone()
        cand[sel] = sub_cand
    row = cand.to(torch.uint8).argmax(1)  # first remaining candidate
    return row, eligible.any(1)


def _pivot(t: torch.Tensor, basis: torch.Tensor, piv: torch.Tensor, row: torch.Tensor, col):
    """Pivot every tableau of the working set in place.

    Args:
        t: ``[g, R, C]`` modified in place.
        basis: ``int64[g, R]`` modified in place (``basis[row] = piv``).
        piv: ``int64[g]`` entering variable.
        row: ``int64[g]`` leaving row.
        col: ``[g, R]`` pivot-column entries (before the pivot).

    Returns:
        ``int64[g]`` the leaving variable (the next entering one).
    """
    g, r, _ = t.shape
    ar = torch.arange(g, device=t.device)
    pivot_row = t[ar, row] / col[ar, row].unsqueeze(1)  # divide, not reciprocal-multiply
    t.addcmul_(col.unsqueeze(2), pivot_row.unsqueeze(1), value=-1.0)
    t[ar, row] = pivot_row
    # Clean float residue: the entering column is exactly the unit vector e_row.
    t.scatter_(2, piv.view(g, 1, 1).expand(g, r, 1), 0.0)
    t[ar, row, piv] = 1.0
    leaving = basis[ar, row]
    basis[ar, row] = piv
    return leaving


def _lemke_howson_player1_labels(
    p1: torch.Tensor,
    p2: torch.Tensor,
    labels: torch.Tensor,
    max_pivots: int,
    pivot_tol: float,
    ratio_tol: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Lemke–Howson paths from player-1 labels (``0 <= label < A1``) of positive games.

    Args:
        p1, p2: float64 payoffs ``[G, m, n]`` with all entries positive.
        labels: ``int64[G]`` in ``[0, m)``.

    Returns:
        ``(x [G, m], y [G, n], path_ok bool[G], num_iter int64[G])``.
    """
    g, m, n = p1.shape
    c = m + n + 1
    device, dtype = p1.device, p1.dtype
    t0 = torch.zeros(g, n, c, dtype=dtype, device=device)
    t0[:, :, :m] = p2.transpose(1, 2)
    t0[:, :, m : m + n] = torch.eye(n, dtype=dtype, device=device)
    t0[:, :, -1] = 1.0
    t1 = torch.zeros(g, m, c, dtype=dtype, device=device)
    t1[:, :, :m] = torch.eye(m, dtype=dtype, device=device)
    t1[:, :, m : m + n] = p1
    t1[:, :, -1] = 1.0
    b0 = (m + torch.arange(n, device=device)).expand(g, n).clone()
    b1 = torch.arange(m, device=device).expand(g, m).clone()

    x_out = torch.full((g, m), 1.0 / m, dtype=dtype, device=device)
    y_out = torch.full((g, n), 1.0 / n, dtype=dtype, device=device)
    ok_out = torch.zeros(g, dtype=torch.bool, device=device)
    iters_out = torch.zeros(g, dtype=torch.long, device=device)

    ids = torch.arange(g, device=device)  # global index of each working-set game
    piv = labels.clone()
    lab = labels.clone()
    done = torch.zeros(g, dtype=torch.bool, device=device)
    step = 0
    while ids.numel() > 0:
        player = step % 2
        t, basis, slack_start = (t0, b0, m) if player == 0 else (t1, b1, 0)
        col = t.gather(2, piv.view(-1, 1, 1).expand(-1, t.shape[1], 1)).squeeze(2)
        row, found = _leaving_row(t, col, slack_start, pivot_tol, ratio_tol)
        leaving = _pivot(t, basis, piv, row, col)
        piv = leaving
        step += 1
        finished = ~done & (leaving == lab) & found
        failed = ~done & (~found | (step >= max_pivots)) & ~finished
        ended = finished | failed
        if bool(ended.any()):
            e = torch.nonzero(ended).squeeze(1)
            x, y = _extract(t0[e], t1[e], b0[e], b1[e], m, n)
            gid = ids[e]
            x_out[gid] = x
            y_out[gid] = y
            ok_out[gid] = finished[e]
            iters_out[gid] = step
            done = done | ended
            n_done = int(done.sum())
            if n_done >= _COMPACT_FRACTION * ids.numel() or n_done == ids.numel():
                keep = torch.nonzero(~done).squeeze(1)
                ids, piv, lab, done = ids[keep], piv[keep], lab[keep], done[keep]
                t0, t1, b0, b1 = t0[keep], t1[keep], b0[keep], b1[keep]
    return x_out, y_out, ok_out, iters_out


def lemke_howson_flat(
    n1: torch.Tensor,
    n2: torch.Tensor,
    labels: torch.Tensor,
    *,
    max_pivots: int = MAX_PIVOTS,
    pivot_tol: float = PIVOT_TOL,
    ratio_tol: float = RATIO_TOL,
    backend: str = "torch",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Run one Lemke–Howson path per game of a flat batch.

    Args:
        n1, n2: float64 payoffs ``[G, A1, A2]`` normalised to ``[0, 1]`` per player.
        labels: ``int64[G]`` initial dropped label of each game, in ``[0, A1 + A2)``.
        max_pivots: pivot cap per path (``MAX_PIVOTS = 2000``).
        pivot_tol: ``PIVOT_TOL = 1e-10``.
        ratio_tol: ``RATIO_TOL = 1e-13``.
        backend: ``"torch"`` (all games in lockstep as batched tensor ops; CPU or CUDA) or
            ``"numba"`` (CPU only: the same algorithm compiled, one path per game in parallel,
            see :mod:`marl_manip.nash.numba_backend`).

    Returns:
        ``(pi1 [G, A1], pi2 [G, A2], path_ok bool[G], num_iter int64[G])``. ``path_ok`` says the
        path ended by the rule; the pair still has to be verified by the caller.

    Example:
        >>> import torch
        >>> mp = torch.tensor([[[1.0, 0.0], [0.0, 1.0]]], dtype=torch.float64)  # matching pennies
        >>> pi1, pi2, ok, it = lemke_howson_flat(mp, 1 - mp, torch.tensor([0]))
        >>> pi1
        tensor([[0.5000, 0.5000]], dtype=torch.float64)
        >>> pi2
        tensor([[0.5000, 0.5000]], dtype=torch.float64)
        >>> ok
        tensor([True])
    """
    g, a1, a2 = n1.shape
    pi1 = n1.new_empty(g, a1)
    pi2 = n1.new_empty(g, a2)
    ok = torch.zeros(g, dtype=torch.bool, device=n1.device)
    iters = torch.zeros(g, dtype=torch.long, device=n1.device)
    # Positive payoffs in [1, 2] keep both polytopes bounded.
    p1 = n1 + 1.0
    p2 = n2 + 1.0
    if backend == "numba":
        return lemke_howson_numba(p1, p2, labels, max_pivots, pivot_tol, ratio_tol)
    first = labels < a1
    sel = torch.nonzero(first).squeeze(1)
    if sel.numel():
        x, y, o, it = _lemke_howson_player1_labels(
            p1[sel], p2[sel], labels[sel], max_pivots, pivot_tol, ratio_tol
        )
        pi1[sel], pi2[sel], ok[sel], iters[sel] = x, y, o, it
    sel = torch.nonzero(~first).squeeze(1)
    if sel.numel():
        # A player-2 label of (M¹, M²) is a player-1 label of the swapped game (M²ᵀ, M¹ᵀ).
        y, x, o, it = _lemke_howson_player1_labels(
            p2[sel].transpose(1, 2),
            p1[sel].transpose(1, 2),
            labels[sel] - a1,
            max_pivots,
            pivot_tol,
            ratio_tol,
        )
        pi1[sel], pi2[sel], ok[sel], iters[sel] = x, y, o, it
    return pi1, pi2, ok, iters
