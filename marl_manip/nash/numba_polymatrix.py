"""CPU backend of :func:`~marl_manip.nash.solve_polymatrix`: one compiled pass per game.

:func:`polymatrix_search_numba` runs the three phases of the torch search
(:mod:`marl_manip.nash.polymatrix`: exact pure enumeration where ``A^N <= enumerate_max``, else
best-response dynamics from the same starts; then fictitious play on the games without a pure
equilibrium) with the same rules: the same regrets and selection over the enumerated joint actions
(row-major order), the same start profiles (the random ones are drawn by the caller with the torch
generator), players best-responding in turn and keeping their action within ``tie_tol`` of the
best, a game stopping after the first round in which some start did not move, the same selection
among the settled starts, the same fictitious-play update and best-iterate rule. What differs:

- **Incremental payoff vectors.** A start keeps every player's payoff vector
  ``v_k = u_k + sum_j f^{kj}[:, b_j]``; when player ``j`` switches from ``b`` to ``b'`` each other
  player's vector changes by ``f^{kj}[:, b'] - f^{kj}[:, b]``: ``O(N A)`` per move instead of the
  torch path's ``O(N^2 A^2)`` matmul per player. Fictitious play keeps ``v`` of the empirical
  mixtures, which is affine in them: ``v <- (1 - 1/(t+1)) v + (u + sum_j f^{kj}[:, br_j])/(t+1)``,
  ``O(N^2 A)`` per iteration instead of ``O(N^2 A^2)``. Enumeration computes one vector per player
  and profile of the others, which gives that player's payoff and regret at ``A`` joint actions at
  once (the torch path builds the ``N * A^N`` normal form). Starts whose end-of-round profile
  repeats are cycling and are no longer iterated (their last-round profile is read back from the
  cycle). The selection and the returned regrets are recomputed from the payoffs, not from the
  running vectors.
- **Float64 and per game.** The search reads float32 or float64 payoffs and computes in float64 on
  the raw payoffs (the torch path searches the normalised payoffs in the input dtype; tolerances are
  the same relative ones, ``tie_tol`` and ``tol`` times each player's payoff range). Each game stops
  on its own: fictitious play ends once that game's best iterate has a relative gap ``<= tol``
  (the torch path iterates until all games of the batch have).

The returned profiles are not trusted: :func:`~marl_manip.nash.solve_polymatrix` verifies them with
:func:`verify_profiles_numba`, a separate pass that recomputes, from the payoffs and the profile
alone, what :func:`~marl_manip.nash.polymatrix_game.verify_profiles` computes (tested against it).
Large calls spread games over numba threads with the bimatrix kernels' policy
(:func:`~marl_manip.nash.numba_backend.launch_threads`).
"""

from __future__ import annotations

import numpy as np
import torch

from .numba_backend import launch_threads
from .numba_runtime import AVAILABLE, compile_serial_and_parallel, launch, njit, num_chunks, prange

if AVAILABLE:
    from .numba_runtime import maxnum, minnum
from .polymatrix_game import check_distributions

__all__ = ["polymatrix_search_numba", "selection_code", "verify_profiles_numba"]


def selection_code(selection: str) -> int:
    """The kernel's code of a selection rule: welfare 0, first 1, ``player{k}`` ``k + 1``."""
    if selection == "welfare":
        return 0
    if selection == "first":
        return 1
    return 1 + int(selection.removeprefix("player"))


@njit(cache=True)
def _argmax(row) -> int:
    """Index of the first maximum of ``row`` (torch's ``argmax`` rule)."""
    arg = 0
    best = row[0]
    for x in range(1, row.shape[0]):
        if row[x] > best:
            best = row[x]
            arg = x
    return arg


@njit(cache=True)
def _ranges(u, p, lo, hi):
    """Each player's exact smallest and largest payoff into ``lo``, ``hi [N]``, as
    :func:`~marl_manip.nash.polymatrix_game.polymatrix_payoff_ranges` (diagonal blocks skipped)."""
    n, a = u.shape
    for k in range(n):
        top_k = -np.inf
        bottom_k = np.inf
        for x in range(a):
            top = float(u[k, x])
            bottom = top
            for j in range(n):
                if j == k:
                    continue
                row = p[k, j, x]
                mx = float(row[0])
                mn = mx
                for y in range(1, a):
                    mx = maxnum(mx, float(row[y]))
                    mn = minnum(mn, float(row[y]))
                top += mx
                bottom += mn
            top_k = max(top_k, top)
            bottom_k = min(bottom_k, bottom)
        lo[k] = bottom_k
        hi[k] = top_k


@njit(cache=True)
def _prepare(u, p, pt, scale, uniform, optimistic):
    """One pass over a game's payoffs: ``pt[k, j, b, a] = p[k, j, a, b]`` in float64 (diagonal
    blocks zero: the columns an action change of player ``j`` adds to player ``k``'s vector,
    contiguous), each player's payoff range ``scale [N]`` (1 where it is 0), and the payoff vectors
    ``[N, A]`` against the uniform profile (``uniform``) and of the optimistic bound
    ``u + sum_j max_b f^{kj}`` (``optimistic``)."""
    n, a = u.shape
    for k in range(n):
        hi = -np.inf
        lo = np.inf
        for x in range(a):
            mean_sum = float(u[k, x])
            top = mean_sum
            bottom = mean_sum
            for j in range(n):
                if j == k:
                    for y in range(a):
                        pt[k, j, y, x] = 0.0
                    continue
                row = p[k, j, x]
                total = 0.0
                mx = float(row[0])
                mn = mx
                for y in range(a):
                    v = float(row[y])
                    pt[k, j, y, x] = v
                    total += v
                    mx = maxnum(mx, v)
                    mn = minnum(mn, v)
                mean_sum += total / a
                top += mx
                bottom += mn
            uniform[k, x] = mean_sum
            optimistic[k, x] = top
            hi = max(hi, top)
            lo = min(lo, bottom)
        scale[k] = hi - lo if hi > lo else 1.0  # a constant player keeps scale 1


@njit(cache=True)
def _pure_vectors(u, pt, profile, vec):
    """``vec [N, A]``: each player's payoff per own action against the pure ``profile``
    (``pt``: :func:`_transposed` payoffs; its diagonal blocks are zero)."""
    n, a = u.shape
    for k in range(n):
        row = vec[k]
        for x in range(a):
            row[x] = u[k, x]
        for j in range(n):
            col = pt[k, j, profile[j]]
            for x in range(a):
                row[x] += col[x]


@njit(cache=True)
def _best_response_rounds(pt, scale, tie_tol, max_rounds, profiles, vecs, history, period):
    """Best-response dynamics of every start ``profiles [S, N]`` (in place) with their payoff
    vectors ``vecs [S, N, A]`` kept incrementally; returns the rounds spent.

    A round is deterministic given the profile it starts from, so a start whose end-of-round
    profile repeats one of an earlier round (``history [S, max_rounds + 1, N]``) cycles with that
    period (``period int64[S]``, 0 while not cycling) and never settles: it is not iterated
    further, and its profile at the last round is read back from the cycle. The result is the one
    of iterating every start for every round.
    """
    s_count, n = profiles.shape
    a = vecs.shape[2]
    history[:, 0] = profiles
    period[:] = 0
    first = np.zeros(s_count, np.int64)  # the round a cycle starts from
    rounds = 0
    for r in range(1, max_rounds + 1):
        rounds = r
        settled = False
        live = False
        for s in range(s_count):
            if period[s]:
                continue
            moved = False
            for k in range(n):
                row = vecs[s, k]
                old = profiles[s, k]
                arg = _argmax(row)
                # Keep the current action when it is within tie_tol of the best (no tie cycling).
                if row[old] < row[arg] - tie_tol * scale[k]:
                    profiles[s, k] = arg
                    moved = True
                    for i in range(n):
                        new_col, old_col, dst = pt[i, k, arg], pt[i, k, old], vecs[s, i]
                        for x in range(a):
                            dst[x] += new_col[x] - old_col[x]
            settled |= not moved
            history[s, r] = profiles[s]
            # Each player moves at most once a round, so a moved profile differs from the last
            # round's: a repeat is of an earlier round, a cycle of period >= 2.
            for q in range(r - 1):
                same = True
                for k in range(n):
                    if history[s, q, k] != profiles[s, k]:
                        same = False
                        break
                if same:
                    period[s] = r - q
                    first[s] = q
                    break
            live |= period[s] == 0
        if settled:  # a start nobody moved away from during a whole round: a pure equilibrium
            break
        if not live:  # every start cycles: none will settle within the remaining rounds
            rounds = max_rounds
            break
    for s in range(s_count):
        if period[s]:
            profiles[s] = history[s, first[s] + (rounds - first[s]) % period[s]]
    return rounds


@njit(cache=True)
def _select_start(u, pt, scale, tie_tol, code, profiles, vec):
    """``(index, found, least regret)`` over the starts ``profiles [S, N]``, as the torch path's
    selection: the first valid maximiser of the selection score, else the least relative regret.
    ``vec [N, A]``: workspace (the vectors are recomputed from the payoffs)."""
    s_count, n = profiles.shape
    pick = -1
    pick_score = -np.inf
    least = 0
    least_regret = np.inf
    for s in range(s_count):
        _pure_vectors(u, pt, profiles[s], vec)
        regret = -np.inf
        score = 0.0
        for k in range(n):
            own = vec[k, profiles[s, k]]
            regret = max(regret, (vec[k, _argmax(vec[k])] - own) / scale[k])
            if code == 0 or code == k + 2:
                score += own
        if regret < least_regret:
            least_regret = regret
            least = s
        if regret <= tie_tol and (pick < 0 or score > pick_score):
            pick = s
            pick_score = score
    if pick >= 0:
        return pick, True, 0.0
    return least, False, least_regret


@njit(cache=True)
def _pure_search(
    u,
    pt,
    scale,
    uniform,
    optimistic,
    random_starts,
    tie_tol,
    code,
    max_rounds,
    profiles,
    vecs,
    history,
    period,
):
    """Phase 2 on one game: best-response dynamics from the best responses to the uniform profile,
    the optimistic actions and ``random_starts [R, N]`` (into ``profiles [R + 2, N]``), then the
    selection. Returns ``(start index, found, least regret, rounds)``."""
    n = u.shape[0]
    for k in range(n):
        profiles[0, k] = _argmax(uniform[k])
        profiles[1, k] = _argmax(optimistic[k])
    profiles[2:] = random_starts
    for s in range(profiles.shape[0]):
        _pure_vectors(u, pt, profiles[s], vecs[s])
    rounds = _best_response_rounds(pt, scale, tie_tol, max_rounds, profiles, vecs, history, period)
    index, ok, regret = _select_start(u, pt, scale, tie_tol, code, profiles, optimistic)
    return index, ok, regret, rounds


@njit(cache=True)
def _enumerate_pure(u, pt, scale, tie_tol, code, regret, score, digits, vec):
    """Phase 1 of the torch search (exact pure enumeration) on one game: every joint action's
    largest relative regret into ``regret [A^N]`` and its selection score into ``score [A^N]``
    (row-major joint order, player 0 most significant), then ``(index, found, least regret)`` as
    :func:`_select_start` picks them. ``digits int64[N]``, ``vec [A]``: workspaces.

    For each player ``k`` and each profile of the others (an odometer over their digits), the
    payoff vector ``u_k + sum_j f^{kj}[:, b_j]`` gives ``k``'s payoff and regret at all ``A``
    joint actions that extend that profile: ``O(N^2 A^N)`` per game.
    """
    n, a = u.shape
    joint = regret.shape[0]
    regret[:] = 0.0
    score[:] = 0.0
    for k in range(n):
        stride = a ** (n - 1 - k)
        digits[:] = 0
        for _ in range(joint // a):
            base = 0
            for x in range(a):
                vec[x] = u[k, x]
            for j in range(n):
                if j != k:
                    base += digits[j] * a ** (n - 1 - j)
                    col = pt[k, j, digits[j]]
                    for x in range(a):
                        vec[x] += col[x]
            top = vec[_argmax(vec)]
            for x in range(a):
                at = base + x * stride
                regret[at] = max(regret[at], (top - vec[x]) / scale[k])
                if code == 0 or code == k + 2:
                    score[at] += vec[x]
            for j in range(n - 1, -1, -1):  # next profile of the others
                if j == k:
                    continue
                digits[j] += 1
                if digits[j] < a:
                    break
                digits[j] = 0
    pick = -1
    least = 0
    for i in range(joint):
        if regret[i] < regret[least]:
            least = i
        if regret[i] <= tie_tol and (pick < 0 or score[i] > score[pick]):
            pick = i
    if pick >= 0:
        return pick, True, 0.0
    return least, False, regret[least]


@njit(cache=True)
def _fictitious_play(u, pt, scale, uniform, tol, max_iter, cur, best, vec, target, br):
    """Simultaneous fictitious play from the uniform profile (payoff vectors ``uniform [N, A]``);
    the best iterate goes to ``best [N, A]``. Returns ``(relative gap, iteration)`` of it.
    ``cur``, ``vec``, ``target`` ``[N, A]`` and ``br int64[N]``: workspaces."""
    n, a = u.shape
    cur[:] = 1.0 / a
    vec[:] = uniform
    best_gap = np.inf
    spent = 0
    for t in range(1, max_iter + 1):
        gap = -np.inf
        for k in range(n):
            arg = _argmax(vec[k])
            if t == 1:
                br[k] = arg
            elif arg != br[k]:
                # target_i = u_i + sum_j f^{ij}[:, br_j]: only the column of player k changes.
                for i in range(n):
                    new_col, old_col, dst = pt[i, k, arg], pt[i, k, br[k]], target[i]
                    for x in range(a):
                        dst[x] += new_col[x] - old_col[x]
                br[k] = arg
            value = 0.0
            for x in range(a):
                value += cur[k, x] * vec[k, x]
            gap = max(gap, (vec[k, arg] - value) / scale[k])
        if gap < best_gap:
            best_gap = gap
            spent = t
            best[:] = cur
        if best_gap <= tol:
            break
        # Each empirical mixture moves towards its best response; the vectors are affine in them.
        if t == 1:
            _pure_vectors(u, pt, br, target)
        step = 1.0 / (t + 1)  # one division per iteration, not per entry
        for k in range(n):
            for x in range(a):
                vec[k, x] += (target[k, x] - vec[k, x]) * step
                cur[k, x] += ((1.0 if x == br[k] else 0.0) - cur[k, x]) * step
    return best_gap, spent


def _search_batch_impl(
    utility,
    pairwise,
    random_starts,
    exhaustive,
    code,
    tie_tol,
    tol,
    max_rounds,
    max_iter,
    n_chunks,
    strategies,
    found,
    num_iter,
):
    """Search games ``utility [G, N, A]``, ``pairwise [G, N, N, A, A]`` by exact enumeration
    (``exhaustive``) or best-response dynamics from ``random_starts int64[G, R, N]``, then
    fictitious play where no pure profile was found; writes ``strategies [G, N, A]`` (float64),
    ``found bool[G]`` (a pure profile within ``tie_tol``) and ``num_iter int64[G]``. ``prange``
    over ``n_chunks`` chunks of games that share their workspaces."""
    g_count, n, a = utility.shape
    s_count = 2 + random_starts.shape[1]
    joint = a**n if exhaustive else 1
    for c in prange(n_chunks):
        regret_all = np.empty(joint)
        score_all = np.empty(joint)
        digits = np.empty(n, np.int64)
        scale = np.empty(n)
        pt = np.empty((n, n, a, a))
        profiles = np.empty((s_count, n), np.int64)
        history = np.empty((s_count, max_rounds + 1, n), np.int64)
        period = np.empty(s_count, np.int64)
        vecs = np.empty((s_count, n, a))
        vec = np.empty((n, a))
        uniform = np.empty((n, a))
        cur = np.empty((n, a))
        best = np.empty((n, a))
        target = np.empty((n, a))
        br = np.empty(n, np.int64)
        for g in range(c * g_count // n_chunks, (c + 1) * g_count // n_chunks):
            u, p = utility[g], pairwise[g]
            _prepare(u, p, pt, scale, uniform, vec)
            if exhaustive:
                index, ok, regret = _enumerate_pure(
                    u, pt, scale, tie_tol, code, regret_all, score_all, digits, vec[0]
                )
                for k in range(n - 1, -1, -1):  # the joint index's digits: player 0 first
                    profiles[0, k] = index % a
                    index //= a
                index, rounds = 0, 0
            else:
                index, ok, regret, rounds = _pure_search(
                    u,
                    pt,
                    scale,
                    uniform,
                    vec,
                    random_starts[g],
                    tie_tol,
                    code,
                    max_rounds,
                    profiles,
                    vecs,
                    history,
                    period,
                )
            found[g] = ok
            num_iter[g] = rounds
            out = strategies[g]
            out[:] = 0.0
            for k in range(n):
                out[k, profiles[index, k]] = 1.0
            if ok:
                continue
            gap, spent = _fictitious_play(
                u, pt, scale, uniform, tol, max_iter, cur, best, vec, target, br
            )
            if gap < regret:  # else keep the least-regret pure profile
                for k in range(n):
                    total = 0.0
                    for x in range(a):
                        total += best[k, x]
                    for x in range(a):
                        out[k, x] = best[k, x] / total
                num_iter[g] = spent


search_batch, search_batch_parallel = compile_serial_and_parallel(_search_batch_impl)


def _verify_batch_impl(utility, pairwise, strategies, tol, values, gap, converged):
    """:func:`~marl_manip.nash.polymatrix_game.verify_profiles` of ``strategies [G, N, A]``
    (float64) in games ``utility [G, N, A]``, ``pairwise [G, N, N, A, A]``, from the payoffs alone
    (float64, diagonal blocks skipped): writes ``values [G, N]``, ``gap [G]`` (payoff units) and
    ``converged bool[G]``. ``prange`` over games."""
    g_count, n, a = utility.shape
    for g in prange(g_count):
        u, p, pi = utility[g], pairwise[g], strategies[g]
        lo = np.empty(n)
        hi = np.empty(n)
        pure_action = np.empty(n, np.int64)
        _ranges(u, p, lo, hi)
        worst = 0.0
        ok = True
        for j in range(n):  # a pure strategy's payoff terms are one column of the table
            pure_action[j] = -1
            for y in range(a):
                if pi[j, y] == 1.0:
                    pure_action[j] = y
        for k in range(n):
            best = -np.inf
            value = 0.0
            for x in range(a):
                v = float(u[k, x])
                for j in range(n):
                    if j == k:
                        continue
                    row = p[k, j, x]
                    if pure_action[j] >= 0:
                        v += row[pure_action[j]]
                    else:
                        other = pi[j]
                        for y in range(a):
                            v += row[y] * other[y]
                best = max(best, v)
                value += pi[k, x] * v
            values[g, k] = value
            regret = max(best - value, 0.0)  # a mixture never beats its best response
            worst = max(worst, regret)
            ok &= regret <= tol * (hi[k] - lo[k])
        gap[g] = worst
        converged[g] = ok


verify_batch, verify_batch_parallel = compile_serial_and_parallel(_verify_batch_impl)


def polymatrix_search_numba(
    utility: torch.Tensor,
    pairwise: torch.Tensor,
    random_starts: torch.Tensor,
    *,
    selection: str,
    tie_tol: float,
    tol: float,
    br_rounds: int,
    max_iter: int,
    exhaustive: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The search on CPU games ``utility [G, N, A]``, ``pairwise [G, N, N, A, A]`` (float32 or
    float64, finite; diagonal blocks ignored): phase 1 (exact pure enumeration, ``exhaustive``) or
    phase 2 (best-response dynamics, from ``random_starts int64[G, R, N]`` besides the two
    deterministic starts), then phase 3 (fictitious play) where no pure profile was found.

    Returns ``(strategies float64 [G, N, A], found bool[G], num_iter int64[G])``: the selected
    pure profile where ``found`` (best-response rounds in ``num_iter``, 0 when enumerated), else
    the fictitious-play iterate of least gap or the least-regret pure profile, whichever is
    smaller (iterations or rounds in ``num_iter``). Unverified: the caller verifies.
    """
    u = utility.contiguous().numpy()
    p = pairwise.contiguous().numpy()
    starts = random_starts.to(torch.int64).contiguous().numpy()  # [G, 0, N] when exhaustive
    g, n, a = u.shape
    strategies = np.empty((g, n, a))
    found = np.empty(g, np.bool_)
    num_iter = np.empty(g, np.int64)
    threads = launch_threads(g)
    launch(
        search_batch,
        search_batch_parallel,
        threads,
        u,
        p,
        starts,
        exhaustive,
        selection_code(selection),
        float(tie_tol),
        float(tol),
        int(br_rounds),
        int(max_iter),
        num_chunks(g, threads),
        strategies,
        found,
        num_iter,
    )
    return torch.from_numpy(strategies), torch.from_numpy(found), torch.from_numpy(num_iter)


def verify_profiles_numba(
    utility: torch.Tensor, pairwise: torch.Tensor, strategies: torch.Tensor, tol: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`~marl_manip.nash.polymatrix_game.verify_profiles` on CPU in one compiled pass per
    game: ``(values float64 [G, N], nash_gap float64 [G], converged bool[G])`` of ``strategies
    [G, N, A]`` in the (validated, finite) games ``[G, N, A]``, ``[G, N, N, A, A]``.

    Raises:
        ValueError: a strategy row is not a distribution (the game is named).
    """
    check_distributions(strategies, utility.shape[:-2])
    u = utility.contiguous().numpy()
    p = pairwise.contiguous().numpy()
    pi = strategies.to(torch.float64).contiguous().numpy()
    g, n, _ = u.shape
    values = np.empty((g, n))
    gap = np.empty(g)
    converged = np.empty(g, np.bool_)
    threads = launch_threads(g)
    launch(
        verify_batch, verify_batch_parallel, threads, u, p, pi, float(tol), values, gap, converged
    )
    return torch.from_numpy(values), torch.from_numpy(gap), torch.from_numpy(converged)
