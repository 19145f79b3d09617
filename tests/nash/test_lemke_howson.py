"""Batched Lemke–Howson: agreement with QuantEcon, backends, lexicographic rule, caps, pivots."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from marl_manip.nash import NASH_TOL, solve_bimatrix
from marl_manip.nash.lemke_howson import _pivot, lemke_howson_flat
from marl_manip.nash.verify import normalize_payoffs

from .games import (
    NAIVE_CYCLES_LABEL,
    NAIVE_CYCLES_M1,
    NAIVE_CYCLES_M2,
    assert_equilibrium,
    random_games,
    regrets,
    von_stengel_degenerate,
)


def _naive_first_index_lh(m1: np.ndarray, m2: np.ndarray, label: int, max_iter: int) -> bool:
    """Reference Lemke–Howson with the *naive* tie break (first tied row); True if it ends."""
    a, b = (m1 - m1.min()) / np.ptp(m1) + 1, (m2 - m2.min()) / np.ptp(m2) + 1
    m, n = a.shape
    t0 = np.hstack([b.T, np.eye(n), np.ones((n, 1))])
    t1 = np.hstack([np.eye(m), a, np.ones((m, 1))])
    bases = [list(range(m, m + n)), list(range(m))]
    player, piv = (0 if label < m else 1), label
    for _ in range(max_iter):
        t, basis = (t0, bases[0]) if player == 0 else (t1, bases[1])
        col = t[:, piv]
        ratio = np.where(col > 1e-10, t[:, -1] / np.where(col > 1e-10, col, 1), np.inf)
        row = int(np.flatnonzero(ratio <= ratio.min() + 1e-13)[0])
        t[row] /= t[row, piv]
        for i in range(t.shape[0]):
            if i != row:
                t[i] -= t[i, piv] * t[row]
        basis[row], piv = piv, basis[row]
        player = 1 - player
        if piv == label:
            return True
    return False


@pytest.mark.parametrize("a1,a2", [(4, 4), (15, 15), (6, 9)])
def test_matches_quantecon_label_by_label(a1, a2):
    import quantecon.game_theory as qe  # dev extra, installed by `make test`: fail loudly if absent

    m1, m2 = random_games(40, a1, a2, seed=a1 * 100 + a2)
    labels = torch.arange(40) % (a1 + a2)
    n1, _ = normalize_payoffs(m1, 2)
    n2, _ = normalize_payoffs(m2, 2)
    pi1, pi2, ok, _ = lemke_howson_flat(n1, n2, labels, backend="torch")
    for g in range(40):
        game = qe.NormalFormGame((qe.Player(m1[g].numpy()), qe.Player(m2[g].T.numpy())))
        (x, y), res = qe.lemke_howson(game, init_pivot=int(labels[g]), full_output=True)
        assert res.converged and ok[g], f"game {g}: path did not end"
        np.testing.assert_allclose(pi1[g].numpy(), x, atol=1e-10, err_msg=f"pi1 of game {g}")
        np.testing.assert_allclose(pi2[g].numpy(), y, atol=1e-10, err_msg=f"pi2 of game {g}")


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_batched_equals_looped(backend):
    m1, m2 = random_games(24, 8, 6, seed=11)
    batched = solve_bimatrix(m1, m2, method="lemke_howson", backend=backend)
    for g in range(24):
        one = solve_bimatrix(m1[g], m2[g], method="lemke_howson", backend=backend)
        assert torch.allclose(one.pi1, batched.pi1[g], atol=1e-12), f"game {g} pi1"
        assert torch.allclose(one.pi2, batched.pi2[g], atol=1e-12), f"game {g} pi2"
        assert one.num_iter == batched.num_iter[g], f"game {g} pivots"


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_every_label_reaches_an_equilibrium(backend):
    m1, m2 = random_games(8, 6, 5, seed=12)
    for label in range(11):
        sol = solve_bimatrix(
            m1, m2, method="lemke_howson", labels=label, retry=False, backend=backend
        )
        r1, r2 = regrets(m1, m2, sol.pi1, sol.pi2)
        assert (torch.maximum(r1, r2) <= NASH_TOL).all(), f"label {label}: gaps {r1} {r2}"


def test_naive_tie_break_cycles_where_lexicographic_rule_terminates():
    m1 = np.array(NAIVE_CYCLES_M1)
    m2 = np.array(NAIVE_CYCLES_M2)
    assert not _naive_first_index_lh(m1, m2, NAIVE_CYCLES_LABEL, max_iter=500), (
        "the fixture game no longer makes the naive rule cycle"
    )
    for backend in ("torch", "numba"):
        sol = solve_bimatrix(
            torch.tensor(m1)[None],
            torch.tensor(m2)[None],
            method="lemke_howson",
            labels=NAIVE_CYCLES_LABEL,
            retry=False,
            backend=backend,
        )
        assert sol.converged.all() and sol.num_iter.item() < 50, (
            f"{backend}: lexicographic path failed ({sol.num_iter.item()} pivots)"
        )
        assert_equilibrium(torch.tensor(m1)[None], torch.tensor(m2)[None], sol.pi1, sol.pi2)


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_von_stengel_degenerate_game_all_labels(backend):
    m1, m2 = von_stengel_degenerate()
    known = [
        (torch.tensor([1.0, 0, 0]), torch.tensor([1.0, 0])),
        (torch.tensor([0, 1 / 3, 2 / 3]), torch.tensor([1 / 3, 2 / 3])),
    ]
    for label in range(5):
        sol = solve_bimatrix(
            m1, m2, method="lemke_howson", labels=label, retry=False, backend=backend
        )
        assert sol.converged, f"label {label} not verified, gap {sol.nash_gap}"
        assert_equilibrium(m1, m2, sol.pi1, sol.pi2, NASH_TOL, f"label {label}")
        hit = any(
            torch.allclose(sol.pi1, k1.double(), atol=1e-9)
            and torch.allclose(sol.pi2, k2.double(), atol=1e-9)
            for k1, k2 in known
        )
        assert hit, f"label {label} returned an unknown pair {sol.pi1}, {sol.pi2}"


def test_integer_games_with_many_ties_are_verified():
    gen = torch.Generator().manual_seed(13)
    m1 = torch.randint(0, 3, (300, 5, 5), generator=gen).double()
    m2 = torch.randint(0, 3, (300, 5, 5), generator=gen).double()
    for backend in ("torch", "numba"):
        for label in (0, 7):
            sol = solve_bimatrix(
                m1, m2, method="lemke_howson", labels=label, retry=False, backend=backend
            )
            frac = sol.converged.double().mean().item()
            assert frac == 1.0, f"{backend} label {label}: only {frac:.3f} verified"
            assert_equilibrium(m1, m2, sol.pi1, sol.pi2, NASH_TOL, f"{backend} label {label}")


def test_pivot_cap_flags_instead_of_returning():
    m1, m2 = random_games(64, 12, 12, seed=14)
    sol = solve_bimatrix(m1, m2, method="lemke_howson", max_pivots=1, retry=False)
    r1, r2 = regrets(m1, m2, sol.pi1, sol.pi2)
    bad = torch.maximum(r1, r2) > NASH_TOL
    assert bad.any(), "a 1-pivot cap must leave some games unsolved"
    assert not sol.converged[bad].any(), "an unverified pair was flagged converged"
    assert (sol.nash_gap[bad] > 0).all(), "gap of failed games must be reported"


def test_retry_recovers_games_the_first_label_failed():
    m1, m2 = random_games(64, 5, 5, seed=15)
    sol = solve_bimatrix(m1, m2, method="lemke_howson", max_pivots=2, retry=True)
    assert sol.converged.all(), "retry with more labels / support enumeration must fix 5x5 games"
    assert_equilibrium(m1, m2, sol.pi1, sol.pi2, NASH_TOL)


def test_pivot_leaves_an_exact_unit_column():
    gen = torch.Generator().manual_seed(16)
    t = torch.rand(3, 4, 9, generator=gen, dtype=torch.float64) + 0.1
    basis = torch.tensor([[5, 6, 7, 8]]).repeat(3, 1)
    piv = torch.tensor([0, 2, 3])
    row = torch.tensor([1, 0, 3])
    col = t[torch.arange(3), :, piv].clone()
    leaving = _pivot(t, basis, piv, row, col)
    for g in range(3):
        expect = torch.zeros(4, dtype=torch.float64)
        expect[row[g]] = 1.0
        assert torch.equal(t[g, :, piv[g]], expect), f"column of game {g} is {t[g, :, piv[g]]}"
        assert basis[g, row[g]] == piv[g] and leaving[g] == 5 + row[g]


def test_pivot_divides_so_subnormal_pivots_stay_finite():
    # 1 / 1e-310 overflows to inf; 1e-310 / 1e-310 is exactly 1.
    t = torch.tensor([[[1e-310, 1e-310, 1e-310], [0.0, 1.0, 2.0]]], dtype=torch.float64)
    basis = torch.tensor([[1, 2]])
    _pivot(t, basis, torch.tensor([0]), torch.tensor([0]), t[:, :, 0].clone())
    assert torch.isfinite(t).all(), f"pivot produced non-finite entries: {t}"
    assert torch.equal(t[0, 0], torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64))
