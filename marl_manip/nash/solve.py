"""``solve_bimatrix``: verified equilibria of a batch of bimatrix games."""

from __future__ import annotations

import torch

from ._validation import (
    check_bimatrix,
    check_choice,
    check_finite,
    check_positive,
    check_positive_int,
)
from .lemke_howson import lemke_howson_flat
from .numba_backend import AVAILABLE as _NUMBA_AVAILABLE
from .numba_backend import pure_stage_numba, solve_lemke_howson_numba
from .pure import PROFILE_KEYS, pure_profiles, pure_stage_torch
from .result import BimatrixSolution
from .selection import BIMATRIX_SELECTIONS, select_candidates, selection_score
from .support_enumeration import support_enumeration_flat
from .tolerances import (
    FALLBACK_SUPPORT_ENUMERATION_MAX_ACTIONS,
    MAX_PIVOTS,
    NASH_TOL,
    PIVOT_TOL,
    RATIO_TOL,
    SUPPORT_ENUMERATION_MAX_PAIRS,
    TIE_TOL,
)
from .verify import bimatrix_gap, bimatrix_regrets, is_distribution, normalize_payoffs

METHODS: tuple[str, ...] = ("auto", "pure", "lemke_howson", "support_enumeration")
LABELS: tuple[str, ...] = ("first", "all")
BACKENDS: tuple[str, ...] = ("auto", "torch", "numba")


class _Candidates:
    """Best verified pair so far for each game of a flat batch (float64)."""

    def __init__(self, m1, m2, n1, n2, selection: str, tol: float):
        g, a1, a2 = m1.shape
        self.m1, self.m2, self.n1, self.n2 = m1, m2, n1, n2
        self.selection, self.tol = selection, tol
        self.pi1 = m1.new_full((g, a1), 1.0 / a1)
        self.pi2 = m1.new_full((g, a2), 1.0 / a2)
        # No incumbent yet: the first offer always wins.
        self.regret = m1.new_full((g,), float("inf"))
        self.ok = torch.zeros(g, dtype=torch.bool, device=m1.device)
        self.iters = torch.zeros(g, dtype=torch.long, device=m1.device)

    def offer(self, games: torch.Tensor, pi1: torch.Tensor, pi2: torch.Tensor) -> None:
        """Offer ``K`` candidates ``pi1 [g, K, A1]``, ``pi2 [g, K, A2]`` for games ``int64[g]``.

        A verified candidate replaces an unverified incumbent; among verified candidates the
        selection rule decides (the incumbent wins ties); among unverified ones, the lower regret.
        """
        n1, n2 = self.n1[games].unsqueeze(1), self.n2[games].unsqueeze(1)
        r1, r2 = bimatrix_regrets(n1, n2, pi1, pi2)
        regret = torch.maximum(r1, r2)  # [g, K]
        valid = (regret <= self.tol) & is_distribution(pi1) & is_distribution(pi2)
        v1 = (pi1.unsqueeze(-2) @ self.m1[games].unsqueeze(1) @ pi2.unsqueeze(-1))[..., 0, 0]
        v2 = (pi1.unsqueeze(-2) @ self.m2[games].unsqueeze(1) @ pi2.unsqueeze(-1))[..., 0, 0]
        # Column 0 is the incumbent, so first-max selection keeps it on ties.
        inc1, inc2 = self.pi1[games], self.pi2[games]
        iv1 = (inc1.unsqueeze(-2) @ self.m1[games] @ inc2.unsqueeze(-1))[..., 0, 0]
        iv2 = (inc1.unsqueeze(-2) @ self.m2[games] @ inc2.unsqueeze(-1))[..., 0, 0]
        values = torch.cat([torch.stack([iv1, iv2], -1)[:, None], torch.stack([v1, v2], -1)], 1)
        all_valid = torch.cat([self.ok[games, None], valid], 1)
        all_regret = torch.cat([self.regret[games, None], regret], 1)
        index, found = select_candidates(selection_score(values, self.selection), all_valid)
        index = torch.where(found, index, all_regret.argmin(1))
        all1 = torch.cat([inc1[:, None], pi1], 1)
        all2 = torch.cat([inc2[:, None], pi2], 1)
        ar = torch.arange(games.numel(), device=games.device)
        self.pi1[games] = all1[ar, index]
        self.pi2[games] = all2[ar, index]
        self.regret[games] = all_regret[ar, index]
        self.ok[games] = all_valid[ar, index]

    def failing(self) -> torch.Tensor:
        return torch.nonzero(~self.ok).squeeze(1)


def _run_lemke_howson(cands: _Candidates, games: torch.Tensor, labels, lh_kwargs) -> None:
    g = games.numel()
    if g == 0:
        return
    a1, a2 = cands.m1.shape[1:]
    if labels == "all":
        lab = torch.arange(a1 + a2, device=games.device).repeat(g)
        rep = a1 + a2
    else:
        lab = torch.full((g,), labels, dtype=torch.long, device=games.device)
        rep = 1
    src = games.repeat_interleave(rep)
    pi1, pi2, _, iters = lemke_howson_flat(cands.n1[src], cands.n2[src], lab, **lh_kwargs)
    cands.iters[games] += iters.view(g, rep).sum(1)
    cands.offer(games, pi1.view(g, rep, a1), pi2.view(g, rep, a2))


def _support_enumeration_fits(a1: int, a2: int, limit: int) -> bool:
    return max(a1, a2) <= limit and (2**a1 - 1) * (2**a2 - 1) <= SUPPORT_ENUMERATION_MAX_PAIRS


def solve_bimatrix(
    m1: torch.Tensor,
    m2: torch.Tensor,
    *,
    method: str = "auto",
    selection: str = "welfare",
    tol: float = NASH_TOL,
    labels: str | int = "first",
    tie_tol: float = TIE_TOL,
    max_pivots: int = MAX_PIVOTS,
    pivot_tol: float = PIVOT_TOL,
    ratio_tol: float = RATIO_TOL,
    retry: bool = True,
    backend: str = "auto",
) -> BimatrixSolution:
    """Verified Nash equilibria of a batch of bimatrix games.

    Args:
        m1: player 1's payoffs ``[*B, A1, A2]`` (float32 or float64, any device; rectangular
            ``A1 != A2`` allowed).
        m2: player 2's payoffs ``[*B, A1, A2]``.
        method: ``"auto"`` (pure equilibria where one exists, Lemke–Howson for the rest),
            ``"pure"`` (pure equilibria only; games without one get their least-regret joint
            action, flagged ``converged=False``), ``"lemke_howson"`` (batched Lemke–Howson,
            float64 inside) or ``"support_enumeration"`` (exact, all support pairs; games up to
            8×8).
        selection: ``"welfare"`` (largest ``v1 + v2`` among the equilibria found; on team games
            the best joint action), ``"first"``, ``"player1"`` or ``"player2"`` (largest value of
            that player). Which equilibria are *found*: ``"pure"``, and ``"auto"`` on a game with
            a pure equilibrium: all pure ones (mixed ones are not considered); Lemke–Howson: one
            per label tried (``labels``); support enumeration: all equilibria of a nondegenerate
            game.
        tol: relative Nash-gap tolerance, ``NASH_TOL = 1e-6``: a game is ``converged`` when each
            player's regret is at most ``tol`` times that player's payoff range.
        labels: Lemke–Howson initial labels: ``"first"`` (label 0), ``"all"`` (all ``A1 + A2``
            labels in one batch, the selection rule picks among the verified results) or an int
            in ``[0, A1 + A2)``.
        tie_tol: relative tie tolerance of the pure best-response masks, ``TIE_TOL = 1e-9``
            (evaluated in the input dtype, so float32 payoffs tie only when equal to float32
            resolution).
        max_pivots: Lemke–Howson pivot cap per path, ``MAX_PIVOTS = 2000``.
        pivot_tol: ``PIVOT_TOL = 1e-10``.
        ratio_tol: ``RATIO_TOL = 1e-13``.
        retry: games that fail verification after the first attempt are retried with all labels,
            then with support enumeration when both players have at most
            ``FALLBACK_SUPPORT_ENUMERATION_MAX_ACTIONS = 6`` actions; what still fails is returned
            with ``converged=False`` and its gap.
        backend: ``"torch"`` (batched tensor ops, CPU or CUDA), ``"numba"`` (CPU only: the
            pure stage and the first Lemke–Howson path fused into compiled one-pass-per-game
            kernels, see :mod:`marl_manip.nash.numba_backend`; calls of at least
            ``numba_backend.PARALLEL_MIN_GAMES = 2048`` games use ``torch.get_num_threads()``
            threads, smaller ones one) or ``"auto"`` (numba for CPU tensors when numba is
            installed, torch otherwise). Both backends take the same pivots and return the same
            pairs up to float rounding.

    Returns:
        :class:`BimatrixSolution` with ``pi1 [*B, A1]``, ``pi2 [*B, A2]``, ``values [*B, 2]``,
        ``nash_gap [*B]``, ``converged bool[*B]``, ``pure bool[*B]``, ``num_iter int64[*B]``,
        in the dtype and on the device of ``m1``.

    Raises:
        TypeError: non-tensor or non-float payoffs.
        ValueError: mismatched shapes (both shapes are quoted), NaN/inf payoffs (the first bad
            batch index is quoted), unknown ``method``/``selection``/``labels``/``backend``.

    Example:
        >>> import torch
        >>> from marl_manip.nash import solve_bimatrix
        >>> rps = torch.tensor([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])
        >>> m1 = torch.stack([rps, torch.eye(3)])  # [B=2, A1=3, A2=3]
        >>> m2 = torch.stack([-rps, torch.eye(3)])
        >>> sol = solve_bimatrix(m1, m2)
        >>> sol.pi1
        tensor([[0.3333, 0.3333, 0.3333],
                [1.0000, 0.0000, 0.0000]])
        >>> sol.values.shape, sol.converged, sol.pure
        (torch.Size([2, 2]), tensor([True, True]), tensor([False,  True]))
    """
    m1, m2 = check_bimatrix(m1, m2)
    check_choice(method, "method", METHODS)
    check_choice(selection, "selection", BIMATRIX_SELECTIONS)
    check_choice(backend, "backend", BACKENDS)
    tol = check_positive(tol, "tol")
    tie_tol = check_positive(tie_tol, "tie_tol")
    pivot_tol = check_positive(pivot_tol, "pivot_tol")
    ratio_tol = check_positive(ratio_tol, "ratio_tol")
    max_pivots = check_positive_int(max_pivots, "max_pivots")
    *batch, a1, a2 = m1.shape
    if isinstance(labels, bool) or not (
        labels in LABELS or (isinstance(labels, int) and 0 <= labels < a1 + a2)
    ):
        raise ValueError(
            f"labels must be one of {LABELS} or an int in [0, {a1 + a2}), got {labels!r}"
        )
    if backend == "auto":
        backend = "numba" if (m1.device.type == "cpu" and _NUMBA_AVAILABLE) else "torch"
    if backend == "numba" and m1.device.type != "cpu":
        raise ValueError(f"backend='numba' needs CPU tensors, got device {m1.device}")
    dtype, device = m1.dtype, m1.device
    x1 = m1.detach().reshape(-1, a1, a2)
    x2 = m2.detach().reshape(-1, a1, a2)
    g = x1.shape[0]

    # One pass over the payoffs: ranges, NaN/inf check and the pure-equilibrium stage.
    stage = (pure_stage_numba if backend == "numba" else pure_stage_torch)(
        x1, x2, tie_tol, selection, tol
    )
    if g and bool(stage["bad"].any()):
        check_finite(m1, "m1", 2)
        check_finite(m2, "m2", 2)
        # Finite payoffs that the stage flagged (an overflowing sum or range): redo them exactly.
        redo = torch.nonzero(stage["bad"]).squeeze(1)
        exact = pure_stage_torch(x1[redo], x2[redo], tie_tol, selection, tol)
        if bool(exact["bad"].any()):
            raise ValueError("payoff range overflows (max - min is infinite); rescale the payoffs")
        for key, value in exact.items():
            stage[key][redo] = value
    rng1, rng2 = stage["rng1"], stage["rng2"]

    # The pure stage's strategies and verification, overwritten below for the mixed games.
    pi1, pi2, values, gap, converged = (stage[key] for key in PROFILE_KEYS)
    num_iter = torch.zeros(g, dtype=torch.long, device=device)
    found = stage["found"]
    mixed = torch.arange(g, device=device)  # games left for the mixed solvers
    if method in ("auto", "pure") and g:
        if method == "pure" and not bool(found.all()):
            # No pure equilibrium: the joint action of least relative regret.
            miss = torch.nonzero(~found).squeeze(1)
            y1, y2 = x1[miss].double(), x2[miss].double()
            one = torch.ones_like(rng1[miss])
            cb = y1.amax(-2, keepdim=True)
            rb = y2.amax(-1, keepdim=True)
            regret = torch.maximum(
                (cb - y1) / torch.where(rng1[miss] > 0, rng1[miss], one)[:, None, None],
                (rb - y2) / torch.where(rng2[miss] > 0, rng2[miss], one)[:, None, None],
            )
            k = regret.reshape(miss.numel(), -1).argmin(-1)
            r, c = k // a2, k % a2
            ar = torch.arange(miss.numel(), device=device)
            least = pure_profiles(
                k,
                torch.ones_like(miss, dtype=torch.bool),
                {
                    "rng1": rng1[miss],
                    "rng2": rng2[miss],
                    "regret1": cb[ar, 0, c] - y1[ar, r, c],
                    "regret2": rb[ar, r, 0] - y2[ar, r, c],
                    "v1": y1[ar, r, c],
                    "v2": y2[ar, r, c],
                },
                (a1, a2),
                dtype,
                tol,
            )
            pi1[miss], pi2[miss], values[miss], gap[miss], converged[miss] = (
                least[key] for key in PROFILE_KEYS
            )
            found = torch.ones_like(found)
        mixed = torch.nonzero(~found).squeeze(1)

    by_mixed_solvers = mixed
    fast = (
        backend == "numba"
        and method in ("auto", "lemke_howson")
        and labels != "all"
        and mixed.numel() > 0
    )
    if fast:
        # Fused CPU path: normalise, one Lemke–Howson path, verify; failures go to the retries.
        every = mixed.numel() == g  # method="lemke_howson": no gather/scatter needed
        out = solve_lemke_howson_numba(
            x1 if every else x1[mixed],
            x2 if every else x2[mixed],
            0 if labels == "first" else labels,
            max_pivots,
            pivot_tol,
            ratio_tol,
            round32=dtype == torch.float32,
        )
        # The kernel verified exactly the returned pair (rounded to float32 for float32 input).
        ok = (out["regret1"] <= tol) & (out["regret2"] <= tol)
        ok &= is_distribution(out["pi1"]) & is_distribution(out["pi2"])
        v = torch.stack([out["v1"], out["v2"]], -1)
        if every:
            pi1, pi2 = out["pi1"].to(dtype), out["pi2"].to(dtype)
            num_iter, values, gap, converged = out["num_iter"], v, out["gap"], ok
        else:
            pi1[mixed], pi2[mixed] = out["pi1"].to(dtype), out["pi2"].to(dtype)
            num_iter[mixed], values[mixed], gap[mixed], converged[mixed] = (
                out["num_iter"],
                v,
                out["gap"],
                ok,
            )
        mixed = mixed[~converged[mixed]] if retry else mixed[:0]

    if method != "pure" and mixed.numel():
        w1 = x1[mixed].double()
        w2 = x2[mixed].double()
        n1, _ = normalize_payoffs(w1, 2)
        n2, _ = normalize_payoffs(w2, 2)
        cands = _Candidates(w1, w2, n1, n2, selection, tol)
        local = torch.arange(mixed.numel(), device=device)
        if fast:  # retry of the fused path: start from its (failed) pairs
            cands.offer(local, pi1[mixed].double()[:, None], pi2[mixed].double()[:, None])
            cands.iters += num_iter[mixed]
        if method == "support_enumeration":
            s1, s2, _, _ = support_enumeration_flat(w1, w2, n1, n2, selection, tol)
            cands.offer(local, s1[:, None], s2[:, None])
        else:
            lh_kwargs = dict(
                max_pivots=max_pivots, pivot_tol=pivot_tol, ratio_tol=ratio_tol, backend=backend
            )
            if not fast:
                _run_lemke_howson(cands, local, 0 if labels == "first" else labels, lh_kwargs)
            if retry and labels != "all":
                _run_lemke_howson(cands, cands.failing(), "all", lh_kwargs)
            fits = _support_enumeration_fits(a1, a2, FALLBACK_SUPPORT_ENUMERATION_MAX_ACTIONS)
            todo = cands.failing()
            if retry and fits and todo.numel():
                s1, s2, _, _ = support_enumeration_flat(
                    w1[todo], w2[todo], n1[todo], n2[todo], selection, tol
                )
                cands.offer(todo, s1[:, None], s2[:, None])
        q1 = cands.pi1.to(dtype)
        q2 = cands.pi2.to(dtype)
        # Final verification of exactly the pair that is returned (in its output dtype).
        v, gp, ok = bimatrix_gap(w1, w2, q1, q2, tol)
        pi1[mixed], pi2[mixed] = q1, q2
        values[mixed], gap[mixed], converged[mixed] = v, gp, ok
        num_iter[mixed] = cands.iters

    # Games the mixed solvers saw (all of them for "lemke_howson"/"support_enumeration") are
    # recomputed; a mixed solver may also return a pure pair.
    pure = found.clone()
    if by_mixed_solvers.numel():
        q1, q2 = pi1[by_mixed_solvers], pi2[by_mixed_solvers]
        pure[by_mixed_solvers] = (q1 == 1).any(-1) & (q2 == 1).any(-1)
    return BimatrixSolution(
        pi1=pi1.reshape(*batch, a1),
        pi2=pi2.reshape(*batch, a2),
        values=values.to(dtype).reshape(*batch, 2),
        nash_gap=gap.to(dtype).reshape(batch),
        converged=converged.reshape(batch),
        pure=pure.reshape(batch),
        num_iter=num_iter.reshape(batch),
        method=method,
        tol=tol,
        tie_tol=tie_tol,
        pivot_tol=pivot_tol,
        max_pivots=max_pivots,
    )
