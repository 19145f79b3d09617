"""solve_bimatrix on classic games with known equilibria, batch shapes and rectangular games."""

from __future__ import annotations

import pytest
import torch

from marl_manip.nash import NASH_TOL, BimatrixSolution, solve_bimatrix
from marl_manip.nash.support_enumeration import support_enumeration_flat

from .games import (
    assert_distribution,
    battle_of_the_sexes,
    matching_pennies,
    prisoners_dilemma,
    regrets,
    rock_paper_scissors,
    stag_hunt_team,
)

MIXED_METHODS = [
    ("auto", "numba"),
    ("auto", "torch"),
    ("lemke_howson", "numba"),
    ("lemke_howson", "torch"),
    ("support_enumeration", "auto"),
]


def _solve(game, **kw) -> BimatrixSolution:
    m1, m2 = game
    return solve_bimatrix(m1[None], m2[None], **kw)


@pytest.mark.parametrize("method,backend", MIXED_METHODS)
def test_matching_pennies_is_uniform(method, backend):
    sol = _solve(matching_pennies(), method=method, backend=backend)
    half = torch.full((1, 2), 0.5, dtype=torch.float64)
    assert torch.allclose(sol.pi1, half, atol=1e-12), f"{method}/{backend} pi1={sol.pi1}"
    assert torch.allclose(sol.pi2, half, atol=1e-12), f"{method}/{backend} pi2={sol.pi2}"
    assert torch.allclose(sol.values, torch.zeros(1, 2, dtype=torch.float64), atol=1e-12)
    assert sol.converged.all() and not sol.pure.any(), f"flags {sol.converged} {sol.pure}"


@pytest.mark.parametrize("method,backend", MIXED_METHODS)
def test_rock_paper_scissors_is_uniform(method, backend):
    sol = _solve(rock_paper_scissors(), method=method, backend=backend)
    third = torch.full((1, 3), 1 / 3, dtype=torch.float64)
    assert torch.allclose(sol.pi1, third, atol=1e-12), f"{method}/{backend} pi1={sol.pi1}"
    assert torch.allclose(sol.pi2, third, atol=1e-12), f"{method}/{backend} pi2={sol.pi2}"
    assert sol.nash_gap.item() <= 1e-12, f"gap {sol.nash_gap}"


@pytest.mark.parametrize("method", ["auto", "pure", "lemke_howson", "support_enumeration"])
def test_prisoners_dilemma_defects(method):
    sol = _solve(prisoners_dilemma(), method=method)
    defect = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    assert torch.equal(sol.pi1, defect) and torch.equal(sol.pi2, defect), (
        f"{method}: {sol.pi1}, {sol.pi2}"
    )
    assert torch.equal(sol.values, torch.tensor([[1.0, 1.0]], dtype=torch.float64))
    assert sol.pure.all() and sol.converged.all()


def test_battle_of_the_sexes_selection_rules():
    game = battle_of_the_sexes()
    p1 = _solve(game, selection="player1")
    p2 = _solve(game, selection="player2")
    first = _solve(game, selection="first")
    assert p1.pi1.argmax().item() == 0 and p1.pi2.argmax().item() == 0, "player1 prefers (0, 0)"
    assert p2.pi1.argmax().item() == 1 and p2.pi2.argmax().item() == 1, "player2 prefers (1, 1)"
    # Welfare ties (3 = 3): the first in row-major order wins.
    assert first.pi1.argmax().item() == 0 and first.pi2.argmax().item() == 0
    assert torch.equal(_solve(game).pi1, first.pi1), "welfare tie must fall back to first"


def test_battle_of_the_sexes_support_enumeration_finds_all_three_equilibria():
    m1, m2 = battle_of_the_sexes()
    n1, n2 = (m1 - m1.min()) / 2, (m2 - m2.min()) / 2
    _, _, found, count = support_enumeration_flat(
        m1[None], m2[None], n1[None], n2[None], "first", 1e-9
    )
    assert found.all() and count.item() == 3, f"expected 3 equilibria, found {count.item()}"
    pi1 = torch.tensor([[2 / 3, 1 / 3]], dtype=torch.float64)
    pi2 = torch.tensor([[1 / 3, 2 / 3]], dtype=torch.float64)
    r1, r2 = regrets(m1[None], m2[None], pi1, pi2)
    assert r1.item() < 1e-12 and r2.item() < 1e-12, "reference mixed equilibrium is wrong"
    # Every Lemke–Howson label reaches a pure equilibrium here: the mixed one is unreachable
    # (documented in lemke_howson.py), only support enumeration finds it.
    for label in range(4):
        sol = solve_bimatrix(m1[None], m2[None], method="lemke_howson", labels=label, retry=False)
        assert sol.pure.all(), f"label {label} reached a mixed equilibrium {sol.pi1}"


@pytest.mark.parametrize("method", ["auto", "pure", "support_enumeration"])
def test_team_game_picks_payoff_dominant_equilibrium(method):
    sol = _solve(stag_hunt_team(), method=method)
    assert sol.pi1.argmax().item() == 0 and sol.pi2.argmax().item() == 0, (
        f"{method} picked {sol.pi1}, {sol.pi2} instead of (stag, stag)"
    )
    assert torch.equal(sol.values, torch.tensor([[4.0, 4.0]], dtype=torch.float64))


def test_random_team_games_pick_the_best_joint_action():
    gen = torch.Generator().manual_seed(0)
    q = torch.randn(64, 7, 9, generator=gen, dtype=torch.float64)
    sol = solve_bimatrix(q, q)
    best = q.reshape(64, -1).argmax(-1)
    picked = sol.pi1.argmax(-1) * 9 + sol.pi2.argmax(-1)
    assert torch.equal(picked, best), "welfare selection must return argmax joint action"
    assert torch.allclose(sol.values[:, 0], q.reshape(64, -1).amax(-1))
    assert sol.pure.all() and sol.converged.all()


def test_values_are_expected_payoffs():
    gen = torch.Generator().manual_seed(1)
    m1 = torch.rand(32, 6, 6, generator=gen, dtype=torch.float64)
    m2 = torch.rand(32, 6, 6, generator=gen, dtype=torch.float64)
    sol = solve_bimatrix(m1, m2)
    v1 = torch.einsum("bi,bij,bj->b", sol.pi1, m1, sol.pi2)
    v2 = torch.einsum("bi,bij,bj->b", sol.pi1, m2, sol.pi2)
    assert torch.allclose(sol.values, torch.stack([v1, v2], -1), atol=1e-12)


def test_nash_gap_is_the_larger_regret():
    gen = torch.Generator().manual_seed(2)
    m1 = torch.rand(32, 5, 5, generator=gen, dtype=torch.float64)
    m2 = torch.rand(32, 5, 5, generator=gen, dtype=torch.float64)
    sol = solve_bimatrix(m1, m2, method="pure")  # many games with positive gaps
    r1, r2 = regrets(m1, m2, sol.pi1, sol.pi2)
    assert torch.allclose(sol.nash_gap, torch.maximum(r1, r2).clamp_min(0), atol=1e-12)
    assert (sol.nash_gap > 0).any(), "test needs games without a pure equilibrium"


def test_any_batch_shape_is_kept():
    gen = torch.Generator().manual_seed(3)
    m1 = torch.rand(2, 3, 4, 5, generator=gen, dtype=torch.float64)
    m2 = torch.rand(2, 3, 4, 5, generator=gen, dtype=torch.float64)
    sol = solve_bimatrix(m1, m2)
    assert sol.pi1.shape == (2, 3, 4) and sol.pi2.shape == (2, 3, 5)
    assert sol.values.shape == (2, 3, 2) and sol.nash_gap.shape == (2, 3)
    assert sol.converged.shape == (2, 3) and sol.pure.shape == (2, 3)
    flat = solve_bimatrix(m1.reshape(6, 4, 5), m2.reshape(6, 4, 5))
    assert torch.equal(sol.pi1.reshape(6, 4), flat.pi1), "batch shape must not change results"


@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize("method", ["auto", "pure", "lemke_howson", "support_enumeration"])
@pytest.mark.parametrize("batch", [(0,), (2, 0)])
def test_empty_batches_give_empty_solutions(backend, method, batch):
    m = torch.zeros(*batch, 3, 4, dtype=torch.float64)
    sol = solve_bimatrix(m, m, method=method, backend=backend, labels="all")
    assert sol.pi1.shape == (*batch, 3) and sol.pi2.shape == (*batch, 4)
    assert sol.values.shape == (*batch, 2) and sol.converged.shape == batch


def test_values_are_their_own_contiguous_tensor():
    m1, m2 = (torch.rand(5, 3, 3, dtype=torch.float64) for _ in range(2))
    sol = solve_bimatrix(m1 + m2, m1 + m2)  # team games: settled by the pure stage
    assert sol.values.is_contiguous() and sol.values.untyped_storage().nbytes() == 5 * 2 * 8


def test_unbatched_game_has_empty_batch_shape():
    m1, m2 = matching_pennies()
    sol = solve_bimatrix(m1, m2)
    assert sol.pi1.shape == (2,) and sol.values.shape == (2,) and sol.nash_gap.shape == ()


@pytest.mark.parametrize("shape", [(3, 5), (5, 2), (1, 4), (7, 1), (2, 9)])
@pytest.mark.parametrize("method", ["auto", "lemke_howson", "support_enumeration"])
def test_rectangular_games_are_solved(shape, method):
    gen = torch.Generator().manual_seed(4)
    m1 = torch.rand(16, *shape, generator=gen, dtype=torch.float64)
    m2 = torch.rand(16, *shape, generator=gen, dtype=torch.float64)
    sol = solve_bimatrix(m1, m2, method=method)
    assert sol.pi1.shape == (16, shape[0]) and sol.pi2.shape == (16, shape[1])
    assert_distribution(sol.pi1, "pi1")
    assert_distribution(sol.pi2, "pi2")
    r1, r2 = regrets(m1, m2, sol.pi1, sol.pi2)
    assert (torch.maximum(r1, r2) <= NASH_TOL).all(), f"{method} {shape}: gaps {r1}, {r2}"
    assert sol.converged.all()


def test_all_labels_with_welfare_beats_first_label():
    # Battle of the sexes under Lemke–Howson: label 0 reaches (0, 0) (welfare 3); all labels also
    # reach it; player2 selection over all labels must find (1, 1).
    m1, m2 = battle_of_the_sexes()
    sol = solve_bimatrix(
        m1[None], m2[None], method="lemke_howson", labels="all", selection="player2"
    )
    assert sol.pi2.argmax().item() == 1 and sol.values[0, 1].item() == 2.0, f"{sol.values}"


def test_result_records_tolerances():
    m1, m2 = matching_pennies()
    sol = solve_bimatrix(m1, m2, tol=1e-4, tie_tol=1e-7, max_pivots=50)
    assert (sol.tol, sol.tie_tol, sol.max_pivots) == (1e-4, 1e-7, 50)
    assert sol.residual is sol.nash_gap and sol.converged_frac() == 1.0
    with pytest.raises(AttributeError):
        sol.tol = 1.0  # frozen
