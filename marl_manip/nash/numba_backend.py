"""CPU backend of the Nash solvers: the same algorithms compiled with numba, one pass per game.

- :func:`lemke_howson_numba`: Lemke–Howson with the same tableaux, lexicographic minimum-ratio
  test, tolerances, pivot cap and exact-unit-column cleanup as :mod:`marl_manip.nash.lemke_howson`
  (the torch backend, which it matches pivot for pivot; see ``tests/nash/test_lemke_howson.py``).
- :func:`solve_lemke_howson_numba`: the fused path of ``solve_bimatrix`` on CPU: normalise the
  payoffs, run one path and verify the pair, in one pass per game.
- :func:`pure_stage_numba`: the fused pure-equilibrium stage (ranges, NaN/inf check, best-response
  masks, selection, regrets of the selected joint action) in one pass per game.

Each game runs its own path (no game waits for the slowest one of the batch); with
:data:`PARALLEL` the games are spread over numba's threads with ``numba.prange``. Serial kernels
are compiled on first use and cached on disk. numba is optional: :data:`AVAILABLE` is False when it cannot be imported, and
``solve_bimatrix(backend="auto")`` then uses torch.
"""

from __future__ import annotations

import threading

import numpy as np
import torch

try:  # numba ships with quantecon; it is optional for this package.
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    AVAILABLE = False


# numba's default "workqueue" threading layer must not run two parallel kernels at once (e.g. from
# two collector threads), so every kernel launch holds this lock.
_LAUNCH_LOCK = threading.Lock()

#: Spread the games of a call over numba's threads (``numba.set_num_threads``). Off by default:
#: measured on the project's shared 2-core machine, a parallel launch waits for a busy core (a
#: batch-1 call took ~8 ms instead of ~0.13 ms, batch 4096 ran up to 7x slower), while one thread
#: is predictable. Turn it on for dedicated multi-core machines; results are identical.
PARALLEL: bool = False

def _require_numba() -> None:
    if not AVAILABLE:
        raise RuntimeError("the numba backend needs numba installed; use backend='torch'")


if AVAILABLE:
    njit = numba.njit
    prange = numba.prange
else:  # pragma: no cover

    def njit(*args, **kwargs):
        return lambda f: f

    prange = range


@njit(cache=True)
def _leaving_row(t, rows, piv, slack_start, pivot_tol, ratio_tol, cand, ratio):
    """Lexicographic min-ratio test on ``t[:rows]`` for entering column ``piv``.

    ``cand`` (int64[rows]) and ``ratio`` (float64[rows]) are workspaces. Returns the row, or -1
    when no entry exceeds ``pivot_tol``.
    """
    c = t.shape[1]
    rmin = np.inf
    for i in range(rows):
        e = t[i, piv]
        # Only strictly positive entries bound the step.
        ratio[i] = t[i, c - 1] / e if e > pivot_tol else np.inf
        if ratio[i] < rmin:
            rmin = ratio[i]
    if rmin == np.inf:
        return -1
    k = 0
    for i in range(rows):
        if ratio[i] <= rmin + ratio_tol:  # within RATIO_TOL of the minimum: tied
            cand[k] = i
            k += 1
    j = slack_start
    while k > 1 and j < slack_start + rows:
        # Tie: compare the basis-inverse (slack) columns in increasing order.
        rmin = np.inf
        for q in range(k):
            r = t[cand[q], j] / t[cand[q], piv]
            if r < rmin:
                rmin = r
        kk = 0
        for q in range(k):
            i = cand[q]
            if t[i, j] / t[i, piv] <= rmin + ratio_tol:
                cand[kk] = i
                kk += 1
        k = kk
        j += 1
    return cand[0]

@njit(cache=True)
def _pivot(t, rows, piv, row):
    """Pivot ``t[:rows]`` in place on ``(row, piv)``; the pivot column becomes exactly e_row."""
    c = t.shape[1]
    p = t[row, piv]
    prow = t[row]
    for j in range(c):
        prow[j] = prow[j] / p  # divide, not reciprocal-multiply
    for i in range(rows):
        if i == row:
            continue
        f = t[i, piv]
        if f != 0.0:
            _axpy(t[i], prow, f, c)
        t[i, piv] = 0.0
    t[row, piv] = 1.0


@njit(cache=True)
def _axpy(dst, src, f, c):
    """``dst[:c] -= f * src[:c]`` for two distinct rows (no aliasing, so it vectorises)."""
    for j in range(c):
        dst[j] -= f * src[j]

@njit(cache=True)
def _one_game(p1, p2, label, max_pivots, pivot_tol, ratio_tol, x, y):
    """One Lemke–Howson path of the positive game ``(p1, p2) [m, n]``; writes ``x``, ``y``."""
    m, n = p1.shape
    c = m + n + 1
    return _one_game_ws(
        p1,
        p2,
        label,
        max_pivots,
        pivot_tol,
        ratio_tol,
        x,
        y,
        np.empty((n, c)),
        np.empty((m, c)),
        np.empty(n, np.int64),
        np.empty(m, np.int64),
        np.empty(max(m, n), np.int64),
        np.empty(max(m, n)),
    )


@njit(cache=True)
def _one_game_ws(
    p1, p2, label, max_pivots, pivot_tol, ratio_tol, x, y, t0, t1, b0, b1, cand, ratio
):
    """:func:`_one_game` with preallocated workspaces (overwritten): ``t0 [n, m+n+1]``,
    ``t1 [m, m+n+1]``, ``b0 int64[n]``, ``b1 int64[m]``, ``cand int64[max(m, n)]``,
    ``ratio float64[max(m, n)]``.

    Returns ``(path_ok, num_pivots)``.
    """
    m, n = p1.shape
    c = m + n + 1
    t0[:] = 0.0
    t1[:] = 0.0
    for i in range(n):
        for j in range(m):
            t0[i, j] = p2[j, i]
        t0[i, m + i] = 1.0
        t0[i, c - 1] = 1.0
        b0[i] = m + i
    for i in range(m):
        t1[i, i] = 1.0
        for j in range(n):
            t1[i, m + j] = p1[i, j]
        t1[i, c - 1] = 1.0
        b1[i] = i
    player = 0 if label < m else 1
    piv = label
    steps = 0
    ok = False
    while steps < max_pivots:
        if player == 0:
            row = _leaving_row(t0, n, piv, m, pivot_tol, ratio_tol, cand, ratio)
            if row < 0:
                break
            _pivot(t0, n, piv, row)
            leaving = b0[row]
            b0[row] = piv
        else:
            row = _leaving_row(t1, m, piv, 0, pivot_tol, ratio_tol, cand, ratio)
            if row < 0:
                break
            _pivot(t1, m, piv, row)
            leaving = b1[row]
            b1[row] = piv
        steps += 1
        piv = leaving
        player = 1 - player
        if leaving == label:
            ok = True
            break
    x[:] = 0.0
    y[:] = 0.0
    for i in range(n):
        if b0[i] < m:
            x[b0[i]] = max(t0[i, c - 1], 0.0)
    for i in range(m):
        if b1[i] >= m:
            y[b1[i] - m] = max(t1[i, c - 1], 0.0)
    sx = x.sum()
    sy = y.sum()
    if sx > 0:
        x /= sx
    else:
        x[:] = 1.0 / m
    if sy > 0:
        y /= sy
    else:
        y[:] = 1.0 / n
    return ok, steps

@njit(parallel=True)
def _batch(p1, p2, labels, max_pivots, pivot_tol, ratio_tol, x, y, ok, iters):
    for g in prange(p1.shape[0]):
        o, s = _one_game(p1[g], p2[g], labels[g], max_pivots, pivot_tol, ratio_tol, x[g], y[g])
        ok[g] = o
        iters[g] = s


@njit(cache=True)
def _batch_serial(p1, p2, labels, max_pivots, pivot_tol, ratio_tol, x, y, ok, iters):
    for g in range(p1.shape[0]):
        o, s = _one_game(p1[g], p2[g], labels[g], max_pivots, pivot_tol, ratio_tol, x[g], y[g])
        ok[g] = o
        iters[g] = s


def lemke_howson_numba(
    p1: torch.Tensor,
    p2: torch.Tensor,
    labels: torch.Tensor,
    max_pivots: int,
    pivot_tol: float,
    ratio_tol: float,
    parallel: bool | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Lemke–Howson paths of CPU float64 games with positive payoffs ``[G, A1, A2]``.

    Returns ``(pi1 [G, A1], pi2 [G, A2], path_ok bool[G], num_iter int64[G])``.
    """
    _require_numba()
    a = p1.to(torch.float64).contiguous().numpy()
    b = p2.to(torch.float64).contiguous().numpy()
    lab = labels.to(torch.int64).contiguous().numpy()
    g, m, n = a.shape
    x = np.empty((g, m))
    y = np.empty((g, n))
    ok = np.empty(g, np.bool_)
    iters = np.empty(g, np.int64)
    kernel = _batch if (PARALLEL if parallel is None else parallel) else _batch_serial
    with _LAUNCH_LOCK:
        kernel(a, b, lab, max_pivots, pivot_tol, ratio_tol, x, y, ok, iters)
    return torch.from_numpy(x), torch.from_numpy(y), torch.from_numpy(ok), torch.from_numpy(iters)


_SELECTION_CODES = {"welfare": 0, "first": 1, "player1": 2, "player2": 3}


def _pure_batch_impl(m1, m2, tie_tol, sel, index, bad, out):
    """Fused pure-equilibrium stage, one pass per game (see :func:`pure_stage_numba`)."""
    g_count, a1, a2 = m1.shape
    for g in prange(g_count):
        a = m1[g]
        b = m2[g]
        lo1 = np.inf
        hi1 = -np.inf
        lo2 = np.inf
        hi2 = -np.inf
        col = np.full(a2, -np.inf)
        row = np.full(a1, -np.inf)
        finite = True
        for i in range(a1):
            for j in range(a2):
                x = a[i, j]
                y = b[i, j]
                if not (np.isfinite(x) and np.isfinite(y)):
                    finite = False
                lo1 = min(lo1, x)
                hi1 = max(hi1, x)
                lo2 = min(lo2, y)
                hi2 = max(hi2, y)
                col[j] = max(col[j], x)
                row[i] = max(row[i], y)
        bad[g] = not finite
        r1 = hi1 - lo1
        r2 = hi2 - lo2
        s1 = tie_tol * r1  # within tie_tol of the range counts as a best response
        s2 = tie_tol * r2
        best = -np.inf
        bi = -1
        for i in range(a1):
            for j in range(a2):
                if a[i, j] >= col[j] - s1 and b[i, j] >= row[i] - s2:
                    if sel == 0:
                        score = a[i, j] + b[i, j]
                    elif sel == 1:
                        score = 0.0
                    elif sel == 2:
                        score = a[i, j]
                    else:
                        score = b[i, j]
                    if bi < 0 or score > best:  # strict: the first maximiser wins ties
                        best = score
                        bi = i * a2 + j
        index[g] = max(bi, 0)
        i0 = index[g] // a2
        j0 = index[g] % a2
        out[g, 0] = r1
        out[g, 1] = r2
        out[g, 2] = col[j0] - a[i0, j0]  # player 1's regret of the selected joint action
        out[g, 3] = row[i0] - b[i0, j0]
        out[g, 4] = a[i0, j0]
        out[g, 5] = b[i0, j0]
        out[g, 6] = 1.0 if bi >= 0 else 0.0


# Serial kernels are cached on disk; the parallel twins (same code) are compiled on first use.
_pure_batch = njit(cache=True)(_pure_batch_impl)
_pure_batch_parallel = njit(parallel=True)(_pure_batch_impl)


def pure_stage_numba(m1: torch.Tensor, m2: torch.Tensor, tie_tol: float, selection: str) -> dict:
    """Fused CPU pure-equilibrium stage of games ``[G, A1, A2]`` (one pass per game).

    Returns the same dict as :func:`marl_manip.nash.pure.pure_stage_torch`.
    """
    _require_numba()
    a = m1.contiguous().numpy()
    b = m2.contiguous().numpy()
    g = a.shape[0]
    index = np.empty(g, np.int64)
    bad = np.empty(g, np.bool_)
    out = np.empty((g, 7), np.float64)
    kernel = _pure_batch_parallel if PARALLEL else _pure_batch
    with _LAUNCH_LOCK:
        kernel(a, b, tie_tol, _SELECTION_CODES[selection], index, bad, out)
    o = torch.from_numpy(out)
    return {
        "index": torch.from_numpy(index),
        "found": o[:, 6] > 0,
        "bad": torch.from_numpy(bad),
        "rng1": o[:, 0],
        "rng2": o[:, 1],
        "regret1": o[:, 2],
        "regret2": o[:, 3],
        "v1": o[:, 4],
        "v2": o[:, 5],
    }


def _solve_batch_impl(
    m1, m2, label, max_pivots, pivot_tol, ratio_tol, x, y, out, iters, n_chunks, round32
):
    """Fused normalise -> Lemke–Howson -> verify; ``prange`` over chunks of games that share
    their workspaces.

    ``out[g]`` receives ``(relative regret 1, relative regret 2, gap in payoff units, v1, v2)``.
    """
    g_count, m, n = m1.shape
    c = m + n + 1
    for k in prange(n_chunks):
        p1 = np.empty((m, n))
        p2 = np.empty((m, n))
        t0 = np.empty((n, c))
        t1 = np.empty((m, c))
        b0 = np.empty(n, np.int64)
        b1 = np.empty(m, np.int64)
        cand = np.empty(max(m, n), np.int64)
        ratio = np.empty(max(m, n))
        for g in range(k * g_count // n_chunks, (k + 1) * g_count // n_chunks):
            iters[g] = _solve_one(
                m1[g], m2[g], label, max_pivots, pivot_tol, ratio_tol, x[g], y[g], out[g],
                p1, p2, t0, t1, b0, b1, cand, ratio, round32,
            )


@njit(cache=True)
def _solve_one(
    a, b, label, max_pivots, pivot_tol, ratio_tol, x, y, out, p1, p2, t0, t1, b0, b1, cand, ratio,
    round32,
):
    """Normalise, solve and verify one game (see :func:`_solve_batch`).

    Writes ``x [m]``, ``y [n]``, ``out [5]`` and uses the other arrays as workspaces; returns the
    number of pivots. With ``round32`` the strategies are rounded to float32 *before* they are
    verified, so the verification holds for the float32 pair that is returned.
    """
    m, n = a.shape
    lo1 = a.min()
    lo2 = b.min()
    r1 = a.max() - lo1
    r2 = b.max() - lo2
    d1 = r1 if r1 > 0 else 1.0
    d2 = r2 if r2 > 0 else 1.0
    for i in range(m):
        for j in range(n):
            p1[i, j] = (a[i, j] - lo1) / d1 + 1.0  # positive payoffs in [1, 2]
            p2[i, j] = (b[i, j] - lo2) / d2 + 1.0
    _, steps = _one_game_ws(
        p1, p2, label, max_pivots, pivot_tol, ratio_tol, x, y, t0, t1, b0, b1, cand, ratio
    )
    if round32:
        for i in range(m):
            x[i] = np.float64(np.float32(x[i]))
        for j in range(n):
            y[j] = np.float64(np.float32(y[j]))
    # Verification on the normalised game (range 1): relative regrets.
    best1 = -np.inf
    val1 = 0.0
    for i in range(m):
        s = 0.0
        for j in range(n):
            s += (p1[i, j] - 1.0) * y[j]
        best1 = max(best1, s)
        val1 += x[i] * s
    best2 = -np.inf
    val2 = 0.0
    for j in range(n):
        s = 0.0
        for i in range(m):
            s += (p2[i, j] - 1.0) * x[i]
        best2 = max(best2, s)
        val2 += y[j] * s
    q1 = max(best1 - val1, 0.0)
    q2 = max(best2 - val2, 0.0)
    out[0] = q1
    out[1] = q2
    out[2] = max(q1 * r1, q2 * r2)
    v1 = 0.0
    v2 = 0.0
    for i in range(m):
        for j in range(n):
            w = x[i] * y[j]
            v1 += w * a[i, j]
            v2 += w * b[i, j]
    out[3] = v1
    out[4] = v2
    return steps


_solve_batch = njit(cache=True)(_solve_batch_impl)
_solve_batch_parallel = njit(parallel=True)(_solve_batch_impl)


def solve_lemke_howson_numba(
    m1: torch.Tensor,
    m2: torch.Tensor,
    label: int,
    max_pivots: int,
    pivot_tol: float,
    ratio_tol: float,
    round32: bool = False,
) -> dict:
    """Normalise, solve from ``label`` and verify CPU games ``[G, A1, A2]`` in one pass.

    Payoffs are read as float64; with ``round32`` the strategies are rounded to float32 before
    the verification (for float32 callers, who get that rounded pair).

    Returns a dict: ``pi1 [G, A1]``, ``pi2 [G, A2]``, ``regret1``/``regret2`` (relative to each
    player's range), ``gap`` (payoff units), ``v1``/``v2`` and ``num_iter``.
    """
    _require_numba()
    # Convert with torch (numpy's strided float32 -> float64 cast is far slower).
    a = m1.to(torch.float64).contiguous().numpy()
    b = m2.to(torch.float64).contiguous().numpy()
    g, m, n = a.shape
    x = np.empty((g, m))
    y = np.empty((g, n))
    out = np.empty((g, 5))
    iters = np.empty(g, np.int64)
    with _LAUNCH_LOCK:
        n_chunks = max(1, min(g, 8 * numba.get_num_threads())) if PARALLEL else 1
        (_solve_batch_parallel if PARALLEL else _solve_batch)(
            a, b, label, max_pivots, pivot_tol, ratio_tol, x, y, out, iters, n_chunks, round32
        )
    o = torch.from_numpy(out)
    return {
        "pi1": torch.from_numpy(x),
        "pi2": torch.from_numpy(y),
        "regret1": o[:, 0],
        "regret2": o[:, 1],
        "gap": o[:, 2],
        "v1": o[:, 3],
        "v2": o[:, 4],
        "num_iter": torch.from_numpy(iters),
    }
