"""Hypothesis property tests on random games of sizes 2–30, nashpy agreement, dtype agreement."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from marl_manip.nash import NASH_TOL, solve_bimatrix

from .games import assert_distribution, regrets

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _games(seed: int, batch: int, a1: int, a2: int, kind: str):
    gen = torch.Generator().manual_seed(seed)
    if kind == "uniform":
        m1 = torch.rand(batch, a1, a2, generator=gen, dtype=torch.float64)
        m2 = torch.rand(batch, a1, a2, generator=gen, dtype=torch.float64)
    elif kind == "integer":  # many ties: degenerate
        m1 = torch.randint(0, 4, (batch, a1, a2), generator=gen).double()
        m2 = torch.randint(0, 4, (batch, a1, a2), generator=gen).double()
    else:  # near-team: M2 = M1 + small noise, large offset and scale
        m1 = 100 * torch.randn(batch, a1, a2, generator=gen, dtype=torch.float64) - 40
        m2 = m1 + 1e-3 * torch.randn(batch, a1, a2, generator=gen, dtype=torch.float64)
    return m1, m2


def _check(m1, m2, sol, what):
    assert_distribution(sol.pi1, f"{what} pi1")
    assert_distribution(sol.pi2, f"{what} pi2")
    r1, r2 = regrets(m1, m2, sol.pi1, sol.pi2)
    rng1 = (m1.amax((-1, -2)) - m1.amin((-1, -2))).clamp_min(1e-300)
    rng2 = (m2.amax((-1, -2)) - m2.amin((-1, -2))).clamp_min(1e-300)
    rel = torch.maximum(r1 / rng1, r2 / rng2)
    assert (rel <= NASH_TOL).all(), f"{what}: relative gaps {rel.max().item():.3g} > tol"
    assert sol.converged.all(), f"{what}: {(~sol.converged).sum().item()} games unverified"


@SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1),
    a1=st.integers(2, 30),
    a2=st.integers(2, 30),
    kind=st.sampled_from(["uniform", "integer", "near_team"]),
)
def test_auto_returns_verified_distributions(seed, a1, a2, kind):
    m1, m2 = _games(seed, 6, a1, a2, kind)
    _check(m1, m2, solve_bimatrix(m1, m2), f"auto {kind} {a1}x{a2}")


@SETTINGS
@given(
    seed=st.integers(0, 2**31 - 1),
    a1=st.integers(2, 30),
    a2=st.integers(2, 30),
    kind=st.sampled_from(["uniform", "integer"]),
    backend=st.sampled_from(["torch", "numba"]),
)
def test_lemke_howson_returns_verified_distributions(seed, a1, a2, kind, backend):
    m1, m2 = _games(seed, 4, a1, a2, kind)
    sol = solve_bimatrix(m1, m2, method="lemke_howson", backend=backend)
    _check(m1, m2, sol, f"lemke_howson/{backend} {kind} {a1}x{a2}")


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), a1=st.integers(2, 4), a2=st.integers(2, 4))
def test_support_enumeration_returns_verified_distributions(seed, a1, a2):
    m1, m2 = _games(seed, 4, a1, a2, "integer")
    sol = solve_bimatrix(m1, m2, method="support_enumeration")
    _check(m1, m2, sol, f"support_enumeration {a1}x{a2}")


def test_agrees_with_nashpy_on_games_with_a_unique_equilibrium():
    import nashpy as nash  # dev extra, installed by `make test`: fail loudly if absent

    rng = np.random.default_rng(0)
    checked = 0
    while checked < 30:
        a1, a2 = rng.integers(2, 5, size=2)
        m1, m2 = rng.random((a1, a2)), rng.random((a1, a2))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            eqs = list(nash.Game(m1, m2).support_enumeration())
        if len(eqs) != 1:
            continue
        checked += 1
        x, y = eqs[0]
        t1, t2 = torch.tensor(m1), torch.tensor(m2)
        for method in ("auto", "lemke_howson", "support_enumeration"):
            sol = solve_bimatrix(t1, t2, method=method)
            assert np.allclose(sol.pi1.numpy(), x, atol=1e-8), f"{method}: {sol.pi1} vs {x}"
            assert np.allclose(sol.pi2.numpy(), y, atol=1e-8), f"{method}: {sol.pi2} vs {y}"


@pytest.mark.parametrize("method", ["auto", "lemke_howson", "support_enumeration"])
def test_float32_and_float64_agree(method):
    a = 5 if method == "support_enumeration" else 12
    gen = torch.Generator().manual_seed(21)
    m1 = torch.rand(64, a, a, generator=gen, dtype=torch.float64)
    m2 = torch.rand(64, a, a, generator=gen, dtype=torch.float64)
    m1, m2 = m1.float().double(), m2.float().double()  # the same games in both dtypes
    s64 = solve_bimatrix(m1, m2, method=method)
    s32 = solve_bimatrix(m1.float(), m2.float(), method=method)
    assert s32.pi1.dtype == torch.float32 and s32.values.dtype == torch.float32
    assert torch.allclose(s32.pi1.double(), s64.pi1, atol=1e-6), "pi1 differs across dtypes"
    assert torch.allclose(s32.pi2.double(), s64.pi2, atol=1e-6), "pi2 differs across dtypes"
    assert torch.allclose(s32.values.double(), s64.values, atol=1e-6), "values differ"
    assert s32.converged.all() and s64.converged.all()


def test_deterministic_on_cpu():
    gen = torch.Generator().manual_seed(22)
    m1 = torch.rand(128, 10, 10, generator=gen, dtype=torch.float64)
    m2 = torch.rand(128, 10, 10, generator=gen, dtype=torch.float64)
    a = solve_bimatrix(m1, m2)
    b = solve_bimatrix(m1, m2)
    assert torch.equal(a.pi1, b.pi1) and torch.equal(a.pi2, b.pi2)


@pytest.mark.slow
@pytest.mark.parametrize("a", [15, 30])
def test_large_batch_all_verified(a):
    m1, m2 = _games(23, 2048, a, a, "uniform")
    _check(m1, m2, solve_bimatrix(m1, m2), f"auto uniform {a}x{a} batch 2048")
