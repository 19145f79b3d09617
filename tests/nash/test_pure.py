"""Pure equilibria from best-response masks."""

from __future__ import annotations

import itertools

import torch

from marl_manip.nash import pure_equilibria, solve_bimatrix

from .games import battle_of_the_sexes, matching_pennies, prisoners_dilemma


def _brute_force_mask(m1: torch.Tensor, m2: torch.Tensor) -> torch.Tensor:
    a1, a2 = m1.shape
    mask = torch.zeros(a1, a2, dtype=torch.bool)
    for i, j in itertools.product(range(a1), range(a2)):
        mask[i, j] = bool(m1[i, j] >= m1[:, j].max()) and bool(m2[i, j] >= m2[i, :].max())
    return mask


def test_prisoners_dilemma_mask():
    m1, m2 = prisoners_dilemma()
    assert torch.equal(pure_equilibria(m1, m2), torch.tensor([[False, False], [False, True]]))


def test_battle_of_the_sexes_has_two_pure_equilibria():
    m1, m2 = battle_of_the_sexes()
    assert torch.equal(pure_equilibria(m1, m2), torch.tensor([[True, False], [False, True]]))


def test_matching_pennies_has_none():
    m1, m2 = matching_pennies()
    assert not pure_equilibria(m1, m2).any()


def test_mask_matches_brute_force_on_integer_games():
    gen = torch.Generator().manual_seed(0)
    m1 = torch.randint(0, 3, (50, 4, 5), generator=gen).double()
    m2 = torch.randint(0, 3, (50, 4, 5), generator=gen).double()
    mask = pure_equilibria(m1, m2)
    for g in range(50):
        assert torch.equal(mask[g], _brute_force_mask(m1[g], m2[g])), f"game {g}"


def test_constant_game_every_joint_action_is_an_equilibrium():
    m = torch.full((3, 4), 2.5, dtype=torch.float64)
    assert pure_equilibria(m, m).all()


def test_ties_within_tie_tol_count_as_best_responses():
    m1 = torch.tensor([[1.0, 0.0], [1.0 - 1e-12, 0.0]], dtype=torch.float64)
    m2 = torch.zeros(2, 2, dtype=torch.float64)
    assert pure_equilibria(m1, m2, 1e-9)[:, 0].all(), "a 1e-12 gap is a tie at tie_tol=1e-9"
    assert not pure_equilibria(m1, m2, 1e-14)[1, 0], "a 1e-12 gap is not a tie at 1e-14"


def test_pure_method_without_pure_equilibrium_is_flagged():
    m1, m2 = matching_pennies()
    sol = solve_bimatrix(m1, m2, method="pure")
    assert sol.pure and not sol.converged, f"pure={sol.pure} converged={sol.converged}"
    assert sol.nash_gap.item() == 2.0, f"least-regret pure profile has gap 2, got {sol.nash_gap}"


def test_first_selection_is_row_major():
    m = torch.zeros(3, 3, dtype=torch.float64)  # all 9 joint actions are equilibria
    sol = solve_bimatrix(m, m, method="pure", selection="first")
    assert sol.pi1.argmax() == 0 and sol.pi2.argmax() == 0


def test_float32_ties_are_exact_ties():
    m1 = torch.tensor([[1.0, 0.0], [1.0, 0.0]], dtype=torch.float32)
    m2 = torch.tensor([[0.0, 0.0], [0.0, 3.0]], dtype=torch.float32)
    sol = solve_bimatrix(m1, m2, method="pure")
    # Exact float32 ties make (0, 0), (0, 1) and (1, 1) equilibria; welfare picks (1, 1).
    assert torch.equal(pure_equilibria(m1, m2), torch.tensor([[True, True], [False, True]]))
    i, j = sol.pi1.argmax().item(), sol.pi2.argmax().item()
    assert (i, j) == (1, 1) and sol.converged and sol.pi1.dtype == torch.float32
