"""``solve_normal_form``: equilibria of batches of N-player normal-form games.

Pure equilibria are enumerated exactly (every joint action is checked against every player's best
response, with ``TIE_TOL``) and picked with the same selection rules as ``solve_bimatrix``. Games
without a pure equilibrium fall back to batched fictitious play (simultaneous best responses to the
empirical mixtures, ``FICTITIOUS_PLAY_ITERS = 2000`` iterations at most); the iterate of smallest
Nash gap is returned as an ε-equilibrium with ``nash_gap = ε`` reported and ``converged`` telling
whether ``ε <= tol * range``. Fictitious play need not converge in games with three or more players
(Shapley-type cycles), so check ``converged``. Two-player games are delegated to
:func:`~marl_manip.nash.solve_bimatrix`.
"""

from __future__ import annotations

import math

import torch

from ._validation import (
    check_choice,
    check_finite,
    check_positive,
    check_positive_int,
    check_tensor,
)
from .bimatrix import solve_bimatrix
from .result import NormalFormSolution
from .selection import select_candidates, selection_score, selections_for
from .tolerances import FICTITIOUS_PLAY_ITERS, NASH_TOL, TIE_TOL
from .verify import normalize_payoffs, payoff_vector, profile_gap


def _infer_players(shape: torch.Size, n_players: int | None) -> int:
    if n_players is not None:
        n_players = check_positive_int(n_players, "n_players")
        if n_players < 2 or len(shape) < n_players + 1 or shape[-(n_players + 1)] != n_players:
            raise ValueError(
                f"payoffs must have shape [*B, N, A1, ..., AN] with N = n_players = {n_players}; "
                f"got shape {tuple(shape)}"
            )
        return n_players
    options = [n for n in range(2, len(shape)) if shape[-(n + 1)] == n]
    if len(options) != 1:
        raise ValueError(
            f"cannot tell the number of players N from payoffs of shape {tuple(shape)} "
            f"(expected [*B, N, A1, ..., AN]; candidates {options}); pass n_players"
        )
    return options[0]


def solve_normal_form(
    payoffs: torch.Tensor,
    *,
    n_players: int | None = None,
    selection: str = "welfare",
    tol: float = NASH_TOL,
    tie_tol: float = TIE_TOL,
    max_iter: int = FICTITIOUS_PLAY_ITERS,
) -> NormalFormSolution:
    """Equilibria of a batch of N-player games.

    Args:
        payoffs: ``[*B, N, A1, ..., AN]``; ``payoffs[..., i, a1, ..., aN]`` is player ``i``'s
            payoff for the joint action. float32 or float64, any device.
        n_players: ``N``; inferred from the shape when unambiguous.
        selection: ``"welfare"``, ``"first"`` (row-major joint-action order) or ``"player{k}"``
            (``k`` in ``1..N``); applies to pure equilibria.
        tol: relative Nash-gap tolerance, ``NASH_TOL = 1e-6`` (per player, relative to that
            player's payoff range).
        tie_tol: relative tie tolerance of the best-response masks, ``TIE_TOL = 1e-9``.
        max_iter: fictitious-play iterations for games without a pure equilibrium,
            ``FICTITIOUS_PLAY_ITERS = 2000``.

    Returns:
        :class:`NormalFormSolution` with ``strategies [*B, N, max A_i]`` (zero-padded),
        ``values [*B, N]``, ``nash_gap [*B]``, ``converged``, ``pure``, ``num_iter``.

    Example:
        >>> import torch
        >>> from marl_manip.nash import solve_normal_form
        >>> team = torch.zeros(2, 2, 2)
        >>> team[1, 1, 1] = 1.0  # all three play action 1: payoff 1 for everyone
        >>> payoffs = team.expand(3, 2, 2, 2).unsqueeze(0)  # [B=1, N=3, 2, 2, 2]
        >>> sol = solve_normal_form(payoffs, n_players=3)
        >>> sol.strategies
        tensor([[[0., 1.],
                 [0., 1.],
                 [0., 1.]]])
        >>> sol.values, sol.converged
        (tensor([[1., 1., 1.]]), tensor([True]))
    """
    payoffs = check_tensor(payoffs, "payoffs")
    n = _infer_players(payoffs.shape, n_players)
    check_choice(selection, "selection", selections_for(n))
    tol = check_positive(tol, "tol")
    tie_tol = check_positive(tie_tol, "tie_tol")
    max_iter = check_positive_int(max_iter, "max_iter")
    check_finite(payoffs, "payoffs", n + 1)
    batch = payoffs.shape[: payoffs.dim() - n - 1]
    actions = tuple(payoffs.shape[payoffs.dim() - n :])
    if n == 2:
        return _solve_two_player(payoffs, batch, actions, selection, tol, tie_tol)

    games = payoffs.detach().reshape(-1, n, *actions).double()  # [G, N, A1, ..., AN]
    # Each player's payoffs mapped to [0, 1]: tolerances are relative to its payoff range.
    normalised = torch.stack([normalize_payoffs(games[:, i], n)[0] for i in range(n)], 1)
    strategies, found = _pure_equilibria(games, normalised, selection, tie_tol)
    iterations = torch.zeros(games.shape[0], dtype=torch.long, device=games.device)
    unsolved = torch.nonzero(~found).squeeze(1)
    if unsolved.numel():
        mixtures, best_iteration = _fictitious_play(normalised[unsolved], tol, max_iter)
        for i in range(n):
            strategies[i][unsolved] = mixtures[i]
        iterations[unsolved] = best_iteration
    return _verified_solution(games, strategies, iterations, batch, payoffs.dtype, tol, tie_tol)


def _solve_two_player(payoffs, batch, actions, selection, tol, tie_tol) -> NormalFormSolution:
    """Two-player games ``[*B, 2, A1, A2]`` through :func:`solve_bimatrix`, as a
    :class:`NormalFormSolution` (strategies zero-padded to ``max(A1, A2)``)."""
    solution = solve_bimatrix(
        payoffs[..., 0, :, :],
        payoffs[..., 1, :, :],
        selection=selection,
        tol=tol,
        tie_tol=tie_tol,
    )
    strategies = payoffs.new_zeros(*batch, 2, max(actions))
    strategies[..., 0, : actions[0]] = solution.pi1
    strategies[..., 1, : actions[1]] = solution.pi2
    return NormalFormSolution(
        strategies,
        solution.values,
        solution.nash_gap,
        solution.converged,
        solution.pure,
        solution.num_iter,
        actions,
        tol,
        tie_tol,
    )


def _pure_equilibria(
    games: torch.Tensor, normalised: torch.Tensor, selection: str, tie_tol: float
) -> tuple[list[torch.Tensor], torch.Tensor]:
    """The selected pure equilibrium of each game ``[G, N, A1, ..., AN]``.

    A joint action is an equilibrium when no player's regret (its best response's normalised
    payoff minus its own) exceeds ``tie_tol``. Returns the one-hot strategies (``N`` tensors
    ``[G, A_i]``, float64; the first joint action where a game has no pure equilibrium) and
    ``found bool[G]``.
    """
    g, n = games.shape[:2]
    actions = tuple(games.shape[2:])
    regret = torch.stack(
        [normalised[:, i].amax(dim=1 + i, keepdim=True) - normalised[:, i] for i in range(n)], 1
    ).amax(1)  # [G, A1, ..., AN]: the largest regret of each joint action
    joint = math.prod(actions)  # explicit size: the batch may be empty
    is_equilibrium = regret.reshape(g, joint) <= tie_tol
    scores = selection_score(games.reshape(g, n, joint).transpose(1, 2), selection)
    index, found = select_candidates(scores, is_equilibrium)
    coords = torch.unravel_index(index, actions)
    one_hot = [torch.nn.functional.one_hot(coords[i], actions[i]).double() for i in range(n)]
    return one_hot, found


def _fictitious_play(
    normalised: torch.Tensor, tol: float, max_iter: int
) -> tuple[list[torch.Tensor], torch.Tensor]:
    """Batched fictitious play on games ``normalised [K, N, A1, ..., AN]`` (payoffs in ``[0, 1]``).

    Starts from the uniform mixtures; each iteration ``t`` moves every player's empirical mixture
    towards its best response to the others' by ``1 / (t + 1)``. Stops after ``max_iter``
    iterations or once every game's best iterate has a gap ``<= tol``. Returns each game's
    iterate of smallest Nash gap (``N`` tensors ``[K, A_i]``) and the iteration it was reached
    at, ``int64[K]``.
    """
    k, n = normalised.shape[:2]
    actions = tuple(normalised.shape[2:])
    mixtures = [normalised.new_full((k, a), 1.0 / a) for a in actions]
    best_mixtures = [m.clone() for m in mixtures]
    best_gap = normalised.new_full((k,), float("inf"))
    best_iteration = torch.zeros(k, dtype=torch.long, device=normalised.device)
    for t in range(1, max_iter + 1):
        # [K, A_i]: player i's payoff of each of its actions against the others' mixtures
        payoff_vectors = [payoff_vector(normalised[:, i], mixtures, i) for i in range(n)]
        gap = torch.stack(
            [v.amax(-1) - (v * m).sum(-1) for v, m in zip(payoff_vectors, mixtures, strict=True)],
            -1,
        ).amax(-1)  # [K]: the largest regret over the players
        better = gap < best_gap
        best_mixtures = [
            torch.where(better[:, None], m, b) for m, b in zip(mixtures, best_mixtures, strict=True)
        ]
        best_gap = torch.where(better, gap, best_gap)
        best_iteration = torch.where(better, torch.full_like(best_iteration, t), best_iteration)
        if bool((best_gap <= tol).all()):
            break
        mixtures = [
            m + (torch.nn.functional.one_hot(v.argmax(-1), a).double() - m) / (t + 1)
            for m, v, a in zip(mixtures, payoff_vectors, actions, strict=True)
        ]
    return best_mixtures, best_iteration


def _verified_solution(
    games, strategies, iterations, batch, out_dtype, tol, tie_tol
) -> NormalFormSolution:
    """The :class:`NormalFormSolution` of ``strategies`` (``N`` tensors ``[G, A_i]``) in
    ``games [G, N, A1, ..., AN]``, verified again: distributions, and regrets within ``tol``;
    reshaped to the batch ``batch`` and cast to ``out_dtype``."""
    n = games.shape[1]
    actions = tuple(games.shape[2:])
    a_max = max(actions)
    values, gap, converged = profile_gap(games, strategies, tol)
    padded = games.new_zeros(games.shape[0], n, a_max)
    for i in range(n):
        padded[:, i, : actions[i]] = strategies[i]
    pure = torch.stack([(s == 1).any(-1) for s in strategies], -1).all(-1)
    return NormalFormSolution(
        strategies=padded.to(out_dtype).reshape(*batch, n, a_max),
        values=values.to(out_dtype).reshape(*batch, n),
        nash_gap=gap.to(out_dtype).reshape(batch),
        converged=converged.reshape(batch),
        pure=pure.reshape(batch),
        num_iter=iterations.reshape(batch),
        num_actions=actions,
        tol=tol,
        tie_tol=tie_tol,
    )
