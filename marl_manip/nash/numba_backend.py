"""CPU backend of the Nash solvers: the same algorithms compiled with numba, one pass per game.

- :func:`lemke_howson_numba`: Lemke–Howson with the same tableaux, lexicographic minimum-ratio
  test, tolerances, pivot cap and exact-unit-column cleanup as :mod:`marl_manip.nash.lemke_howson`
  (the torch backend, which it matches pivot for pivot; see ``tests/nash/test_lemke_howson.py``).
- :func:`solve_lemke_howson_numba`: the fused path of ``solve_bimatrix`` on CPU: normalise the
  payoffs, run one path and verify the pair, in one pass per game.
- :func:`pure_stage_numba`: the fused pure-equilibrium stage (ranges, NaN/inf check, selection,
  regrets, one-hot strategies and verification of the selected joint action). It first checks
  the joint action of best score, which on (near-)team games is almost always the answer: one
  vectorised pass over the payoffs per game; the full best-response scan runs only otherwise.

Each game runs its own path (no game waits for the slowest one of the batch); large calls (see
:data:`PARALLEL_MIN_GAMES`) spread the games over numba's threads with ``numba.prange``. Kernels
are compiled on first use and cached on disk. numba is optional: :data:`AVAILABLE` is False when
it cannot be imported, and ``solve_bimatrix(backend="auto")`` then uses torch.
"""

from __future__ import annotations

import threading
import types

import numpy as np
import torch

try:  # numba ships with quantecon; it is optional for this package.
    import llvmlite.ir
    import numba
    import numba.extending

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    AVAILABLE = False


# numba's "workqueue" threading layer (its fallback where OpenMP and TBB do not load) must not run
# two parallel kernels at once (e.g. from two collector threads), and _launch sets numba's thread
# count, so every kernel launch holds this lock.
_LAUNCH_LOCK = threading.Lock()

#: A call with at least this many games spreads them over threads (``numba.prange``) when torch
#: may use more than one (``torch.get_num_threads() > 1``; numba then uses as many, up to
#: ``NUMBA_NUM_THREADS``). ``None`` keeps every call on one thread. Smaller calls stay serial
#: because a parallel launch costs tens of microseconds and, on a machine whose other core is
#: busy, waits for it (measured on the project's 2-core VM: a batch-1 call took ~8 ms instead of
#: ~0.1 ms). Results do not depend on the number of threads.
PARALLEL_MIN_GAMES: int | None = 2048


def _threads(num_games: int) -> int:
    """Number of threads for a kernel launch over ``num_games`` games (see
    :data:`PARALLEL_MIN_GAMES`)."""
    if PARALLEL_MIN_GAMES is None or num_games < PARALLEL_MIN_GAMES:
        return 1
    return max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS))


def _launch(serial, parallel, threads: int, *args) -> None:
    """Run ``serial(*args)``, or ``parallel(*args)`` on ``threads`` numba threads.

    numba's OpenMP threading layer can reset the process's OpenMP thread count (which is torch's
    ``torch.get_num_threads()``) when it starts; the caller's torch and numba thread counts are
    restored.
    """
    with _LAUNCH_LOCK:
        if threads == 1:
            serial(*args)
            return
        torch_threads, numba_threads = torch.get_num_threads(), numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            parallel(*args)
        finally:
            numba.set_num_threads(numba_threads)
            if torch.get_num_threads() != torch_threads:
                torch.set_num_threads(torch_threads)


def _chunks(num_games: int, threads: int) -> int:
    """Chunks of games (each with its own workspaces) for a launch on ``threads`` threads."""
    return min(num_games, 8 * threads) if threads > 1 else 1


def _parallel_twin(py_func):
    """A copy of ``py_func`` under another name, for its ``parallel=True`` compilation: numba's
    disk cache is keyed by the function's name and line, not by its options, so a serial and a
    parallel compilation of one function would load each other's code."""
    twin = types.FunctionType(
        py_func.__code__,
        py_func.__globals__,
        py_func.__name__ + "_parallel",
        py_func.__defaults__,
        py_func.__closure__,
    )
    twin.__qualname__ = py_func.__qualname__ + "_parallel"
    twin.__doc__ = py_func.__doc__
    return twin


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


def _lh_batch_impl(p1, p2, labels, max_pivots, pivot_tol, ratio_tol, x, y, ok, iters):
    """One Lemke–Howson path per game (see :func:`lemke_howson_numba`); ``prange`` over games."""
    for g in prange(p1.shape[0]):
        o, s = _one_game(p1[g], p2[g], labels[g], max_pivots, pivot_tol, ratio_tol, x[g], y[g])
        ok[g] = o
        iters[g] = s


_lh_batch = njit(cache=True)(_lh_batch_impl)
_lh_batch_parallel = njit(cache=True, parallel=True)(_parallel_twin(_lh_batch_impl))


def lemke_howson_numba(
    p1: torch.Tensor,
    p2: torch.Tensor,
    labels: torch.Tensor,
    max_pivots: int,
    pivot_tol: float,
    ratio_tol: float,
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
    _launch(
        _lh_batch,
        _lh_batch_parallel,
        _threads(g),
        a,
        b,
        lab,
        max_pivots,
        pivot_tol,
        ratio_tol,
        x,
        y,
        ok,
        iters,
    )
    return torch.from_numpy(x), torch.from_numpy(y), torch.from_numpy(ok), torch.from_numpy(iters)


_SELECTION_CODES = {"welfare": 0, "first": 1, "player1": 2, "player2": 3}


def _llvm_binary_intrinsic(name: str | None):
    """A numba function ``f(x, y)`` on two floats of one type.

    ``name`` is an LLVM min/max intrinsic (``"llvm.maxnum"``), called with the ``nnan`` and
    ``nsz`` flags: on a NaN argument its result is undefined, so the kernels use a min/max only
    after the payoff sum of the same pass has shown the game's payoffs finite. With
    ``name=None``, ``f`` adds with the ``reassoc`` flag. Both let the loop vectoriser turn a
    reduction into SIMD code without fast-math on the rest of the loop (numba's ``max``
    compiles to a NaN-aware branch that is not vectorised; maxnum without ``nnan`` becomes a
    compare-and-blend per element; ~2x slower each, measured).
    """

    @numba.extending.intrinsic
    def call(typingctx, x, y):
        if not (isinstance(x, numba.types.Float) and x == y):
            return None

        def codegen(context, builder, signature, args):
            if name is None:
                return builder.fadd(*args, flags=("reassoc",))
            ty = context.get_value_type(x)
            fnty = llvmlite.ir.FunctionType(ty, [ty, ty])
            fn = builder.module.declare_intrinsic(name, [ty], fnty)
            return builder.call(fn, args, fastmath=("nnan", "nsz"))

        return x(x, y), codegen

    return call


if AVAILABLE:
    _maxnum = _llvm_binary_intrinsic("llvm.maxnum")
    _minnum = _llvm_binary_intrinsic("llvm.minnum")
    _add_reassoc = _llvm_binary_intrinsic(None)


# The per-game helpers are inlined into the batch loop (numba calls between functions take
# array arguments with reference counting, which costs more than a game's arithmetic).
@njit(cache=True, inline="always")
def _scan_payoffs(f1, f2, g):
    """One vectorised pass over game ``g`` of flat payoffs ``f1, f2 [G, K]``:
    ``(lo1, hi1, lo2, hi2, max(f1 + f2), sum(f1 + f2))``.

    The sum (in any order, so that it vectorises) is NaN or inf when a payoff is (it can also
    overflow on finite payoffs); the other values are then meaningless and must not be used.
    """
    lo1 = hi1 = f1[g, 0]
    lo2 = hi2 = f2[g, 0]
    w = f1[g, 0] + f2[g, 0]
    s = w
    for k in range(1, f1.shape[1]):
        x = f1[g, k]
        y = f2[g, k]
        lo1 = _minnum(lo1, x)
        hi1 = _maxnum(hi1, x)
        lo2 = _minnum(lo2, y)
        hi2 = _maxnum(hi2, y)
        z = x + y
        w = _maxnum(w, z)
        s = _add_reassoc(s, z)
    return lo1, hi1, lo2, hi2, w, s


@njit(cache=True, inline="always")
def _first_maximiser(f1, f2, g, sel, top):
    """First flat index ``k`` of game ``g`` whose score (``sel``: 0 welfare ``f1 + f2``, 2
    ``f1``, 3 ``f2``) equals ``top``: branch-free min-reductions, one loop per score, so that
    each vectorises (a branch on ``sel`` inside the loop does not)."""
    n = f1.shape[1]
    k = n
    if sel == 0:
        for q in range(n):
            k = min(k, q if f1[g, q] + f2[g, q] == top else n)
    elif sel == 2:
        for q in range(n):
            k = min(k, q if f1[g, q] == top else n)
    else:
        for q in range(n):
            k = min(k, q if f2[g, q] == top else n)
    return min(k, n - 1)


@njit(cache=True, inline="always")
def _pure_one(f1, f2, g, a2, tie_tol, sel, col, row, stats):
    """Pure-equilibrium stage of game ``g`` of flat payoffs ``f1, f2 [G, A1 * A2]``.

    ``col [A2]``, ``row [A1]`` are workspaces; ``tie_tol`` has the payoffs' dtype, so ties are
    judged in that dtype. Writes ``stats[g] = (range 1, range 2, regret 1, regret 2, v1, v2,
    payoff sum)`` of the selected joint action and returns its flat index, -1 when the game has
    no pure equilibrium, or -2 (and only the payoff sum) when its payoff sum is not finite: NaN or
    inf payoffs, for which the ``nnan`` min/max results are undefined and are not used, or an
    overflowing sum.

    For a selection that maximises a score (welfare, player 1, player 2), the joint action of
    largest score is checked first: when it is an equilibrium it is the selected one (no
    equilibrium scores more, and the first maximiser in row-major order wins ties, as in the full
    scan). On (near-)team games it almost always is, which makes the stage two vectorised passes
    over the payoffs (the scan and the search for the first maximiser) plus ``A1 + A2`` reads.
    Otherwise (and for ``"first"``) every joint action is checked against the best-response payoffs.
    """
    a1 = f1.shape[1] // a2
    lo1, hi1, lo2, hi2, best_welfare, stats[g, 6] = _scan_payoffs(f1, f2, g)
    if not np.isfinite(stats[g, 6]):
        return -2  # NaN/inf payoffs (or an overflowing sum): left to the caller
    r1 = hi1 - lo1
    r2 = hi2 - lo2
    s1 = tie_tol * r1  # within tie_tol of the range counts as a best response
    s2 = tie_tol * r2
    stats[g, 0] = r1
    stats[g, 1] = r2
    k = -1
    if sel != 1:
        k = _first_maximiser(
            f1, f2, g, sel, best_welfare if sel == 0 else (hi1 if sel == 2 else hi2)
        )
        i = k // a2
        j = k - i * a2
        c = f1[g, j]
        for q in range(1, a1):
            c = _maxnum(c, f1[g, q * a2 + j])
        r = f2[g, i * a2]
        for q in range(1, a2):
            r = _maxnum(r, f2[g, i * a2 + q])
        if not (f1[g, k] >= c - s1 and f2[g, k] >= r - s2):
            k = -1
    if k < 0:  # full scan: every joint action against the best responses
        col[:] = f1[g, :a2]
        for i in range(a1):
            r = f2[g, i * a2]
            for j in range(a2):
                col[j] = _maxnum(col[j], f1[g, i * a2 + j])
                r = _maxnum(r, f2[g, i * a2 + j])
            row[i] = r
        best = -np.inf
        for i in range(a1):
            for j in range(a2):
                x = f1[g, i * a2 + j]
                y = f2[g, i * a2 + j]
                if x >= col[j] - s1 and y >= row[i] - s2:
                    if sel == 0:
                        score = x + y
                    elif sel == 1:
                        score = 0.0
                    elif sel == 2:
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
        c = col[j]
        r = row[i]
    stats[g, 2] = np.float64(c) - np.float64(f1[g, k])  # player 1's regret of the selected action
    stats[g, 3] = np.float64(r) - np.float64(f2[g, k])
    stats[g, 4] = f1[g, k]
    stats[g, 5] = f2[g, k]
    return k


def _pure_batch_impl(
    m1, m2, tie_tol, sel, tol, n_chunks, index, found, bad, stats, pi1, pi2, converged
):
    """Pure-equilibrium stage of games ``[G, A1, A2]`` (see :func:`pure_stage_numba`); ``prange``
    over chunks of games that share their workspaces."""
    g_count, a1, a2 = m1.shape
    f1 = m1.reshape(g_count, a1 * a2)
    f2 = m2.reshape(g_count, a1 * a2)
    for c in prange(n_chunks):
        col = np.empty(a2, m1.dtype)
        row = np.empty(a1, m1.dtype)
        for g in range(c * g_count // n_chunks, (c + 1) * g_count // n_chunks):
            k = _pure_one(f1, f2, g, a2, tie_tol, sel, col, row, stats)
            bad[g] = k == -2 or not (np.isfinite(stats[g, 0]) and np.isfinite(stats[g, 1]))
            found[g] = k >= 0
            for i in range(a1):
                pi1[g, i] = 0
            for j in range(a2):
                pi2[g, j] = 0
            if k >= 0:
                index[g] = k
                pi1[g, k // a2] = 1
                pi2[g, k % a2] = 1
                converged[g] = stats[g, 2] <= tol * stats[g, 0] and stats[g, 3] <= tol * stats[g, 1]
            else:
                index[g] = 0
                for q in range(0 if k == -2 else 2, 6):  # keep the ranges of solved games
                    stats[g, q] = 0.0
                converged[g] = False


_pure_batch = njit(cache=True)(_pure_batch_impl)
_pure_batch_parallel = njit(cache=True, parallel=True)(_parallel_twin(_pure_batch_impl))


def pure_stage_numba(
    m1: torch.Tensor, m2: torch.Tensor, tie_tol: float, selection: str, tol: float
) -> dict:
    """Fused CPU pure-equilibrium stage of games ``[G, A1, A2]`` (one pass per game).

    Returns the same dict as :func:`marl_manip.nash.pure.pure_stage_torch`, except that the
    games flagged ``bad`` (NaN/inf payoffs, or finite ones whose sum overflows) are not solved:
    the caller redoes them with the torch stage, which checks them exactly.
    """
    _require_numba()
    a = m1.contiguous().numpy()
    b = m2.contiguous().numpy()
    g, a1, a2 = a.shape
    index = np.empty(g, np.int64)
    found = np.empty(g, np.bool_)
    bad = np.empty(g, np.bool_)
    converged = np.empty(g, np.bool_)
    stats = np.empty((g, 7), np.float64)
    pi1 = np.empty((g, a1), a.dtype)
    pi2 = np.empty((g, a2), a.dtype)
    with np.errstate(over="ignore"):  # a float32 tie_tol beyond 3e38 is inf, as in torch
        tie = a.dtype.type(tie_tol)
    threads = _threads(g)
    _launch(
        _pure_batch,
        _pure_batch_parallel,
        threads,
        a,
        b,
        tie,
        _SELECTION_CODES[selection],
        tol,
        _chunks(g, threads),
        index,
        found,
        bad,
        stats,
        pi1,
        pi2,
        converged,
    )
    st = torch.from_numpy(stats)
    regret1, regret2 = st[:, 2], st[:, 3]
    return {
        "index": torch.from_numpy(index),
        "found": torch.from_numpy(found),
        "bad": torch.from_numpy(bad),
        "rng1": st[:, 0],
        "rng2": st[:, 1],
        "regret1": regret1,
        "regret2": regret2,
        "v1": st[:, 4],
        "v2": st[:, 5],
        "values": st[:, 4:6].clone(),  # its own contiguous storage: it is returned to users
        "gap": torch.maximum(regret1, regret2),
        "converged": torch.from_numpy(converged),
        "pi1": torch.from_numpy(pi1),
        "pi2": torch.from_numpy(pi2),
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
                m1[g],
                m2[g],
                label,
                max_pivots,
                pivot_tol,
                ratio_tol,
                x[g],
                y[g],
                out[g],
                p1,
                p2,
                t0,
                t1,
                b0,
                b1,
                cand,
                ratio,
                round32,
            )


@njit(cache=True)
def _solve_one(
    a,
    b,
    label,
    max_pivots,
    pivot_tol,
    ratio_tol,
    x,
    y,
    out,
    p1,
    p2,
    t0,
    t1,
    b0,
    b1,
    cand,
    ratio,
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
_solve_batch_parallel = njit(cache=True, parallel=True)(_parallel_twin(_solve_batch_impl))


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
    threads = _threads(g)
    _launch(
        _solve_batch,
        _solve_batch_parallel,
        threads,
        a,
        b,
        label,
        max_pivots,
        pivot_tol,
        ratio_tol,
        x,
        y,
        out,
        iters,
        _chunks(g, threads),
        round32,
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
