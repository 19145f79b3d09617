"""Degenerate games: constant payoffs, ties, continua of equilibria."""

from __future__ import annotations

import pytest
import torch

from marl_manip.nash import NASH_TOL, solve_bimatrix

from .games import assert_distribution, assert_equilibrium, regrets

METHODS = ["auto", "pure", "lemke_howson", "support_enumeration"]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("constant", [0.0, -3.0, 1e6])
def test_constant_game(method, constant):
    m = torch.full((4, 3, 5), constant, dtype=torch.float64)
    sol = solve_bimatrix(m, m.clone(), method=method)
    assert_distribution(sol.pi1, "pi1")
    assert_distribution(sol.pi2, "pi2")
    assert sol.converged.all() and (sol.nash_gap == 0).all(), f"{method}: gap {sol.nash_gap}"
    assert torch.allclose(sol.values, torch.full((4, 2), constant, dtype=torch.float64))


@pytest.mark.parametrize("method", ["auto", "lemke_howson", "support_enumeration"])
def test_continuum_of_equilibria(method):
    # Player 1 is indifferent everywhere; player 2 wants to match: every (x, e_best(x)) with any
    # x is an equilibrium, a continuum.
    m1 = torch.ones(2, 2, dtype=torch.float64)
    m2 = torch.eye(2, dtype=torch.float64)
    sol = solve_bimatrix(m1, m2, method=method)
    r1, r2 = regrets(m1, m2, sol.pi1, sol.pi2)
    assert sol.converged and r1 <= NASH_TOL and r2 <= NASH_TOL, f"{sol.pi1}, {sol.pi2}"
    assert_equilibrium(m1, m2, sol.pi1, sol.pi2, NASH_TOL, method)


@pytest.mark.parametrize("method", ["lemke_howson", "support_enumeration"])
def test_duplicate_strategies(method):
    # Player 1's rows 0 and 1 are identical (a classic source of degeneracy).
    m1 = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    m2 = torch.tensor([[0.0, 1.0], [0.0, 1.0], [1.0, 0.0]], dtype=torch.float64)
    sol = solve_bimatrix(m1, m2, method=method)
    assert sol.converged, f"{method}: gap {sol.nash_gap}"
    assert_equilibrium(m1, m2, sol.pi1, sol.pi2, NASH_TOL, method)
    assert torch.allclose(sol.pi2, torch.tensor([0.5, 0.5], dtype=torch.float64), atol=1e-9)


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_payoffs_with_weak_dominance_and_ties(backend):
    gen = torch.Generator().manual_seed(5)
    m1 = torch.randint(-1, 2, (200, 6, 4), generator=gen).double()
    m2 = torch.randint(-1, 2, (200, 6, 4), generator=gen).double()
    sol = solve_bimatrix(m1, m2, method="lemke_howson", backend=backend)
    assert sol.converged.all(), f"{(~sol.converged).sum()} tie-heavy games unverified"
    assert_equilibrium(m1, m2, sol.pi1, sol.pi2, NASH_TOL, backend)
