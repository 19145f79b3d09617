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
    a_max = max(actions)
    out_dtype = payoffs.dtype

    if n == 2:
        sol = solve_bimatrix(
            payoffs[..., 0, :, :],
            payoffs[..., 1, :, :],
            selection=selection,
            tol=tol,
            tie_tol=tie_tol,
        )
        strategies = payoffs.new_zeros(*batch, 2, a_max)
        strategies[..., 0, : actions[0]] = sol.pi1
        strategies[..., 1, : actions[1]] = sol.pi2
        return NormalFormSolution(
            strategies,
            sol.values,
            sol.nash_gap,
            sol.converged,
            sol.pure,
            sol.num_iter,
            actions,
            tol,
            tie_tol,
        )

    raw = payoffs.detach().reshape(-1, n, *actions).double()
    g = raw.shape[0]
    norm = torch.stack([normalize_payoffs(raw[:, i], n)[0] for i in range(n)], 1)

    # Pure equilibria: regret of every joint action for every player.
    regret = torch.stack(
        [norm[:, i].amax(dim=1 + i, keepdim=True) - norm[:, i] for i in range(n)], 1
    ).amax(1)  # [G, A1, ..., AN]
    joint = math.prod(actions)  # explicit size: the batch may be empty
    valid = regret.reshape(g, joint) <= tie_tol
    scores = selection_score(raw.reshape(g, n, joint).transpose(1, 2), selection)
    index, found = select_candidates(scores, valid)
    coords = torch.unravel_index(index, actions)
    sigmas = [torch.nn.functional.one_hot(coords[i], actions[i]).double() for i in range(n)]
    iters = torch.zeros(g, dtype=torch.long, device=raw.device)

    todo = torch.nonzero(~found).squeeze(1)
    if todo.numel():
        u = norm[todo]
        k = todo.numel()
        cur = [raw.new_full((k, a), 1.0 / a) for a in actions]
        best = [c.clone() for c in cur]
        best_gap = raw.new_full((k,), float("inf"))
        spent = torch.zeros(k, dtype=torch.long, device=raw.device)
        for t in range(1, max_iter + 1):
            vec = [payoff_vector(u[:, i], cur, i) for i in range(n)]
            gap = torch.stack(
                [v.amax(-1) - (v * s).sum(-1) for v, s in zip(vec, cur, strict=True)], -1
            ).amax(-1)
            better = gap < best_gap
            best = [torch.where(better[:, None], c, b) for c, b in zip(cur, best, strict=True)]
            best_gap = torch.where(better, gap, best_gap)
            spent = torch.where(better, torch.full_like(spent, t), spent)
            if bool((best_gap <= tol).all()):
                break
            # Fictitious play: move each empirical mixture towards its best response.
            cur = [
                c + (torch.nn.functional.one_hot(v.argmax(-1), a).double() - c) / (t + 1)
                for c, v, a in zip(cur, vec, actions, strict=True)
            ]
        for i in range(n):
            sigmas[i][todo] = best[i]
        iters[todo] = spent

    # Final verification of the returned profile: distributions, and regrets within tol.
    values, gap, converged = profile_gap(raw, sigmas, tol)
    strategies = raw.new_zeros(g, n, a_max)
    for i in range(n):
        strategies[:, i, : actions[i]] = sigmas[i]
    pure = torch.stack([(s == 1).any(-1) for s in sigmas], -1).all(-1)
    return NormalFormSolution(
        strategies=strategies.to(out_dtype).reshape(*batch, n, a_max),
        values=values.to(out_dtype).reshape(*batch, n),
        nash_gap=gap.to(out_dtype).reshape(batch),
        converged=converged.reshape(batch),
        pure=pure.reshape(batch),
        num_iter=iters.reshape(batch),
        num_actions=actions,
        tol=tol,
        tie_tol=tie_tol,
    )
