"""``solve_bimatrix``: verified equilibria of a batch of bimatrix games."""

from __future__ import annotations

from typing import NamedTuple

import torch

from marl_manip.checks import is_int

from ._validation import (
    check_bimatrix,
    check_choice,
    check_finite,
    check_positive,
    check_positive_int,
)
from .lemke_howson import lemke_howson_flat
from .numba_backend import pure_stage_numba, resolve_backend, solve_lemke_howson_numba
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


class _Profiles(NamedTuple):
    """Strategies and their verification for a flat batch of games ``[G]``."""

    pi1: torch.Tensor  # [G, A1], the payoffs' dtype
    pi2: torch.Tensor  # [G, A2]
    values: torch.Tensor  # [G, 2], float64
    gap: torch.Tensor  # [G], float64, payoff units
    converged: torch.Tensor  # bool[G]
    num_iter: torch.Tensor  # int64[G]

    def take(self, games: torch.Tensor) -> _Profiles:
        """The profiles of ``games`` (int64 indices)."""
        return _Profiles(*(field[games] for field in self))

    def merge(self, games: torch.Tensor, part: _Profiles) -> _Profiles:
        """These profiles with those of ``games`` (sorted unique indices) replaced by ``part``.

        Writes in place, except when ``games`` is every game: then ``part`` itself is returned.
        """
        if games.numel() == self.pi1.shape[0]:
            return part
        for field, value in zip(self, part, strict=True):
            field[games] = value
        return self


def _check_labels(labels: object, a1: int, a2: int) -> None:
    if not (labels in LABELS or (is_int(labels) and 0 <= labels < a1 + a2)):
        raise ValueError(
            f"labels must be one of {LABELS} or an int in [0, {a1 + a2}), got {labels!r}"
        )


def _pure_stage(flat1, flat2, m1, m2, backend, tie_tol, selection, tol) -> dict:
    """One pass over the payoffs ``flat1, flat2 [G, A1, A2]``: ranges, NaN/inf check and the
    pure-equilibrium stage (the dict of :func:`~marl_manip.nash.pure.pure_stage_torch`).

    ``m1``, ``m2`` are the caller's payoffs, quoted by the NaN/inf error.
    """
    stage = (pure_stage_numba if backend == "numba" else pure_stage_torch)(
        flat1, flat2, tie_tol, selection, tol
    )
    if flat1.shape[0] and bool(stage["bad"].any()):
        check_finite(m1, "m1", 2)
        check_finite(m2, "m2", 2)
        _redo_flagged_games(stage, flat1, flat2, tie_tol, selection, tol)
    return stage


def _redo_flagged_games(stage: dict, flat1, flat2, tie_tol, selection, tol) -> None:
    """Finite payoffs that the stage flagged (an overflowing sum or range): redo them exactly
    with the torch stage, in place in ``stage``."""
    flagged = torch.nonzero(stage["bad"]).squeeze(1)
    exact = pure_stage_torch(flat1[flagged], flat2[flagged], tie_tol, selection, tol)
    if bool(exact["bad"].any()):
        raise ValueError("payoff range overflows (max - min is infinite); rescale the payoffs")
    for key, value in exact.items():
        stage[key][flagged] = value


def _least_regret_profiles(flat1, flat2, stage: dict, games, dtype, tol) -> _Profiles:
    """For ``method="pure"`` games without a pure equilibrium: the joint action of least
    relative regret, verified (so ``converged=False``)."""
    a1, a2 = flat1.shape[1:]
    payoff1, payoff2 = flat1[games].double(), flat2[games].double()
    rng1, rng2 = stage["rng1"][games], stage["rng2"][games]
    one = torch.ones_like(rng1)
    col_best = payoff1.amax(-2, keepdim=True)  # player 1's best payoff against each column
    row_best = payoff2.amax(-1, keepdim=True)  # player 2's best payoff against each row
    regret = torch.maximum(
        (col_best - payoff1) / torch.where(rng1 > 0, rng1, one)[:, None, None],
        (row_best - payoff2) / torch.where(rng2 > 0, rng2, one)[:, None, None],
    )
    index = regret.reshape(games.numel(), -1).argmin(-1)
    row, col = index // a2, index % a2
    ar = torch.arange(games.numel(), device=games.device)
    least = pure_profiles(
        index,
        torch.ones_like(games, dtype=torch.bool),
        {
            "rng1": rng1,
            "rng2": rng2,
            "regret1": col_best[ar, 0, col] - payoff1[ar, row, col],
            "regret2": row_best[ar, row, 0] - payoff2[ar, row, col],
            "v1": payoff1[ar, row, col],
            "v2": payoff2[ar, row, col],
        },
        (a1, a2),
        dtype,
        tol,
    )
    num_iter = torch.zeros(games.numel(), dtype=torch.long, device=games.device)
    return _Profiles(**{key: least[key] for key in PROFILE_KEYS}, num_iter=num_iter)


def _fused_numba_pass(flat1, flat2, games, label: int, lh_options: dict, dtype, tol) -> _Profiles:
    """Fused CPU path for ``games``: normalise, one Lemke–Howson path from ``label``, verify.

    The kernel verifies exactly the returned pair (rounded to float32 for float32 payoffs).
    """
    every = games.numel() == flat1.shape[0]  # no gather needed
    out = solve_lemke_howson_numba(
        flat1 if every else flat1[games],
        flat2 if every else flat2[games],
        label,
        lh_options["max_pivots"],
        lh_options["pivot_tol"],
        lh_options["ratio_tol"],
        round32=dtype == torch.float32,
    )
    converged = (out["regret1"] <= tol) & (out["regret2"] <= tol)
    converged &= is_distribution(out["pi1"]) & is_distribution(out["pi2"])
    return _Profiles(
        pi1=out["pi1"].to(dtype),
        pi2=out["pi2"].to(dtype),
        values=torch.stack([out["v1"], out["v2"]], -1),
        gap=out["gap"],
        converged=converged,
        num_iter=out["num_iter"],
    )


def _mixed_retries(
    flat1,
    flat2,
    games,
    start: _Profiles | None,
    method: str,
    labels,
    selection: str,
    tol: float,
    retry: bool,
    lh_options: dict,
    dtype,
) -> _Profiles:
    """The mixed solvers on ``games``, best verified pair kept (:class:`_Candidates`).

    ``start``: the fused pass's (failed) profiles of these games, or None when it did not run.
    Support enumeration for ``method="support_enumeration"``; otherwise Lemke–Howson from
    ``labels`` (unless ``start`` already did it), then with ``retry`` all labels for the games
    still failing, then support enumeration when the game is small enough. The returned pair is
    verified in its output dtype.
    """
    payoff1, payoff2 = flat1[games].double(), flat2[games].double()
    normalized1, _ = normalize_payoffs(payoff1, 2)
    normalized2, _ = normalize_payoffs(payoff2, 2)
    a1, a2 = payoff1.shape[1:]
    cands = _Candidates(payoff1, payoff2, normalized1, normalized2, selection, tol)
    local = torch.arange(games.numel(), device=games.device)
    if start is not None:
        cands.offer(local, start.pi1.double()[:, None], start.pi2.double()[:, None])
        cands.iters += start.num_iter
    if method == "support_enumeration":
        enum1, enum2, _, _ = support_enumeration_flat(
            payoff1, payoff2, normalized1, normalized2, selection, tol
        )
        cands.offer(local, enum1[:, None], enum2[:, None])
    else:
        if start is None:
            _run_lemke_howson(cands, local, 0 if labels == "first" else labels, lh_options)
        if retry and labels != "all":
            _run_lemke_howson(cands, cands.failing(), "all", lh_options)
        fits = _support_enumeration_fits(a1, a2, FALLBACK_SUPPORT_ENUMERATION_MAX_ACTIONS)
        unsolved = cands.failing()
        if retry and fits and unsolved.numel():
            enum1, enum2, _, _ = support_enumeration_flat(
                payoff1[unsolved],
                payoff2[unsolved],
                normalized1[unsolved],
                normalized2[unsolved],
                selection,
                tol,
            )
            cands.offer(unsolved, enum1[:, None], enum2[:, None])
    pi1 = cands.pi1.to(dtype)
    pi2 = cands.pi2.to(dtype)
    # Final verification of exactly the pair that is returned (in its output dtype).
    values, gap, converged = bimatrix_gap(payoff1, payoff2, pi1, pi2, tol)
    return _Profiles(pi1, pi2, values, gap, converged, cands.iters)


def _pure_flags(found: torch.Tensor, profiles: _Profiles, mixed_games: torch.Tensor):
    """``bool[G]``: a pure pair returned. Games the mixed solvers saw are recomputed (a mixed
    solver may also return a pure pair)."""
    pure = found.clone()
    if mixed_games.numel():
        pi1, pi2 = profiles.pi1[mixed_games], profiles.pi2[mixed_games]
        pure[mixed_games] = (pi1 == 1).any(-1) & (pi2 == 1).any(-1)
    return pure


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
    tol = check_positive(tol, "tol")
    tie_tol = check_positive(tie_tol, "tie_tol")
    pivot_tol = check_positive(pivot_tol, "pivot_tol")
    ratio_tol = check_positive(ratio_tol, "ratio_tol")
    max_pivots = check_positive_int(max_pivots, "max_pivots")
    *batch, a1, a2 = m1.shape
    _check_labels(labels, a1, a2)
    backend = resolve_backend(backend, m1.device)
    lh_options = dict(
        max_pivots=max_pivots, pivot_tol=pivot_tol, ratio_tol=ratio_tol, backend=backend
    )
    dtype = m1.dtype
    flat1 = m1.detach().reshape(-1, a1, a2)
    flat2 = m2.detach().reshape(-1, a1, a2)
    num_games = flat1.shape[0]

    stage = _pure_stage(flat1, flat2, m1, m2, backend, tie_tol, selection, tol)
    # The pure stage's strategies and verification, overwritten below for the mixed games.
    profiles = _Profiles(
        **{key: stage[key] for key in PROFILE_KEYS},
        num_iter=torch.zeros(num_games, dtype=torch.long, device=m1.device),
    )
    found = stage["found"]
    mixed_games = torch.arange(num_games, device=m1.device)  # games for the mixed solvers
    if method in ("auto", "pure") and num_games:
        if method == "pure" and not bool(found.all()):
            missing = torch.nonzero(~found).squeeze(1)
            least = _least_regret_profiles(flat1, flat2, stage, missing, dtype, tol)
            profiles = profiles.merge(missing, least)
            found = torch.ones_like(found)
        mixed_games = torch.nonzero(~found).squeeze(1)

    remaining = mixed_games  # games without a verified pair yet
    fused = (
        backend == "numba"
        and method in ("auto", "lemke_howson")
        and labels != "all"
        and mixed_games.numel() > 0
    )
    if fused:
        label = 0 if labels == "first" else labels
        part = _fused_numba_pass(flat1, flat2, mixed_games, label, lh_options, dtype, tol)
        profiles = profiles.merge(mixed_games, part)
        remaining = remaining[~profiles.converged[remaining]] if retry else remaining[:0]
    if method != "pure" and remaining.numel():
        start = profiles.take(remaining) if fused else None
        part = _mixed_retries(
            flat1, flat2, remaining, start, method, labels, selection, tol, retry, lh_options, dtype
        )
        profiles = profiles.merge(remaining, part)

    pure = _pure_flags(found, profiles, mixed_games)
    return BimatrixSolution(
        pi1=profiles.pi1.reshape(*batch, a1),
        pi2=profiles.pi2.reshape(*batch, a2),
        values=profiles.values.to(dtype).reshape(*batch, 2),
        nash_gap=profiles.gap.to(dtype).reshape(batch),
        converged=profiles.converged.reshape(batch),
        pure=pure.reshape(batch),
        num_iter=profiles.num_iter.reshape(batch),
        method=method,
        tol=tol,
        tie_tol=tie_tol,
        pivot_tol=pivot_tol,
        max_pivots=max_pivots,
    )
