"""solve_polymatrix and polymatrix_gap: known equilibria, no pure equilibrium, the exact N-player
operator at N = 3, best-response dynamics, bad input, batch shapes."""

from __future__ import annotations

import itertools

import pytest
import torch

from marl_manip.nash import (
    polymatrix_gap,
    polymatrix_to_normal_form,
    solve_normal_form,
    solve_polymatrix,
)

F64 = torch.float64


def _random_games(g: int, n: int, a: int, seed: int, team: bool = False):
    gen = torch.Generator().manual_seed(seed)
    utility = torch.randn(g, n, a, generator=gen, dtype=F64)
    pairwise = torch.randn(g, n, n, a, a, generator=gen, dtype=F64)
    if team:  # one shared edge table per unordered pair: an exact potential game
        pairwise = (pairwise + pairwise.transpose(1, 2).transpose(-1, -2)) / 2
    return utility, pairwise


def _full_regret(full: torch.Tensor, strategies: torch.Tensor) -> torch.Tensor:
    """Reference max regret ``[G]`` of ``strategies [G, 3, A]`` in games ``[G, 3, A, A, A]``."""
    s0, s1, s2 = strategies[:, 0], strategies[:, 1], strategies[:, 2]
    u0 = torch.einsum("gabc,gb,gc->ga", full[:, 0], s1, s2)
    u1 = torch.einsum("gabc,ga,gc->gb", full[:, 1], s0, s2)
    u2 = torch.einsum("gabc,ga,gb->gc", full[:, 2], s0, s1)
    regs = [u.amax(-1) - (u * s).sum(-1) for u, s in ((u0, s0), (u1, s1), (u2, s2))]
    return torch.stack(regs, -1).amax(-1)


def _cyclic_matching_pennies(scale: float = 1.0):
    """Jordan's 3-player game: 0 matches 1, 1 matches 2, 2 mismatches 0. No pure equilibrium."""
    utility = torch.zeros(1, 3, 2, dtype=F64)
    pairwise = torch.zeros(1, 3, 3, 2, 2, dtype=F64)
    match = torch.tensor([[1.0, -1.0], [-1.0, 1.0]], dtype=F64)
    pairwise[0, 0, 1] = match
    pairwise[0, 1, 2] = scale * match
    pairwise[0, 2, 0] = -match
    return utility, pairwise


def test_to_normal_form_matches_the_definition_entry_by_entry():
    utility, pairwise = _random_games(2, 3, 3, seed=0)
    full = polymatrix_to_normal_form(utility, pairwise)
    assert full.shape == (2, 3, 3, 3, 3)
    for g, k, joint in itertools.product(range(2), range(3), itertools.product(range(3), repeat=3)):
        want = utility[g, k, joint[k]] + sum(
            pairwise[g, k, j, joint[k], joint[j]] for j in range(3) if j != k
        )
        assert torch.isclose(full[(g, k, *joint)], want), f"game {g}, player {k}, joint {joint}"


def test_coordination_game_picks_the_welfare_best_pure_equilibrium():
    # Every pair gains 1 when both play the same action, 3 when both play action 2.
    n, a = 4, 3
    utility = torch.zeros(1, n, a, dtype=F64)
    edge = torch.diag(torch.tensor([1.0, 1.0, 3.0], dtype=F64))
    pairwise = edge.expand(1, n, n, a, a).clone()
    for method_kwargs in ({}, {"enumerate_max": 1}):  # exact enumeration and best responses
        sol = solve_polymatrix(utility, pairwise, **method_kwargs)
        assert sol.strategies.argmax(-1).tolist() == [[2, 2, 2, 2]], method_kwargs
        assert torch.allclose(sol.values, torch.full((1, n), 9.0, dtype=F64)), method_kwargs
        assert sol.pure.all() and sol.converged.all() and float(sol.nash_gap) == 0.0


def test_dominant_actions_give_the_unique_pure_equilibrium_even_against_welfare():
    # Prisoner's dilemma on every edge: defecting (1) dominates, cooperating (0) pays more.
    n = 3
    pd = torch.tensor([[3.0, 0.0], [5.0, 1.0]], dtype=F64)
    pairwise = pd.expand(1, n, n, 2, 2).clone()
    sol = solve_polymatrix(torch.zeros(1, n, 2, dtype=F64), pairwise)
    assert sol.strategies.argmax(-1).tolist() == [[1, 1, 1]]
    assert torch.allclose(sol.values, torch.full((1, n), 2.0, dtype=F64))
    assert sol.exhaustive and sol.pure.all() and sol.converged.all()


def test_cyclic_matching_pennies_has_no_pure_equilibrium_and_a_verified_mixed_one():
    utility, pairwise = _cyclic_matching_pennies()
    for kwargs in ({}, {"enumerate_max": 1}):  # exact enumeration, then best-response dynamics
        sol = solve_polymatrix(utility, pairwise, **kwargs)
        assert sol.exhaustive == (not kwargs), kwargs
        assert not sol.pure.any(), "Jordan's game has no pure equilibrium"
        assert sol.converged.all() and float(sol.nash_gap) <= 1e-12, kwargs
        assert torch.allclose(sol.strategies, torch.full((1, 3, 2), 0.5, dtype=F64)), kwargs
    # The exact N-player solver agrees that no pure equilibrium exists.
    assert not solve_normal_form(
        polymatrix_to_normal_form(utility, pairwise), n_players=3
    ).pure.any()


def test_unconverged_mixed_profile_reports_its_true_gap():
    # Unequal stakes move the mixed equilibrium off the uniform start; fictitious play cycles in
    # Jordan-type games, so the result may be an epsilon-equilibrium: its gap must be honest.
    utility, pairwise = _cyclic_matching_pennies(scale=3.0)
    utility[0, 1] = torch.tensor([0.5, 0.0], dtype=F64)
    sol = solve_polymatrix(utility, pairwise, max_iter=300)
    full = polymatrix_to_normal_form(utility, pairwise)
    ref = _full_regret(full, sol.strategies)
    assert torch.allclose(sol.nash_gap, ref, atol=1e-12), (sol.nash_gap, ref)
    assert not sol.pure.any() and 0 < int(sol.num_iter) <= 300
    assert bool(sol.converged) == bool(ref <= 1e-6 * 1.0), "converged must follow the gap"
    uniform = torch.full_like(sol.strategies, 0.5)
    assert float(sol.nash_gap) <= float(_full_regret(full, uniform)) + 1e-12


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_agrees_with_the_exact_n_player_solver_at_three_players(backend):
    utility, pairwise = _random_games(64, 3, 4, seed=1)
    full = polymatrix_to_normal_form(utility, pairwise)
    exact = solve_normal_form(full, n_players=3)
    sol = solve_polymatrix(utility, pairwise, backend=backend)
    assert sol.exhaustive
    assert torch.equal(sol.pure, exact.pure), "pure equilibria exist in the same games"
    assert sol.pure.any() and not sol.pure.all(), "the sample should hold both kinds of game"
    p = sol.pure
    assert torch.equal(sol.strategies[p], exact.strategies[p]), "same welfare-best equilibrium"
    assert torch.allclose(sol.values[p], exact.values[p])
    assert torch.allclose(sol.nash_gap, _full_regret(full, sol.strategies), atol=1e-12)
    assert torch.equal(sol.converged, _full_regret(full, sol.strategies) <= 1e-6 * _ranges(full))


def _ranges(full: torch.Tensor) -> torch.Tensor:
    """Smallest per-player payoff range ``[G]`` of full games (a conservative threshold)."""
    flat = full.flatten(2)
    return (flat.amax(-1) - flat.amin(-1)).amin(-1)


def test_best_response_dynamics_only_returns_true_equilibria():
    utility, pairwise = _random_games(64, 3, 4, seed=2)
    full = polymatrix_to_normal_form(utility, pairwise)
    exact = solve_polymatrix(utility, pairwise, backend="torch")
    dyn = solve_polymatrix(utility, pairwise, enumerate_max=1, max_iter=50, backend="torch")
    assert not dyn.exhaustive
    assert not (dyn.pure & ~exact.pure).any(), "a pure profile where none exists"
    regret = _full_regret(full, dyn.strategies)
    assert (regret[dyn.pure] <= 1e-9).all()
    assert dyn.pure.sum() >= 0.8 * exact.pure.sum(), "the starts should reach most pure equilibria"


def test_best_response_dynamics_solve_six_player_potential_games():
    utility, pairwise = _random_games(32, 6, 15, seed=3, team=True)
    sol = solve_polymatrix(utility, pairwise)
    assert not sol.exhaustive
    assert sol.pure.all() and sol.converged.all(), "best responses converge in potential games"
    values, gap, converged = polymatrix_gap(utility, pairwise, sol.strategies, 1e-6)
    assert torch.equal(gap, sol.nash_gap) and converged.all()
    assert torch.allclose(values, sol.values)


def test_batched_solve_matches_one_game_at_a_time():
    utility, pairwise = _random_games(12, 3, 3, seed=4)
    batched = solve_polymatrix(utility.reshape(3, 4, 3, 3), pairwise.reshape(3, 4, 3, 3, 3, 3))
    assert batched.strategies.shape == (3, 4, 3, 3) and batched.values.shape == (3, 4, 3)
    assert batched.nash_gap.shape == batched.converged.shape == batched.num_iter.shape == (3, 4)
    for g in range(12):
        one = solve_polymatrix(utility[g], pairwise[g])  # no batch dims
        assert one.nash_gap.shape == () and one.strategies.shape == (3, 3)
        assert torch.equal(one.strategies, batched.strategies.reshape(12, 3, 3)[g]), f"game {g}"


def test_empty_batch_and_float32_keep_shapes_and_dtype():
    empty = solve_polymatrix(torch.zeros(0, 3, 2), torch.zeros(0, 3, 3, 2, 2))
    assert empty.strategies.shape == (0, 3, 2) and empty.converged_frac() == 1.0
    utility, pairwise = _random_games(5, 3, 3, seed=5)
    sol = solve_polymatrix(utility.float(), pairwise.float())
    assert sol.strategies.dtype == sol.values.dtype == torch.float32


def test_diagonal_blocks_are_ignored():
    utility, pairwise = _random_games(8, 3, 3, seed=6)
    noisy = pairwise.clone()
    for k in range(3):
        noisy[:, k, k] = 100.0 * torch.randn(8, 3, 3, dtype=F64)
    a, b = solve_polymatrix(utility, pairwise), solve_polymatrix(utility, noisy)
    assert torch.equal(a.strategies, b.strategies) and torch.equal(a.values, b.values)


@pytest.mark.parametrize(
    ("utility", "pairwise", "error", "match"),
    [
        (torch.zeros(2, 3, 2), torch.zeros(2, 3, 3, 2, 3), ValueError, "pairwise must have shape"),
        (torch.zeros(2, 3, 2), torch.zeros(2, 2, 2, 2, 2), ValueError, "pairwise must have shape"),
        (torch.zeros(2, 3, 2), torch.zeros(3, 3, 3, 2, 2), ValueError, "pairwise must have shape"),
        (torch.zeros(2, 1, 2), torch.zeros(2, 1, 1, 2, 2), ValueError, "N >= 2"),
        (torch.zeros(3), torch.zeros(3, 3, 3), ValueError, "utility must have shape"),
        (torch.zeros(1, 3, 2, dtype=torch.long), torch.zeros(1, 3, 3, 2, 2), TypeError, "dtype"),
        (torch.zeros(1, 3, 2), torch.zeros(1, 3, 3, 2, 2, dtype=F64), TypeError, "same dtype"),
        ([[0.0, 1.0]], torch.zeros(1, 3, 3, 2, 2), TypeError, "torch.Tensor"),
    ],
)
def test_bad_shapes_and_types_are_refused(utility, pairwise, error, match):
    with pytest.raises(error, match=match):
        solve_polymatrix(utility, pairwise)


def test_nan_payoffs_name_the_first_bad_game():
    utility, pairwise = _random_games(6, 3, 2, seed=7)
    pairwise[4, 0, 2, 1, 0] = float("nan")
    with pytest.raises(ValueError, match=r"pairwise contains NaN.*\(4,\)"):
        solve_polymatrix(utility, pairwise)
    utility[1, 2, 0] = float("inf")
    with pytest.raises(ValueError, match=r"utility contains NaN.*\(1,\)"):
        solve_polymatrix(utility, pairwise)


def test_bad_options_are_refused():
    utility, pairwise = _random_games(1, 3, 2, seed=8)
    with pytest.raises(ValueError, match="selection"):
        solve_polymatrix(utility, pairwise, selection="player4")
    with pytest.raises(ValueError, match="tol"):
        solve_polymatrix(utility, pairwise, tol=0.0)
    with pytest.raises(ValueError, match="random_starts"):
        solve_polymatrix(utility, pairwise, random_starts=-1)


def test_gap_refuses_profiles_that_are_not_distributions():
    utility, pairwise = _random_games(3, 3, 2, seed=9)
    good = torch.full((3, 3, 2), 0.5, dtype=F64)
    polymatrix_gap(utility, pairwise, good, 1e-6)
    bad = good.clone()
    bad[2, 1] = torch.tensor([0.7, 0.2], dtype=F64)
    with pytest.raises(ValueError, match=r"game \(2,\)"):
        polymatrix_gap(utility, pairwise, bad, 1e-6)
    negative = good.clone()
    negative[0, 0] = torch.tensor([1.5, -0.5], dtype=F64)
    with pytest.raises(ValueError, match=r"game \(0,\)"):
        polymatrix_gap(utility, pairwise, negative, 1e-6)
    with pytest.raises(ValueError, match="strategies must have shape"):
        polymatrix_gap(utility, pairwise, good[:, :2], 1e-6)


def test_float32_search_finds_the_float64_equilibria():
    for n, a, team in ((3, 4, False), (6, 15, True)):  # enumeration, then best responses
        utility, pairwise = _random_games(32, n, a, seed=10, team=team)
        wide = solve_polymatrix(utility, pairwise, max_iter=100)
        narrow = solve_polymatrix(utility.float(), pairwise.float(), max_iter=100)
        p = wide.pure & narrow.pure
        assert p.float().mean() > 0.5 and torch.equal(wide.pure, narrow.pure), (n, a)
        assert torch.equal(wide.strategies[p].float(), narrow.strategies[p]), (n, a)
        assert torch.allclose(wide.values.float(), narrow.values, atol=1e-4), (n, a)
