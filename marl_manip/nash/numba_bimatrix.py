"""The compiled CPU kernels of the Nash solvers (numba), one pass per game.

Three batch kernels, each compiled serial and ``parallel=True`` (``prange`` over games or chunks of
games; :func:`~marl_manip.nash.numba_runtime.compile_serial_and_parallel`):

- :data:`lh_batch`: one Lemke–Howson path per game, with the tableaux, lexicographic
  minimum-ratio test, tolerances, pivot cap and exact-unit-column cleanup of
  :mod:`marl_manip.nash.lemke_howson` (the torch backend, which it matches pivot for pivot).
- :data:`pure_batch`: the pure-equilibrium stage; per game the columns :data:`PURE_RANGE1` ..
  :data:`PURE_PAYOFF_SUM` of its ``stats`` row.
- :data:`solve_batch`: normalise, one Lemke–Howson path, verify; per game the columns
  :data:`LH_REGRET1` .. :data:`LH_VALUE2` of its ``stats`` row. It takes its options as one
  :class:`PathOptions` and gives each chunk of games one :class:`SolveWorkspace`.

Tableau names follow :mod:`marl_manip.nash.lemke_howson`: ``tableau0 [A2, A1 + A2 + 1]`` (player
1's polytope, its basis gives ``pi1``) and ``tableau1 [A1, A1 + A2 + 1]`` (player 2's, gives
``pi2``), with bases ``basis0 int64[A2]`` and ``basis1 int64[A1]``. The torch adapters that
allocate the arrays and launch the kernels are in :mod:`marl_manip.nash.numba_backend`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .numba_runtime import AVAILABLE, compile_serial_and_parallel, njit, prange

if AVAILABLE:
    from .numba_runtime import add_reassoc, maxnum, minnum

# Columns of pure_batch's stats [G, PURE_STATS] (float64), for the selected joint action.
PURE_RANGE1 = 0  # player 1's payoff range (max - min)
PURE_RANGE2 = 1
PURE_REGRET1 = 2  # player 1's regret (best response payoff - its payoff), payoff units
PURE_REGRET2 = 3
PURE_VALUE1 = 4  # player 1's payoff
PURE_VALUE2 = 5
PURE_PAYOFF_SUM = 6  # sum of both players' payoffs over the game: the NaN/inf probe
PURE_STATS = 7

# Columns of solve_batch's stats [G, LH_STATS] (float64), for the returned pair.
LH_REGRET1 = 0  # player 1's regret relative to its payoff range
LH_REGRET2 = 1
LH_GAP = 2  # the larger regret in payoff units
LH_VALUE1 = 3  # player 1's expected payoff
LH_VALUE2 = 4
LH_STATS = 5

#: ``selection`` -> the code the pure kernel takes.
SELECTION_CODES = {"welfare": 0, "first": 1, "player1": 2, "player2": 3}


@njit(cache=True)
def _leaving_row(tableau, num_rows, entering, slack_start, pivot_tol, ratio_tol, tied_rows, ratios):
    """Lexicographic min-ratio test on ``tableau[:num_rows]`` for the ``entering`` column.

    ``tied_rows`` (int64[num_rows]) and ``ratios`` (float64[num_rows]) are workspaces. Returns
    the row, or -1 when no entry exceeds ``pivot_tol``.
    """
    c = tableau.shape[1]
    rmin = np.inf
    for i in range(num_rows):
        e = tableau[i, entering]
        # Only strictly positive entries bound the step.
        ratios[i] = tableau[i, c - 1] / e if e > pivot_tol else np.inf
        if ratios[i] < rmin:
            rmin = ratios[i]
    if rmin == np.inf:
        return -1
    k = 0
    for i in range(num_rows):
        if ratios[i] <= rmin + ratio_tol:  # within RATIO_TOL of the minimum: tied
            tied_rows[k] = i
            k += 1
    j = slack_start
    while k > 1 and j < slack_start + num_rows:
        # Tie: compare the basis-inverse (slack) columns in increasing order.
        rmin = np.inf
        for q in range(k):
            r = tableau[tied_rows[q], j] / tableau[tied_rows[q], entering]
            if r < rmin:
                rmin = r
        kk = 0
        for q in range(k):
            i = tied_rows[q]
            if tableau[i, j] / tableau[i, entering] <= rmin + ratio_tol:
                tied_rows[kk] = i
                kk += 1
        k = kk
        j += 1
    return tied_rows[0]


@njit(cache=True)
def _pivot(tableau, num_rows, entering, row):
    """Pivot ``tableau[:num_rows]`` in place on ``(row, entering)``; that column becomes e_row."""
    c = tableau.shape[1]
    p = tableau[row, entering]
    prow = tableau[row]
    for j in range(c):
        prow[j] = prow[j] / p  # divide, not reciprocal-multiply
    for i in range(num_rows):
        if i == row:
            continue
        f = tableau[i, entering]
        if f != 0.0:
            _axpy(tableau[i], prow, f, c)
        tableau[i, entering] = 0.0
    tableau[row, entering] = 1.0


@njit(cache=True)
def _axpy(dst, src, f, c):
    """``dst[:c] -= f * src[:c]`` for two distinct rows (no aliasing, so it vectorises)."""
    for j in range(c):
        dst[j] -= f * src[j]


class PathWorkspace(NamedTuple):
    """The workspaces of one Lemke–Howson path of a game ``[m, n]`` (overwritten):
    ``tableau0 [n, m+n+1]``, ``tableau1 [m, m+n+1]``, ``basis0 int64[n]``, ``basis1 int64[m]``,
    ``tied_rows int64[max(m, n)]`` and ``ratios float64[max(m, n)]``."""

    tableau0: np.ndarray
    tableau1: np.ndarray
    basis0: np.ndarray
    basis1: np.ndarray
    tied_rows: np.ndarray
    ratios: np.ndarray


@njit(cache=True, inline="always")
def _path_workspace(m, n):
    """A fresh :class:`PathWorkspace` for games ``[m, n]``."""
    c = m + n + 1
    return PathWorkspace(
        np.empty((n, c)),
        np.empty((m, c)),
        np.empty(n, np.int64),
        np.empty(m, np.int64),
        np.empty(max(m, n), np.int64),
        np.empty(max(m, n)),
    )


@njit(cache=True)
def _one_game(payoff1, payoff2, label, max_pivots, pivot_tol, ratio_tol, pi1, pi2):
    """One Lemke–Howson path of the positive game ``(payoff1, payoff2) [m, n]``; writes ``pi1``,
    ``pi2``."""
    m, n = payoff1.shape
    workspace = _path_workspace(m, n)
    return _one_game_ws(
        payoff1, payoff2, label, max_pivots, pivot_tol, ratio_tol, pi1, pi2, workspace
    )


@njit(cache=True)
def _one_game_ws(payoff1, payoff2, label, max_pivots, pivot_tol, ratio_tol, pi1, pi2, workspace):
    """:func:`_one_game` with a preallocated :class:`PathWorkspace` (overwritten).

    Returns ``(path_ok, num_pivots)``.
    """
    tableau0, tableau1, basis0, basis1 = (
        workspace.tableau0,
        workspace.tableau1,
        workspace.basis0,
        workspace.basis1,
    )
    tied_rows, ratios = workspace.tied_rows, workspace.ratios
    m, n = payoff1.shape
    c = m + n + 1
    tableau0[:] = 0.0
    tableau1[:] = 0.0
    for i in range(n):
        for j in range(m):
            tableau0[i, j] = payoff2[j, i]
        tableau0[i, m + i] = 1.0
        tableau0[i, c - 1] = 1.0
        basis0[i] = m + i
    for i in range(m):
        tableau1[i, i] = 1.0
        for j in range(n):
            tableau1[i, m + j] = payoff1[i, j]
        tableau1[i, c - 1] = 1.0
        basis1[i] = i
    player = 0 if label < m else 1
    entering = label
    steps = 0
    ok = False
    while steps < max_pivots:
        if player == 0:
            row = _leaving_row(tableau0, n, entering, m, pivot_tol, ratio_tol, tied_rows, ratios)
            if row < 0:
                break
            _pivot(tableau0, n, entering, row)
            leaving = basis0[row]
            basis0[row] = entering
        else:
            row = _leaving_row(tableau1, m, entering, 0, pivot_tol, ratio_tol, tied_rows, ratios)
            if row < 0:
                break
            _pivot(tableau1, m, entering, row)
            leaving = basis1[row]
            basis1[row] = entering
        steps += 1
        entering = leaving
        player = 1 - player
        if leaving == label:
            ok = True
            break
    pi1[:] = 0.0
    pi2[:] = 0.0
    for i in range(n):
        if basis0[i] < m:
            pi1[basis0[i]] = max(tableau0[i, c - 1], 0.0)
    for i in range(m):
        if basis1[i] >= m:
            pi2[basis1[i] - m] = max(tableau1[i, c - 1], 0.0)
    sx = pi1.sum()
    sy = pi2.sum()
    if sx > 0:
        pi1 /= sx
    else:
        pi1[:] = 1.0 / m
    if sy > 0:
        pi2 /= sy
    else:
        pi2[:] = 1.0 / n
    return ok, steps


def _lh_batch_impl(
    payoff1, payoff2, labels, max_pivots, pivot_tol, ratio_tol, pi1, pi2, path_ok, num_pivots
):
    """One Lemke–Howson path per game of positive games ``[G, A1, A2]`` from ``labels
    int64[G]``; writes ``pi1 [G, A1]``, ``pi2 [G, A2]``, ``path_ok bool[G]``,
    ``num_pivots int64[G]``. ``prange`` over games."""
    for g in prange(payoff1.shape[0]):
        o, s = _one_game(
            payoff1[g], payoff2[g], labels[g], max_pivots, pivot_tol, ratio_tol, pi1[g], pi2[g]
        )
        path_ok[g] = o
        num_pivots[g] = s


lh_batch, lh_batch_parallel = compile_serial_and_parallel(_lh_batch_impl)


# The per-game helpers are inlined into the batch loop (numba calls between functions take
# array arguments with reference counting, which costs more than a game's arithmetic).
@njit(cache=True, inline="always")
def _scan_payoffs(flat1, flat2, g):
    """One vectorised pass over game ``g`` of flat payoffs ``flat1, flat2 [G, K]``:
    ``(lo1, hi1, lo2, hi2, max(flat1 + flat2), sum(flat1 + flat2))``.

    The sum (in any order, so that it vectorises) is NaN or inf when a payoff is (it can also
    overflow on finite payoffs); the other values are then meaningless and must not be used.
    """
    lo1 = hi1 = flat1[g, 0]
    lo2 = hi2 = flat2[g, 0]
    w = flat1[g, 0] + flat2[g, 0]
    s = w
    for k in range(1, flat1.shape[1]):
        x = flat1[g, k]
        y = flat2[g, k]
        lo1 = minnum(lo1, x)
        hi1 = maxnum(hi1, x)
        lo2 = minnum(lo2, y)
        hi2 = maxnum(hi2, y)
        z = x + y
        w = maxnum(w, z)
        s = add_reassoc(s, z)
    return lo1, hi1, lo2, hi2, w, s


@njit(cache=True, inline="always")
def _first_maximiser(flat1, flat2, g, selection_code, top):
    """First flat index ``k`` of game ``g`` whose score (``selection_code``: 0 welfare
    ``flat1 + flat2``, 2 ``flat1``, 3 ``flat2``) equals ``top``: branch-free min-reductions, one
    loop per score, so that each vectorises (a branch on the code inside the loop does not)."""
    n = flat1.shape[1]
    k = n
    if selection_code == 0:
        for q in range(n):
            k = min(k, q if flat1[g, q] + flat2[g, q] == top else n)
    elif selection_code == 2:
        for q in range(n):
            k = min(k, q if flat1[g, q] == top else n)
    else:
        for q in range(n):
            k = min(k, q if flat2[g, q] == top else n)
    return min(k, n - 1)


@njit(cache=True, inline="always")
def _pure_one(flat1, flat2, g, a2, tie_tol, selection_code, col_best, row_best, stats):
    """Pure-equilibrium stage of game ``g`` of flat payoffs ``flat1, flat2 [G, A1 * A2]``.

    ``col_best [A2]``, ``row_best [A1]`` are workspaces (player 1's best payoff against each
    column, player 2's against each row); ``tie_tol`` has the payoffs' dtype, so ties are judged
    in that dtype. Writes the columns ``PURE_RANGE1`` .. ``PURE_PAYOFF_SUM`` of ``stats[g]`` for
    the selected joint action and returns its flat index, -1 when the game has no pure
    equilibrium, or -2 (and only the payoff sum) when its payoff sum is not finite: NaN or inf
    payoffs, for which the ``nnan`` min/max results are undefined and are not used, or an
    overflowing sum.

    For a selection that maximises a score (welfare, player 1, player 2), the joint action of
    largest score is checked first: when it is an equilibrium it is the selected one (no
    equilibrium scores more, and the first maximiser in row-major order wins ties, as in the full
    scan). On (near-)team games it almost always is, which makes the stage two vectorised passes
    over the payoffs (the scan and the search for the first maximiser) plus ``A1 + A2`` reads.
    Otherwise (and for ``"first"``) every joint action is checked against the best-response
    payoffs.
    """
    a1 = flat1.shape[1] // a2
    lo1, hi1, lo2, hi2, best_welfare, stats[g, PURE_PAYOFF_SUM] = _scan_payoffs(flat1, flat2, g)
    if not np.isfinite(stats[g, PURE_PAYOFF_SUM]):
        return -2  # NaN/inf payoffs (or an overflowing sum): left to the caller
    r1 = hi1 - lo1
    r2 = hi2 - lo2
    s1 = tie_tol * r1  # within tie_tol of the range counts as a best response
    s2 = tie_tol * r2
    stats[g, PURE_RANGE1] = r1
    stats[g, PURE_RANGE2] = r2
    k = -1
    if selection_code != 1:
        top = best_welfare if selection_code == 0 else (hi1 if selection_code == 2 else hi2)
        k = _first_maximiser(flat1, flat2, g, selection_code, top)
        i = k // a2
        j = k - i * a2
        c = flat1[g, j]
        for q in range(1, a1):
            c = maxnum(c, flat1[g, q * a2 + j])
        r = flat2[g, i * a2]
        for q in range(1, a2):
            r = maxnum(r, flat2[g, i * a2 + q])
        if not (flat1[g, k] >= c - s1 and flat2[g, k] >= r - s2):
            k = -1
    if k < 0:  # full scan: every joint action against the best responses
        col_best[:] = flat1[g, :a2]
        for i in range(a1):
            r = flat2[g, i * a2]
            for j in range(a2):
                col_best[j] = maxnum(col_best[j], flat1[g, i * a2 + j])
                r = maxnum(r, flat2[g, i * a2 + j])
            row_best[i] = r
        best = -np.inf
        for i in range(a1):
            for j in range(a2):
                x = flat1[g, i * a2 + j]
                y = flat2[g, i * a2 + j]
                if x >= col_best[j] - s1 and y >= row_best[i] - s2:
                    if selection_code == 0:
                        score = x + y
                    elif selection_code == 1:
                        score = 0.0
                    elif selection_code == 2:
                        score = x
                    else:
                        score = y
                    if k < 0 or score > best:  # strict: the first maximiser wins ties
                        best = score
                        k = i * a2 + j
        if k < 0:
            return -1
        i = k // a2
        j = k - i * a2
        c = col_best[j]
        r = row_best[i]
    stats[g, PURE_REGRET1] = np.float64(c) - np.float64(flat1[g, k])
    stats[g, PURE_REGRET2] = np.float64(r) - np.float64(flat2[g, k])
    stats[g, PURE_VALUE1] = flat1[g, k]
    stats[g, PURE_VALUE2] = flat2[g, k]
    return k


def _pure_batch_impl(
    payoff1,
    payoff2,
    tie_tol,
    selection_code,
    tol,
    n_chunks,
    index,
    found,
    bad,
    stats,
    pi1,
    pi2,
    converged,
):
    """Pure-equilibrium stage of games ``payoff1, payoff2 [G, A1, A2]`` (see
    :func:`~marl_manip.nash.numba_backend.pure_stage_numba`); ``prange`` over ``n_chunks`` chunks
    of games that share their workspaces.

    Writes ``index int64[G]`` (flat ``i * A2 + j``, 0 where none), ``found``, ``bad`` and
    ``converged`` ``bool[G]``, ``stats [G, PURE_STATS]`` and one-hot ``pi1 [G, A1]``,
    ``pi2 [G, A2]`` (zero where none).
    """
    g_count, a1, a2 = payoff1.shape
    flat1 = payoff1.reshape(g_count, a1 * a2)
    flat2 = payoff2.reshape(g_count, a1 * a2)
    for c in prange(n_chunks):
        col_best = np.empty(a2, payoff1.dtype)
        row_best = np.empty(a1, payoff1.dtype)
        for g in range(c * g_count // n_chunks, (c + 1) * g_count // n_chunks):
            k = _pure_one(flat1, flat2, g, a2, tie_tol, selection_code, col_best, row_best, stats)
            bad[g] = k == -2 or not (
                np.isfinite(stats[g, PURE_RANGE1]) and np.isfinite(stats[g, PURE_RANGE2])
            )
            found[g] = k >= 0
            for i in range(a1):
                pi1[g, i] = 0
            for j in range(a2):
                pi2[g, j] = 0
            if k >= 0:
                index[g] = k
                pi1[g, k // a2] = 1
                pi2[g, k % a2] = 1
                converged[g] = (
                    stats[g, PURE_REGRET1] <= tol * stats[g, PURE_RANGE1]
                    and stats[g, PURE_REGRET2] <= tol * stats[g, PURE_RANGE2]
                )
            else:
                index[g] = 0
                # Zero the ranges (unless the game was solved up to them), regrets and values.
                first = PURE_RANGE1 if k == -2 else PURE_REGRET1
                for q in range(first, PURE_VALUE2 + 1):
                    stats[g, q] = 0.0
                converged[g] = False


pure_batch, pure_batch_parallel = compile_serial_and_parallel(_pure_batch_impl)


class PathOptions(NamedTuple):
    """How :data:`solve_batch` runs each game's path: the initial ``label`` (int), the
    ``max_pivots`` cap (int), the ``pivot_tol`` and ``ratio_tol`` tolerances (float) and
    ``round32`` (bool: round the strategies to float32 before they are verified, so that the
    verification holds for the float32 pair the caller returns)."""

    label: int
    max_pivots: int
    pivot_tol: float
    ratio_tol: float
    round32: bool


class SolveWorkspace(NamedTuple):
    """One chunk's workspaces for games ``[m, n]`` (overwritten per game): ``positive1``,
    ``positive2 [m, n]`` (the payoffs mapped to ``[1, 2]``) and the ``path``'s
    :class:`PathWorkspace`."""

    positive1: np.ndarray
    positive2: np.ndarray
    path: PathWorkspace


def _solve_batch_impl(payoff1, payoff2, option_fields, pi1, pi2, stats, num_pivots, n_chunks):
    """Fused normalise -> Lemke–Howson -> verify of games ``payoff1, payoff2 [G, A1, A2]``
    (float64) under the fields of a :class:`PathOptions` as a plain tuple (numba's dispatcher
    types a plain tuple in C, a named one in Python: ~10 us per call); ``prange`` over
    ``n_chunks`` chunks of games that share one :class:`SolveWorkspace`.

    Writes ``pi1 [G, A1]``, ``pi2 [G, A2]``, ``num_pivots int64[G]`` and
    ``stats [G, LH_STATS]`` (relative regrets, gap in payoff units, values).
    """
    options = PathOptions(*option_fields)
    g_count, m, n = payoff1.shape
    for k in prange(n_chunks):
        workspace = _solve_workspace(m, n)
        for g in range(k * g_count // n_chunks, (k + 1) * g_count // n_chunks):
            num_pivots[g] = _solve_one(
                payoff1[g], payoff2[g], options, pi1[g], pi2[g], stats[g], workspace
            )


@njit(cache=True, inline="always")
def _solve_workspace(m, n):
    """A fresh :class:`SolveWorkspace` for games ``[m, n]``."""
    return SolveWorkspace(np.empty((m, n)), np.empty((m, n)), _path_workspace(m, n))


@njit(cache=True)
def _solve_one(payoff1, payoff2, options, pi1, pi2, stats, workspace):
    """Normalise, solve and verify one game ``[m, n]`` (see :func:`_solve_batch_impl`).

    Writes ``pi1 [m]``, ``pi2 [n]``, ``stats [LH_STATS]`` and overwrites ``workspace``; returns
    the number of pivots.
    """
    ws = workspace
    range1 = _normalise(payoff1, ws.positive1)
    range2 = _normalise(payoff2, ws.positive2)
    _, steps = _one_game_ws(
        ws.positive1,
        ws.positive2,
        options.label,
        options.max_pivots,
        options.pivot_tol,
        options.ratio_tol,
        pi1,
        pi2,
        ws.path,
    )
    if options.round32:
        _round_to_float32(pi1)
        _round_to_float32(pi2)
    # Verification on the normalised game (range 1): relative regrets.
    regret1 = _relative_regret(ws.positive1, pi1, pi2)
    regret2 = _relative_regret(ws.positive2.T, pi2, pi1)
    stats[LH_REGRET1] = regret1
    stats[LH_REGRET2] = regret2
    stats[LH_GAP] = max(regret1 * range1, regret2 * range2)
    _expected_values(payoff1, payoff2, pi1, pi2, stats)
    return steps


@njit(cache=True, inline="always")
def _normalise(payoff, positive):
    """``positive [m, n]`` <- ``payoff`` mapped to ``[1, 2]`` (``(payoff - min) / range + 1``,
    range 1 for a constant game); returns the payoff range ``max - min``."""
    low = payoff.min()
    payoff_range = payoff.max() - low
    divisor = payoff_range if payoff_range > 0 else 1.0
    m, n = payoff.shape
    for i in range(m):
        for j in range(n):
            positive[i, j] = (payoff[i, j] - low) / divisor + 1.0
    return payoff_range


@njit(cache=True, inline="always")
def _round_to_float32(strategy):
    """``strategy`` <- its entries rounded to float32 (kept as float64), in place."""
    for i in range(strategy.shape[0]):
        strategy[i] = np.float64(np.float32(strategy[i]))


@njit(cache=True, inline="always")
def _relative_regret(positive, own, other):
    """The regret ``>= 0`` of the player whose actions are the rows of ``positive [m, n]`` (the
    payoffs in ``[1, 2]``, so the regret is relative to the payoff range) playing ``own [m]``
    against ``other [n]``: its best response's payoff minus its payoff."""
    best = -np.inf
    value = 0.0
    for i in range(positive.shape[0]):
        s = 0.0
        for j in range(positive.shape[1]):
            s += (positive[i, j] - 1.0) * other[j]
        best = max(best, s)
        value += own[i] * s
    return max(best - value, 0.0)


@njit(cache=True, inline="always")
def _expected_values(payoff1, payoff2, pi1, pi2, stats):
    """``stats[LH_VALUE1]``, ``stats[LH_VALUE2]`` <- each player's payoff ``pi1ᵀ M pi2``."""
    v1 = 0.0
    v2 = 0.0
    for i in range(payoff1.shape[0]):
        for j in range(payoff1.shape[1]):
            w = pi1[i] * pi2[j]
            v1 += w * payoff1[i, j]
            v2 += w * payoff2[i, j]
    stats[LH_VALUE1] = v1
    stats[LH_VALUE2] = v2


solve_batch, solve_batch_parallel = compile_serial_and_parallel(_solve_batch_impl)
