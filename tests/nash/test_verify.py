"""Verification requires distributions: regrets alone would pass all-zero "strategies" with gap 0.

Every non-distribution below has zero regret in its game (so a regret-only check accepted it), and
each must now come back ``converged=False`` with ``nash_gap=inf``: in ``bimatrix_gap`` (the solver's
final check), ``profile_gap`` (``solve_normal_form``'s), the solver's candidate selection and fused
numba path (a faulty Lemke–Howson result injected), and the benchmark's independent check.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from marl_manip.nash import DIST_TOL, NASH_TOL, bimatrix, solve_bimatrix, solve_normal_form
from marl_manip.nash.verify import bimatrix_gap, distribution_error, is_distribution, profile_gap

from .games import prisoners_dilemma

# Pure equilibrium (row 0, column 0) with the largest payoff for both: scaled-up or shifted
# versions of it have no positive regret.
M1 = torch.tensor([[3.0, 0.0], [1.0, 0.5]], dtype=torch.float64)
M2 = torch.tensor([[3.0, 1.0], [0.0, 0.5]], dtype=torch.float64)
E0 = torch.tensor([1.0, 0.0], dtype=torch.float64)
NON_DISTRIBUTIONS = {
    "zeros": (torch.zeros(2), torch.zeros(2)),
    "negative entry": (torch.tensor([1.25, -0.25]), E0),
    "sum above 1": (torch.tensor([2.0, 0.0]), torch.tensor([2.0, 0.0])),
    "sum below 1 (zero payoff game)": (torch.tensor([0.5, 0.0]), E0),
    "nan": (torch.tensor([math.nan, 1.0]), E0),
}


def _game(name):
    if name.startswith("sum below"):  # all payoffs equal: any vector has zero regret
        return torch.ones(2, 2, dtype=torch.float64), torch.ones(2, 2, dtype=torch.float64)
    return M1, M2


def test_distribution_error_values():
    pi = torch.tensor([[0.5, 0.5], [1.0, 0.0], [0.0, 0.0], [1.2, -0.2], [0.7, 0.7], [math.nan, 1]])
    err = distribution_error(pi)
    want = torch.tensor([0.0, 0.0, 1.0, 0.2, 0.4, math.inf], dtype=torch.float64)
    assert torch.allclose(err, want, atol=1e-7) and err.dtype == torch.float64
    assert is_distribution(pi).tolist() == [True, True, False, False, False, False]
    # Within the named tolerance, rounding is fine; beyond it, not.
    assert is_distribution(torch.tensor([0.5 + DIST_TOL / 2, 0.5], dtype=torch.float64))
    assert not is_distribution(torch.tensor([0.5 + 2 * DIST_TOL, 0.5], dtype=torch.float64))
    assert is_distribution(torch.tensor([1 + DIST_TOL / 2, -DIST_TOL / 2], dtype=torch.float64))


@pytest.mark.parametrize("name", list(NON_DISTRIBUTIONS))
def test_bimatrix_gap_rejects_non_distributions(name):
    m1, m2 = _game(name)
    pi1, pi2 = (p.double() for p in NON_DISTRIBUTIONS[name])
    _, gap, converged = bimatrix_gap(m1, m2, pi1, pi2, NASH_TOL)
    assert not converged and gap == math.inf, f"{name}: converged={converged}, gap={gap}"
    _, gap, converged = bimatrix_gap(m1, m2, E0, E0, NASH_TOL)  # the real equilibrium passes
    assert converged and gap == 0


@pytest.mark.parametrize("name", list(NON_DISTRIBUTIONS))
def test_profile_gap_rejects_non_distributions(name):
    m1, m2 = _game(name)
    pi1, pi2 = (p.double() for p in NON_DISTRIBUTIONS[name])
    # A third player who is indifferent and plays action 0: the same game for players 1 and 2.
    u = torch.stack([torch.stack([m, m], -1) for m in (m1, m2, torch.zeros_like(m1))])[None]
    _, gap, converged = profile_gap(u, [pi1[None], pi2[None], E0[None]], NASH_TOL)
    assert not converged and gap == math.inf, f"{name}: converged={converged}, gap={gap}"
    _, gap, converged = profile_gap(u, [E0[None], E0[None], E0[None]], NASH_TOL)
    assert converged and gap == 0


def _faulty_lemke_howson(n1, n2, labels, **kwargs):
    """Lemke-Howson that 'returns' all-zero strategies (regret 0 in every game)."""
    g, a1, a2 = n1.shape
    return n1.new_zeros(g, a1), n1.new_zeros(g, a2), None, torch.zeros(g, dtype=torch.long)


def _faulty_fused(x1, x2, label, *args, **kwargs):
    g, a1, a2 = x1.shape
    zero = torch.zeros(g, dtype=torch.float64)
    return {
        "pi1": torch.zeros(g, a1, dtype=torch.float64),
        "pi2": torch.zeros(g, a2, dtype=torch.float64),
        "regret1": zero,
        "regret2": zero,
        "gap": zero,
        "v1": zero,
        "v2": zero,
        "num_iter": torch.zeros(g, dtype=torch.long),
    }


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_solver_never_flags_a_non_distribution_converged(monkeypatch, backend):
    gen = torch.Generator().manual_seed(0)
    m1 = torch.rand(32, 3, 3, generator=gen, dtype=torch.float64)
    m2 = torch.rand(32, 3, 3, generator=gen, dtype=torch.float64)
    monkeypatch.setattr(bimatrix, "lemke_howson_flat", _faulty_lemke_howson)
    monkeypatch.setattr(bimatrix, "solve_lemke_howson_numba", _faulty_fused)
    sol = solve_bimatrix(m1, m2, method="lemke_howson", retry=False, backend=backend)
    assert not sol.converged.any(), f"{backend}: zero strategies flagged converged"
    # With the retry, support enumeration finds real equilibria and those verify.
    sol = solve_bimatrix(m1, m2, method="lemke_howson", backend=backend)
    assert sol.converged.all() and is_distribution(sol.pi1).all() and is_distribution(sol.pi2).all()


def test_solve_normal_form_returns_verified_distributions():
    gen = torch.Generator().manual_seed(1)
    u = torch.rand(64, 3, 2, 2, 2, generator=gen, dtype=torch.float64)
    sol = solve_normal_form(u, n_players=3, max_iter=300)
    s = sol.strategies  # [G, 3, 2]
    ok = is_distribution(s.reshape(-1, 2)).reshape(64, 3).all(-1)
    assert (sol.converged <= ok).all(), "a non-distribution profile flagged converged"
    assert sol.converged.any()
    _, gap, converged = profile_gap(u, [s[:, i] for i in range(3)], NASH_TOL)
    assert torch.equal(converged, sol.converged)
    assert torch.allclose(gap, sol.nash_gap.double())


def test_benchmark_check_rejects_non_distributions():
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    try:
        from nash_throughput import verified
    finally:
        sys.path.pop(0)
    m1, m2 = prisoners_dilemma()
    m1, m2 = m1.double().numpy()[None], m2.double().numpy()[None]
    eq = np.array([[0.0, 1.0]])  # both defect
    assert verified(m1, m2, eq, eq).tolist() == [True]
    for bad in ([[0.0, 0.0]], [[-0.5, 1.5]], [[0.0, 2.0]], [[np.nan, 1.0]]):
        assert verified(m1, m2, np.array(bad), eq).tolist() == [False], bad
