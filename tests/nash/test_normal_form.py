"""solve_normal_form: N-player pure equilibria and the fictitious-play fallback."""

from __future__ import annotations

import itertools

import pytest
import torch

from marl_manip.nash import solve_bimatrix, solve_normal_form

from .games import matching_pennies


def _three_player_regrets(payoffs: torch.Tensor, strategies: torch.Tensor) -> torch.Tensor:
    """Reference per-game max regret for [G, 3, A, A, A] games (independent einsums)."""
    s0, s1, s2 = strategies[:, 0], strategies[:, 1], strategies[:, 2]
    u0 = torch.einsum("gabc,gb,gc->ga", payoffs[:, 0], s1, s2)
    u1 = torch.einsum("gabc,ga,gc->gb", payoffs[:, 1], s0, s2)
    u2 = torch.einsum("gabc,ga,gb->gc", payoffs[:, 2], s0, s1)
    regs = [u.amax(-1) - (u * s).sum(-1) for u, s in ((u0, s0), (u1, s1), (u2, s2))]
    return torch.stack(regs, -1).amax(-1)


def test_three_player_team_game_picks_best_joint_action():
    gen = torch.Generator().manual_seed(0)
    team = torch.randn(16, 3, 4, 5, generator=gen, dtype=torch.float64)
    payoffs = team.unsqueeze(1).expand(16, 3, 3, 4, 5)  # [G, N=3, 3, 4, 5]
    sol = solve_normal_form(payoffs, n_players=3)
    best = team.reshape(16, -1).argmax(-1)
    coords = torch.stack(torch.unravel_index(best, (3, 4, 5)), -1)
    picked = torch.stack([sol.strategies[:, i, :a].argmax(-1) for i, a in enumerate((3, 4, 5))], -1)
    assert torch.equal(picked, coords), "welfare selection must pick the best joint action"
    assert sol.strategies.shape == (16, 3, 5) and sol.pure.all() and sol.converged.all()
    assert torch.allclose(sol.values, team.reshape(16, -1).amax(-1, keepdim=True).expand(16, 3))


def test_pure_equilibria_match_brute_force():
    gen = torch.Generator().manual_seed(1)
    payoffs = torch.randint(0, 3, (40, 3, 2, 3, 2), generator=gen).double()
    sol = solve_normal_form(payoffs, n_players=3, selection="first")
    for g in range(40):
        eqs = []
        for a in itertools.product(range(2), range(3), range(2)):
            ok = all(
                payoffs[g, i][a]
                >= payoffs[g, i]
                .select(i, 0)
                .new_tensor(
                    [payoffs[g, i][a[:i] + (k,) + a[i + 1 :]] for k in range(payoffs.shape[2 + i])]
                )
                .max()
                for i in range(3)
            )
            if ok:
                eqs.append(a)
        if eqs:
            got = tuple(sol.strategies[g, i].argmax().item() for i in range(3))
            assert got == eqs[0] and sol.pure[g], f"game {g}: {got} vs first pure {eqs[0]}"
        else:
            assert not sol.pure[g], f"game {g} has no pure equilibrium but pure=True"


def test_fallback_reports_its_gap():
    # Three-player game without pure equilibria: players 0 and 1 play asymmetric matching
    # pennies, player 2 matches player 0 with a bonus for action 0. The uniform start is no
    # equilibrium, so fictitious play has to work.
    p = torch.zeros(3, 2, 2, 2, dtype=torch.float64)
    for a, b, c in itertools.product(range(2), repeat=3):
        p[0, a, b, c] = (2.0 if a == 0 else 1.0) * float(a == b)
        p[1, a, b, c] = float(a != b)
        p[2, a, b, c] = float(c == a) + 0.5 * float(c == 0)
    sol = solve_normal_form(p[None], n_players=3, max_iter=4000)
    strat = sol.strategies
    assert (strat >= 0).all() and torch.allclose(
        strat.sum(-1), torch.ones(1, 3, dtype=torch.float64)
    )
    ref = _three_player_regrets(p[None], strat)
    assert torch.allclose(sol.nash_gap, ref, atol=1e-12), f"reported {sol.nash_gap} vs {ref}"
    assert not sol.pure.any() and sol.nash_gap.item() < 0.05, f"gap {sol.nash_gap.item()}"
    assert bool(sol.converged) == bool(sol.nash_gap.item() <= 1e-6), "converged must match gap"
    assert sol.num_iter.item() > 0


def test_two_players_delegate_to_solve_bimatrix():
    m1, m2 = matching_pennies()
    sol = solve_normal_form(torch.stack([m1, m2])[None], n_players=2)
    ref = solve_bimatrix(m1[None], m2[None])
    assert torch.allclose(sol.strategies[:, 0], ref.pi1) and torch.allclose(
        sol.strategies[:, 1], ref.pi2
    )
    assert torch.equal(sol.converged, ref.converged)


def test_ambiguous_player_count_asks_for_n_players():
    with pytest.raises(ValueError, match="n_players"):
        solve_normal_form(torch.zeros(1, 3, 2, 2, 2))


def test_wrong_player_count_quotes_shape():
    with pytest.raises(ValueError, match=r"\(4, 3, 2, 2\)"):
        solve_normal_form(torch.zeros(4, 3, 2, 2), n_players=3)


def test_nan_payoff_names_batch_index():
    p = torch.zeros(2, 5, 3, 2, 2, 2)
    p[1, 3, 0, 1, 1, 0] = float("nan")
    with pytest.raises(ValueError, match=r"\(1, 3\)"):
        solve_normal_form(p, n_players=3)
