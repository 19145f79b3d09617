"""Classic games with known equilibria, shared by the Nash tests."""

from __future__ import annotations

import torch

F64 = torch.float64


def matching_pennies() -> tuple[torch.Tensor, torch.Tensor]:
    m1 = torch.tensor([[1.0, -1.0], [-1.0, 1.0]], dtype=F64)
    return m1, -m1


def rock_paper_scissors() -> tuple[torch.Tensor, torch.Tensor]:
    m1 = torch.tensor([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]], dtype=F64)
    return m1, -m1


def prisoners_dilemma() -> tuple[torch.Tensor, torch.Tensor]:
    # Actions: 0 = cooperate, 1 = defect. Unique equilibrium (defect, defect).
    m1 = torch.tensor([[3.0, 0.0], [5.0, 1.0]], dtype=F64)
    return m1, m1.T.clone()


def battle_of_the_sexes() -> tuple[torch.Tensor, torch.Tensor]:
    # Pure equilibria (0, 0) and (1, 1); mixed ((2/3, 1/3), (1/3, 2/3)).
    m1 = torch.tensor([[2.0, 0.0], [0.0, 1.0]], dtype=F64)
    m2 = torch.tensor([[1.0, 0.0], [0.0, 2.0]], dtype=F64)
    return m1, m2


def stag_hunt_team() -> tuple[torch.Tensor, torch.Tensor]:
    # Team game: (stag, stag) = (0, 0) pays 4 each (payoff dominant), (hare, hare) 3 each.
    m = torch.tensor([[4.0, 0.0], [3.0, 3.0]], dtype=F64)
    return m, m.clone()


def von_stengel_degenerate() -> tuple[torch.Tensor, torch.Tensor]:
    # Degenerate 3x2 game (von Stengel 2007, Fig. 3.7; QuantEcon's degenerate test):
    # equilibria include ([1, 0, 0], [1, 0]) and ([0, 1/3, 2/3], [1/3, 2/3]).
    m1 = torch.tensor([[3.0, 3.0], [2.0, 5.0], [0.0, 6.0]], dtype=F64)
    m2 = torch.tensor([[3.0, 2.0], [2.0, 6.0], [3.0, 1.0]], dtype=F64)
    return m1, m2


# A degenerate integer game on which the first-index tie break cycles from label 5 (found by
# searching random {0, 1, 2}-valued games); see test_lemke_howson.py.
NAIVE_CYCLES_M1 = [[2.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [2.0, 1.0, 0.0]]
NAIVE_CYCLES_M2 = [[0.0, 0.0, 1.0], [2.0, 0.0, 2.0], [1.0, 2.0, 2.0], [1.0, 2.0, 2.0]]
NAIVE_CYCLES_LABEL = 5


def regrets(m1, m2, pi1, pi2) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference regrets computed independently of the package (float64)."""
    m1, m2, pi1, pi2 = (t.double() for t in (m1, m2, pi1, pi2))
    u1 = torch.einsum("...ij,...j->...i", m1, pi2)
    u2 = torch.einsum("...ij,...i->...j", m2, pi1)
    r1 = u1.amax(-1) - (u1 * pi1).sum(-1)
    r2 = u2.amax(-1) - (u2 * pi2).sum(-1)
    return r1, r2


def assert_distribution(pi: torch.Tensor, name: str, atol: float = 1e-6) -> None:
    assert (pi >= 0).all(), f"{name} has negative entries: {pi.min()}"
    sums = pi.double().sum(-1)
    assert torch.allclose(sums, torch.ones_like(sums), atol=atol), f"{name} sums to {sums}"


def random_games(n, a1, a2, seed):
    gen = torch.Generator().manual_seed(seed)
    m1 = torch.rand(n, a1, a2, generator=gen, dtype=torch.float64)
    m2 = torch.rand(n, a1, a2, generator=gen, dtype=torch.float64)
    return m1, m2


def assert_equilibrium(m1, m2, pi1, pi2, tol: float = 1e-6, name: str = "") -> None:
    """Independent check of returned pairs ``[*B, A]``: both are distributions and each player's
    regret is at most ``tol`` times that player's payoff range (the package's definition, recomputed
    here without it)."""
    assert_distribution(pi1, f"{name} pi1")
    assert_distribution(pi2, f"{name} pi2")
    r1, r2 = regrets(m1, m2, pi1, pi2)
    for r, m, who in ((r1, m1, "player 1"), (r2, m2, "player 2")):
        flat = m.double().reshape(*m.shape[:-2], -1)
        rng = flat.amax(-1) - flat.amin(-1)
        rel = r / torch.where(rng > 0, rng, torch.ones_like(rng))
        assert (rel <= tol).all(), f"{name} {who}: relative regret up to {rel.max():.3g} > {tol}"
