"""``solve_polymatrix``: verified equilibria of batches of N-player polymatrix games.

The game layout (``utility [*B, N, A]``, ``pairwise [*B, N, N, A, A]``) is described in
:mod:`marl_manip.nash.polymatrix_game`. Three phases, each batched over all games in torch:

1. **Exact pure enumeration** when the joint space is small, ``A^N <= enumerate_max``
   (``POLYMATRIX_ENUMERATE_MAX = 4096``: 3 players of 15 actions, 3,375 joint actions, are
   enumerated; 4 players, 50,625, are not). Every joint action is checked against every player's
   best response (``TIE_TOL``), so a pure equilibrium is found wherever one exists and the
   selection rule picks among all of them. Cost ``O(N^2 * A^N)`` per game.
2. **Best-response dynamics** otherwise: from ``2 + random_starts`` pure profiles (every player's
   best response to the uniform profile, every player's optimistic action
   ``argmax_a utility + sum_j max_b pairwise``, then seeded random profiles), players best-respond
   in turn (a player keeps its action when it is within ``TIE_TOL`` of the best) for at most
   ``br_rounds`` rounds; a game stops after the first round in which some start did not move (a
   pure equilibrium). The selection rule picks among the starts settled by then. Cost
   ``O(rounds * N^2 * A)`` per start (torch). A pure equilibrium that no
   start reaches is missed: ``exhaustive=False`` in the result says the search was not exact.
3. **Fictitious play** on the games still without a pure equilibrium (``max_iter`` iterations at
   most, ``FICTITIOUS_PLAY_ITERS = 2000``), each iteration ``O(N^2 * A^2)``. The iterate of
   smallest Nash gap is returned as an ε-equilibrium (or the best pure profile of phase 2 when
   its gap is smaller).

Every returned profile goes through :func:`~marl_manip.nash.polymatrix_game.verify_profiles`
(:func:`~marl_manip.nash.polymatrix_game.polymatrix_gap` without the repeated input checks)
(float64, from the payoffs alone): ``nash_gap`` and ``converged`` come from there, never from a
phase's own bookkeeping.

Backends (``backend=``): ``"torch"`` runs the three phases as batched tensor ops (CPU or CUDA);
``"numba"`` (the default for CPU tensors, ``"auto"``) runs the three phases as one compiled pass
per game with incremental payoff vectors (``O(N A)`` per best-response move, ``O(N^2 A)`` per
fictitious-play iteration, one payoff vector per player and profile of the others when
enumerating) and verifies with the compiled twin of ``verify_profiles``
(:mod:`marl_manip.nash.numba_polymatrix`, which says what it does differently).
``benchmarks/polymatrix_solver.py`` and ``benchmarks/scaling.py`` measure it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from marl_manip.checks import is_int

from ._validation import check_choice, check_positive, check_positive_int
from .numba_backend import resolve_backend
from .numba_polymatrix import polymatrix_search_numba, verify_profiles_numba
from .polymatrix_game import (
    check_polymatrix,
    polymatrix_payoff_ranges,
    polymatrix_to_normal_form,
    verify_profiles,
)
from .result import PolymatrixSolution
from .selection import select_candidates, selection_score, selections_for
from .tolerances import (
    FICTITIOUS_PLAY_ITERS,
    NASH_TOL,
    POLYMATRIX_BR_ROUNDS,
    POLYMATRIX_ENUMERATE_MAX,
    POLYMATRIX_RANDOM_STARTS,
    TIE_TOL,
)

__all__ = ["solve_polymatrix"]


class _PureSearch(NamedTuple):
    actions: torch.Tensor  # int64 [G, N] selected (or least-regret) pure profile
    found: torch.Tensor  # bool [G] a pure equilibrium was found
    rounds: torch.Tensor  # int64 [G] best-response rounds spent (0 when enumerated)
    regret: torch.Tensor  # [G] largest relative regret of ``actions`` (0 where found)


def _normalized(utility: torch.Tensor, pairwise: torch.Tensor):
    """Games with every player's payoff range mapped to ``[0, 1]`` (equilibria unchanged).

    The offset goes into the utility term; a constant player keeps scale 1.
    """
    lo, hi = polymatrix_payoff_ranges(utility, pairwise)
    rng = hi - lo
    scale = torch.where(rng > 0, rng, torch.ones_like(rng))  # [G, N]
    return (utility - lo[..., None]) / scale[..., None], pairwise / scale[..., None, None, None]


def _enumerate_pure(utility, pairwise, raw_u, raw_p, selection, tie_tol) -> _PureSearch:
    """Phase 1: every joint action of games ``[G, N, A]`` / ``[G, N, N, A, A]`` (normalised)."""
    g, n, a = utility.shape
    full = polymatrix_to_normal_form(utility, pairwise)  # [G, N, A, ..., A]
    regret = torch.stack(
        [full[:, k].amax(dim=1 + k, keepdim=True) - full[:, k] for k in range(n)], 1
    ).amax(1)  # [G, A, ..., A]
    joint = a**n  # explicit sizes: the batch may be empty
    valid = regret.reshape(g, joint) <= tie_tol
    values = polymatrix_to_normal_form(raw_u, raw_p).reshape(g, n, joint).transpose(1, 2)
    index, found = select_candidates(selection_score(values, selection), valid)
    index = torch.where(found, index, regret.reshape(g, joint).argmin(-1))
    actions = torch.stack(torch.unravel_index(index, (a,) * n), -1)
    least = regret.reshape(g, joint).gather(-1, index[:, None]).squeeze(-1)
    zeros = torch.zeros(g, dtype=torch.long, device=utility.device)
    return _PureSearch(actions, found, zeros, torch.where(found, torch.zeros_like(least), least))


def _starts(utility, matrix, random_starts: int) -> torch.Tensor:
    """Start profiles ``int64 [G, S, N]``, ``S = 2 + random_starts``, deterministic."""
    g, n, a = utility.shape
    uniform = torch.full_like(utility, 1.0 / a)
    to_uniform = _vectors(utility, matrix, uniform).argmax(-1)
    # max over each partner's actions (the diagonal blocks are zero), summed over partners
    optimistic = (utility + matrix.reshape(g, n, a, n, a).amax(-1).sum(-1)).argmax(-1)
    rand = _random_starts(g, n, a, random_starts, utility.device)
    return torch.cat([to_uniform[:, None], optimistic[:, None], rand], 1)


def _random_starts(g: int, n: int, a: int, random_starts: int, device) -> torch.Tensor:
    """The seeded random start profiles ``int64 [G, random_starts, N]`` (both backends)."""
    gen = torch.Generator(device=device).manual_seed(0)
    return torch.randint(a, (g, random_starts, n), generator=gen, device=device)


def _block_matrix(pairwise: torch.Tensor) -> torch.Tensor:
    """``pairwise [G, N, N, A, A]`` (diagonal zero) as one matrix ``[G, N*A, N*A]``.

    Row ``k*A + a``, column ``j*A + b`` holds ``pairwise[k, j, a, b]``, so the payoff vectors of
    a profile ``pi [G, N, A]`` are ``utility + (matrix @ pi.reshape(G, N*A, 1))``: one batched
    matmul per evaluation instead of an einsum over the five-dimensional tensor.
    """
    g, n, _, a, _ = pairwise.shape
    return pairwise.permute(0, 1, 3, 2, 4).reshape(g, n * a, n * a)


def _best_response_dynamics(
    utility, matrix, raw_u, raw_matrix, selection, tie_tol, random_starts, max_rounds
) -> _PureSearch:
    """Phase 2: sequential best responses from several pure starts (normalised games).

    ``matrix``/``raw_matrix``: :func:`_block_matrix` of the normalised and the raw pair tables.
    """
    g, n, a = utility.shape
    profile = _starts(utility, matrix, random_starts)  # [G, S, N]
    s = profile.shape[1]
    rounds = torch.zeros(g, dtype=torch.long, device=utility.device)
    settled = torch.zeros(g, dtype=torch.bool, device=utility.device)
    for r in range(1, max_rounds + 1):
        # Only games where no start has settled yet keep iterating (compacted each round).
        active = torch.nonzero(~settled).squeeze(1)
        if active.numel() == 0:
            break
        sub, block_rows, own = profile[active], matrix[active], utility[active]
        moved = torch.zeros(active.numel(), s, dtype=torch.bool, device=utility.device)
        for k in range(n):
            # payoff of each own action against the others' current actions: [G', S, A]
            onehot = torch.nn.functional.one_hot(sub, a).to(utility.dtype)  # [G', S, N, A]
            block = block_rows[:, k * a : (k + 1) * a]  # [G', A, N*A]
            vec = own[:, None, k] + (block @ onehot.reshape(-1, s, n * a).mT).mT
            cur = vec.gather(-1, sub[:, :, k : k + 1]).squeeze(-1)
            best, arg = vec.max(-1)
            # Keep the current action when it is within tie_tol of the best (no tie cycling).
            move = cur < best - tie_tol
            sub[:, :, k] = torch.where(move, arg, sub[:, :, k])
            moved |= move
        profile[active] = sub
        rounds[active] = r
        # A start nobody moved away from during a whole round is a pure equilibrium.
        settled[active] = (~moved).any(-1)
    pure = torch.nn.functional.one_hot(profile, a).to(utility.dtype)  # [G, S, N, A]
    columns = pure.reshape(g, s, n * a).mT  # [G, N*A, S]: one matmul for all starts
    vec = utility[:, None] + (matrix @ columns).mT.reshape(g, s, n, a)
    regret = (vec.amax(-1) - (vec * pure).sum(-1)).amax(-1)  # [G, S] (relative)
    valid = regret <= tie_tol
    raw_vec = raw_u[:, None] + (raw_matrix @ columns).mT.reshape(g, s, n, a)
    values = (raw_vec * pure).sum(-1)  # [G, S, N]
    index, found = select_candidates(selection_score(values, selection), valid)
    index = torch.where(found, index, regret.argmin(-1))
    pick = index[:, None, None].expand(g, 1, n)
    actions = profile.gather(1, pick).squeeze(1)
    spent = rounds
    least = regret.gather(1, index[:, None]).squeeze(1)
    return _PureSearch(actions, found, spent, torch.where(found, torch.zeros_like(least), least))


def _vectors(utility: torch.Tensor, matrix: torch.Tensor, strategies: torch.Tensor):
    """Payoff vectors ``[..., N, A]`` of ``strategies [..., N, A]`` (``matrix [..., N*A, N*A]``)."""
    flat = strategies.reshape(*strategies.shape[:-2], -1, 1)
    return utility + (matrix @ flat).reshape(strategies.shape)


def _fictitious_play(utility, matrix, tol, max_iter):
    """Phase 3: ``(strategies [G, N, A], relative gap [G], iteration [G])`` of the best iterate."""
    g, n, a = utility.shape
    cur = torch.full_like(utility, 1.0 / a)
    best = cur.clone()
    best_gap = utility.new_full((g,), float("inf"))
    spent = torch.zeros(g, dtype=torch.long, device=utility.device)
    for t in range(1, max_iter + 1):
        vec = _vectors(utility, matrix, cur)
        gap = (vec.amax(-1) - (vec * cur).sum(-1)).amax(-1)
        better = gap < best_gap
        best = torch.where(better[:, None, None], cur, best)
        best_gap = torch.where(better, gap, best_gap)
        spent = torch.where(better, torch.full_like(spent, t), spent)
        if bool((best_gap <= tol).all()):
            break
        # Simultaneous fictitious play: each empirical mixture moves towards its best response.
        cur = cur + (torch.nn.functional.one_hot(vec.argmax(-1), a).to(cur.dtype) - cur) / (t + 1)
    return best, best_gap, spent


def solve_polymatrix(
    utility: torch.Tensor,
    pairwise: torch.Tensor,
    *,
    selection: str = "welfare",
    tol: float = NASH_TOL,
    tie_tol: float = TIE_TOL,
    max_iter: int = FICTITIOUS_PLAY_ITERS,
    enumerate_max: int = POLYMATRIX_ENUMERATE_MAX,
    random_starts: int = POLYMATRIX_RANDOM_STARTS,
    br_rounds: int = POLYMATRIX_BR_ROUNDS,
    backend: str = "auto",
) -> PolymatrixSolution:
    """Equilibria of a batch of polymatrix games (see the module docstring for the method).

    Args:
        utility: ``[*B, N, A]``, float32 or float64.
        pairwise: ``[*B, N, N, A, A]`` (``pairwise[..., k, j, a, b]``: player ``k``'s term for
            ``k`` playing ``a`` and ``j`` playing ``b``; diagonal blocks ignored).
        selection: ``"welfare"`` (largest sum of values), ``"first"`` or ``"player{k}"``
            (``k`` in ``1..N``), among the pure equilibria found.
        tol: relative Nash-gap tolerance of ``converged``, ``NASH_TOL = 1e-6``.
        tie_tol: relative tie tolerance of best responses, ``TIE_TOL = 1e-9``.
        max_iter: fictitious-play iterations, ``FICTITIOUS_PLAY_ITERS = 2000``.
        enumerate_max: enumerate pure equilibria exactly when ``A^N`` is at most this,
            ``POLYMATRIX_ENUMERATE_MAX = 4096``.
        random_starts: random starts of best-response dynamics, ``POLYMATRIX_RANDOM_STARTS = 8``.
        br_rounds: best-response rounds per start, ``POLYMATRIX_BR_ROUNDS = 10``.
        backend: ``"torch"`` (batched tensor ops, CPU or CUDA), ``"numba"`` (CPU only, one
            compiled pass per game, :mod:`marl_manip.nash.numba_polymatrix`) or ``"auto"``
            (numba for CPU tensors where it is installed, torch otherwise).

    Returns:
        :class:`~marl_manip.nash.PolymatrixSolution` (``strategies [*B, N, A]``,
        ``values [*B, N]``, ``nash_gap [*B]``, ``converged``, ``pure``, ``num_iter``,
        ``exhaustive``), in the input dtype.

    Example:
        >>> import torch
        >>> from marl_manip.nash import solve_polymatrix
        >>> utility = torch.zeros(1, 3, 2)  # [B=1, N=3, A=2]
        >>> pairwise = torch.zeros(1, 3, 3, 2, 2)  # [B, N, N, A, A]
        >>> pairwise[..., 1, 1] = 1.0  # each pair gains 1 when both play action 1
        >>> sol = solve_polymatrix(utility, pairwise)
        >>> sol.strategies.argmax(-1), sol.values
        (tensor([[1, 1, 1]]), tensor([[2., 2., 2.]]))
        >>> bool(sol.converged), bool(sol.pure), sol.exhaustive
        (True, True, True)
    """
    utility, pairwise = check_polymatrix(utility, pairwise)
    n, a = utility.shape[-2], utility.shape[-1]
    check_choice(selection, "selection", selections_for(n))
    tol = check_positive(tol, "tol")
    tie_tol = check_positive(tie_tol, "tie_tol")
    max_iter = check_positive_int(max_iter, "max_iter")
    enumerate_max = check_positive_int(enumerate_max, "enumerate_max")
    br_rounds = check_positive_int(br_rounds, "br_rounds")
    if not is_int(random_starts) or random_starts < 0:
        raise ValueError(f"random_starts must be an int >= 0, got {random_starts!r}")
    backend = resolve_backend(backend, utility.device)
    batch = utility.shape[:-2]
    g = math.prod(batch)  # explicit size: the batch may be empty
    # The search runs in the input dtype (float32 halves the memory traffic of the learner's
    # games); the returned profile is verified in float64 from the payoffs.
    raw_u = utility.detach().reshape(g, n, a)
    exhaustive = a**n <= enumerate_max
    if backend == "numba":
        # The kernel ignores the diagonal blocks and normalises by the ranges itself.
        raw_p = pairwise.detach().reshape(g, n, n, a, a)
        strategies, _, num_iter = polymatrix_search_numba(
            raw_u,
            raw_p,
            _random_starts(g, n, a, 0 if exhaustive else random_starts, utility.device),
            selection=selection,
            tie_tol=tie_tol,
            tol=tol,
            br_rounds=br_rounds,
            max_iter=max_iter,
            exhaustive=exhaustive,
        )
        values, gap, converged = verify_profiles_numba(raw_u, raw_p, strategies, tol)
    else:
        keep = ~torch.eye(n, dtype=torch.bool, device=utility.device)
        raw_p = pairwise.detach().reshape(g, n, n, a, a) * keep[:, :, None, None].to(utility.dtype)
        strategies, num_iter = _search_torch(
            raw_u, raw_p, selection, tol, tie_tol, max_iter, exhaustive, random_starts, br_rounds
        )
        values, gap, converged = verify_profiles(raw_u, raw_p, strategies, tol)
    pure = (strategies == 1).any(-1).all(-1) & converged  # a verified pure equilibrium
    return PolymatrixSolution(
        strategies=strategies.to(utility.dtype).reshape(*batch, n, a),
        values=values.to(utility.dtype).reshape(*batch, n),
        nash_gap=gap.to(utility.dtype).reshape(batch),
        converged=converged.reshape(batch),
        pure=pure.reshape(batch),
        num_iter=num_iter.reshape(batch),
        exhaustive=exhaustive,
        tol=tol,
        tie_tol=tie_tol,
        max_iter=max_iter,
    )


def _search_torch(
    raw_u, raw_p, selection, tol, tie_tol, max_iter, exhaustive, random_starts, br_rounds
):
    """The torch backend's profiles ``(strategies float64 [G, N, A], num_iter [G])`` of games
    ``raw_u [G, N, A]`` / ``raw_p [G, N, N, A, A]`` (diagonal blocks zero), before verification."""
    a = raw_u.shape[-1]
    norm_u, norm_p = _normalized(raw_u, raw_p)
    if exhaustive:
        search = _enumerate_pure(norm_u, norm_p, raw_u, raw_p, selection, tie_tol)
    else:
        search = _best_response_dynamics(
            norm_u,
            _block_matrix(norm_p),
            raw_u,
            _block_matrix(raw_p),
            selection,
            tie_tol,
            random_starts,
            br_rounds,
        )
    strategies = torch.nn.functional.one_hot(search.actions, a).double()  # [G, N, A]
    num_iter = search.rounds.clone()

    todo = torch.nonzero(~search.found).squeeze(1)
    if todo.numel():
        mixed, mixed_gap, spent = _fictitious_play(
            norm_u[todo], _block_matrix(norm_p[todo]), tol, max_iter
        )
        better = mixed_gap < search.regret[todo]  # else keep the least-regret pure profile
        mixed = mixed.double()
        mixed = mixed / mixed.sum(-1, keepdim=True)  # float32 iterates drift off the simplex
        strategies[todo] = torch.where(better[:, None, None], mixed, strategies[todo])
        num_iter[todo] = torch.where(better, spent, num_iter[todo])
    return strategies, num_iter
