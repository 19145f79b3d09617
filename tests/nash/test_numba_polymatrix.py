"""The numba backend of solve_polymatrix: the torch search game for game, the exact operator at
N = 3, its own verification against verify_profiles, cycling starts, options, shapes, dtypes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from marl_manip.nash import polymatrix_to_normal_form, solve_polymatrix
from marl_manip.nash._validation import check_finite
from marl_manip.nash.numba_backend import AVAILABLE
from marl_manip.nash.numba_polymatrix import verify_profiles_numba
from marl_manip.nash.polymatrix_game import verify_profiles

from .test_polymatrix import _random_games

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba is not installed")

F64 = torch.float64


def _both(utility, pairwise, **kwargs):
    """The torch and the numba solutions of the same call (best-response path forced)."""
    kwargs.setdefault("enumerate_max", 1)
    return (
        solve_polymatrix(utility, pairwise, backend="torch", **kwargs),
        solve_polymatrix(utility, pairwise, backend="numba", **kwargs),
    )


@pytest.mark.parametrize(
    ("n", "a", "kwargs"),
    [
        (4, 5, {"max_iter": 100}),
        (6, 15, {"max_iter": 1}),  # the least-regret pure profile of the last round is kept
        (6, 15, {"max_iter": 40}),
        (5, 3, {"max_iter": 7, "br_rounds": 3, "selection": "player2"}),
        (6, 4, {"max_iter": 1, "br_rounds": 7, "random_starts": 9, "selection": "first"}),
    ],
)
def test_numba_search_matches_the_torch_search_game_for_game(n, a, kwargs):
    # One game per call: the torch path's fictitious play stops when all games of its batch
    # converge, the kernel per game, so single games take the same iterations on both.
    utility, pairwise = _random_games(16, n, a, seed=n * a)
    pure = 0
    for g in range(16):
        ref, got = _both(utility[g], pairwise[g], **kwargs)
        assert torch.allclose(got.strategies, ref.strategies, atol=1e-9), (g, kwargs)
        assert torch.equal(got.num_iter, ref.num_iter), (g, got.num_iter, ref.num_iter)
        assert torch.equal(got.converged, ref.converged) and torch.equal(got.pure, ref.pure)
        assert torch.allclose(got.nash_gap, ref.nash_gap, atol=1e-9, rtol=0), g
        assert torch.allclose(got.values, ref.values, atol=1e-9), g
        pure += int(got.pure)
    assert 0 < pure < 16, "the sample should hold games with and without a pure equilibrium"


@pytest.mark.parametrize(
    ("n", "a", "selection"),
    [(3, 4, "welfare"), (3, 15, "player2"), (2, 7, "first"), (4, 3, "player4")],
)
def test_numba_enumeration_matches_the_torch_enumeration(n, a, selection):
    utility, pairwise = _random_games(32, n, a, seed=20 + n * a)
    ref = solve_polymatrix(utility, pairwise, backend="torch", selection=selection, max_iter=30)
    got = solve_polymatrix(utility, pairwise, backend="numba", selection=selection, max_iter=30)
    assert ref.exhaustive and got.exhaustive
    assert torch.equal(got.pure, ref.pure) and 0 < int(got.pure.sum()) < 32
    assert torch.allclose(got.strategies, ref.strategies, atol=1e-9)
    assert torch.allclose(got.values, ref.values, atol=1e-9)
    assert torch.equal(got.num_iter, ref.num_iter) and torch.equal(got.converged, ref.converged)


def _plain_rounds(u, p, profiles, max_rounds, tie):
    """Reference best-response rounds without cycle detection (numpy, vectors recomputed)."""
    n = u.shape[0]
    for r in range(1, max_rounds + 1):
        settled = False
        for prof in profiles:
            moved = False
            for k in range(n):
                vec = u[k] + sum(p[k, j][:, prof[j]] for j in range(n) if j != k)
                arg = int(vec.argmax())
                if vec[prof[k]] < vec[arg] - tie[k]:
                    prof[k], moved = arg, True
            settled |= not moved
        if settled:
            return r
    return max_rounds


def test_cycling_starts_end_where_every_round_would_have_left_them():
    # The kernel stops iterating a start whose end-of-round profile repeats (it cycles and never
    # settles) and reads its last-round profile back from the cycle: same profiles and rounds as
    # iterating every start for every round.
    from marl_manip.nash import numba_polymatrix as kernels

    utility, pairwise = _random_games(30, 4, 3, seed=15)
    cycled = 0
    for g in range(30):
        u, p = utility[g].numpy(), pairwise[g].numpy()
        n, a = u.shape
        pt, scale = np.empty((n, n, a, a)), np.empty(n)
        kernels._prepare(u, p, pt, scale, np.empty((n, a)), np.empty((n, a)))
        starts = np.random.default_rng(g).integers(a, size=(5, n))
        for max_rounds in (1, 4, 9, 20):
            profiles = starts.copy()
            vecs = np.empty((5, n, a))
            for s, prof in enumerate(profiles):
                kernels._pure_vectors(u, pt, prof, vecs[s])
            history, period = np.empty((5, max_rounds + 1, n), np.int64), np.empty(5, np.int64)
            rounds = kernels._best_response_rounds(
                pt, scale, 1e-9, max_rounds, profiles, vecs, history, period
            )
            want = starts.copy()
            assert rounds == _plain_rounds(u, p, want, max_rounds, 1e-9 * scale), (g, max_rounds)
            assert (profiles == want).all(), (g, max_rounds)
            cycled += int((period > 0).sum())
    assert cycled > 0, "some starts should have been caught cycling"


def test_numba_pure_equilibria_are_exact_at_three_players():
    utility, pairwise = _random_games(64, 3, 4, seed=2)
    full = polymatrix_to_normal_form(utility, pairwise)
    exact = solve_polymatrix(utility, pairwise)  # enumeration: every pure equilibrium
    assert exact.exhaustive and exact.pure.any() and not exact.pure.all()
    dyn = solve_polymatrix(utility, pairwise, enumerate_max=1, max_iter=50, backend="numba")
    assert not dyn.exhaustive
    assert not (dyn.pure & ~exact.pure).any(), "a pure profile where none exists"
    joint = dyn.strategies.argmax(-1)  # [G, 3]
    for g in torch.nonzero(dyn.pure).flatten().tolist():
        a0, a1, a2 = joint[g].tolist()
        for k in range(3):  # no player gains by deviating, checked on the full table
            index = [a0, a1, a2]
            index[k] = slice(None)
            assert float(full[g, k][tuple(index)].max() - full[g, k, a0, a1, a2]) <= 1e-12, g
    assert dyn.pure.sum() >= 0.8 * exact.pure.sum(), "the starts should reach most of them"


def test_numba_solves_six_player_potential_games_purely():
    utility, pairwise = _random_games(32, 6, 15, seed=3, team=True)
    sol = solve_polymatrix(utility, pairwise, backend="numba")
    assert sol.pure.all() and sol.converged.all(), "best responses converge in potential games"
    values, gap, converged = verify_profiles(utility, pairwise, sol.strategies, 1e-6)
    assert torch.equal(gap, sol.nash_gap) and converged.all()
    assert torch.allclose(values, sol.values)


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_numba_verification_matches_verify_profiles(dtype):
    utility, pairwise = _random_games(40, 5, 6, seed=11)
    pairwise[:, 1, 1] = 50.0  # diagonal blocks are ignored by both
    gen = torch.Generator().manual_seed(12)
    mixed = torch.rand(40, 5, 6, generator=gen, dtype=F64)
    mixed /= mixed.sum(-1, keepdim=True)
    pure = torch.nn.functional.one_hot(torch.randint(6, (40, 5), generator=gen), 6).to(F64)
    u, p = utility.to(dtype), pairwise.to(dtype)
    for strategies in (mixed, pure):
        ref = verify_profiles(u, p, strategies, 1e-6)
        got = verify_profiles_numba(u, p, strategies, 1e-6)
        assert torch.allclose(got[0], ref[0], atol=1e-12, rtol=1e-12), "values"
        assert torch.allclose(got[1], ref[1], atol=1e-12, rtol=1e-12), "gap"
        assert torch.equal(got[2], ref[2]), "converged"
    # A tolerance that passes exactly the games whose relative regret is at most it.
    lo_hi = polymatrix_to_normal_form(u, p).flatten(2)
    rng = (lo_hi.amax(-1) - lo_hi.amin(-1)).double()
    relative = verify_profiles(u, p, pure, 1e-6)[1] / rng.amin(-1)
    tol = float(relative.median())
    assert 0 < int(verify_profiles_numba(u, p, pure, tol)[2].sum()) < 40
    with pytest.raises(ValueError, match=r"game \(3,\)"):
        bad = mixed.clone()
        bad[3, 2] *= 0.5
        verify_profiles_numba(u, p, bad, 1e-6)


def test_numba_batch_shapes_dtypes_and_empty_batches():
    utility, pairwise = _random_games(6, 4, 3, seed=13)
    u, p = utility.reshape(2, 3, 4, 3), pairwise.reshape(2, 3, 4, 4, 3, 3)
    sol = solve_polymatrix(u, p, enumerate_max=1, backend="numba")
    assert sol.strategies.shape == (2, 3, 4, 3) and sol.values.shape == (2, 3, 4)
    assert sol.nash_gap.shape == sol.converged.shape == sol.num_iter.shape == (2, 3)
    for g in range(6):
        one = solve_polymatrix(utility[g], pairwise[g], enumerate_max=1, backend="numba")
        assert one.strategies.shape == (4, 3) and one.nash_gap.shape == ()
        assert torch.equal(one.strategies, sol.strategies.reshape(6, 4, 3)[g]), g
    narrow = solve_polymatrix(u.float(), p.float(), enumerate_max=1, backend="numba")
    assert narrow.strategies.dtype == narrow.values.dtype == narrow.nash_gap.dtype == torch.float32
    assert torch.equal(narrow.pure, sol.pure)
    empty = solve_polymatrix(
        torch.zeros(0, 4, 3), torch.zeros(0, 4, 4, 3, 3), enumerate_max=1, backend="numba"
    )
    assert empty.strategies.shape == (0, 4, 3) and empty.converged_frac() == 1.0


def test_numba_backend_bad_input_is_refused():
    utility, pairwise = _random_games(3, 4, 3, seed=14)
    with pytest.raises(ValueError, match=r"backend must be one of .* got 'cuda'"):
        solve_polymatrix(utility, pairwise, backend="cuda")
    bad = pairwise.clone()
    bad[2, 0, 3, 1, 1] = float("inf")
    with pytest.raises(ValueError, match=r"pairwise contains NaN or infinite.*\(2,\)"):
        solve_polymatrix(utility, bad, enumerate_max=1, backend="numba")
    with pytest.raises(ValueError, match="br_rounds"):
        solve_polymatrix(utility, pairwise, br_rounds=0, backend="numba")


def test_finite_payoffs_whose_sum_overflows_are_accepted():
    # The finiteness check sums the payoffs first; a float32 overflow of that sum is not an error.
    pairwise = torch.full((2, 3, 3, 2, 2), 3e38)
    assert not torch.isfinite(pairwise.sum())
    check_finite(pairwise, "pairwise", 4)
    pairwise[1, 2, 0, 1, 0] = float("nan")
    with pytest.raises(ValueError, match=r"pairwise contains NaN.*\(1,\)"):
        check_finite(pairwise, "pairwise", 4)
