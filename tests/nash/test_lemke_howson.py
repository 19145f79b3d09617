"""Batched Lemke–Howson: agreement with QuantEcon, backends, lexicographic rule, caps, kernels."""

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


def _random_games(n, a1, a2, seed):
    gen = torch.Generator().manual_seed(seed)
    m1 = torch.rand(n, a1, a2, generator=gen, dtype=torch.float64)
    m2 = torch.rand(n, a1, a2, generator=gen, dtype=torch.float64)
    return m1, m2


@pytest.mark.parametrize("a1,a2", [(4, 4), (15, 15), (6, 9)])
def test_matches_quantecon_label_by_label(a1, a2):
    qe = pytest.importorskip("quantecon.game_theory")
    m1, m2 = _random_games(40, a1, a2, seed=a1 * 100 + a2)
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


@pytest.mark.parametrize("a1,a2", [(5, 5), (12, 7), (20, 20)])
def test_torch_and_numba_backends_take_the_same_paths(a1, a2):
    m1, m2 = _random_games(64, a1, a2, seed=7)
    n1, _ = normalize_payoffs(m1, 2)
    n2, _ = normalize_payoffs(m2, 2)
    labels = torch.arange(64) % (a1 + a2)
    t = lemke_howson_flat(n1, n2, labels, backend="torch")
    nb = lemke_howson_flat(n1, n2, labels, backend="numba")
    assert torch.equal(t[3], nb[3]), "pivot counts differ between backends"
    assert torch.equal(t[2], nb[2]), "termination flags differ between backends"
    assert torch.allclose(t[0], nb[0], atol=1e-10) and torch.allclose(t[1], nb[1], atol=1e-10)


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_batched_equals_looped(backend):
    m1, m2 = _random_games(24, 8, 6, seed=11)
    batched = solve_bimatrix(m1, m2, method="lemke_howson", backend=backend)
    for g in range(24):
        one = solve_bimatrix(m1[g], m2[g], method="lemke_howson", backend=backend)
        assert torch.allclose(one.pi1, batched.pi1[g], atol=1e-12), f"game {g} pi1"
        assert torch.allclose(one.pi2, batched.pi2[g], atol=1e-12), f"game {g} pi2"
        assert one.num_iter == batched.num_iter[g], f"game {g} pivots"


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_every_label_reaches_an_equilibrium(backend):
    m1, m2 = _random_games(8, 6, 5, seed=12)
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


def test_pivot_cap_flags_instead_of_returning():
    m1, m2 = _random_games(64, 12, 12, seed=14)
    sol = solve_bimatrix(m1, m2, method="lemke_howson", max_pivots=1, retry=False)
    r1, r2 = regrets(m1, m2, sol.pi1, sol.pi2)
    bad = torch.maximum(r1, r2) > NASH_TOL
    assert bad.any(), "a 1-pivot cap must leave some games unsolved"
    assert not sol.converged[bad].any(), "an unverified pair was flagged converged"
    assert (sol.nash_gap[bad] > 0).all(), "gap of failed games must be reported"


def test_retry_recovers_games_the_first_label_failed():
    m1, m2 = _random_games(64, 5, 5, seed=15)
    sol = solve_bimatrix(m1, m2, method="lemke_howson", max_pivots=2, retry=True)
    assert sol.converged.all(), "retry with more labels / support enumeration must fix 5x5 games"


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


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fused_numba_path_equals_torch_path(dtype):
    m1, m2 = _random_games(256, 11, 13, seed=17)
    m1, m2 = m1.to(dtype), m2.to(dtype)
    a = solve_bimatrix(m1, m2, backend="numba")
    b = solve_bimatrix(m1, m2, backend="torch")
    assert torch.equal(a.num_iter, b.num_iter) and torch.equal(a.pure, b.pure)
    assert torch.allclose(a.pi1, b.pi1, atol=1e-6) and torch.allclose(a.pi2, b.pi2, atol=1e-6)
    assert torch.allclose(a.nash_gap, b.nash_gap, atol=1e-6) and a.converged.all()


@pytest.fixture
def two_torch_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_large_calls_use_torch_threads(monkeypatch, two_torch_threads):
    from marl_manip.nash import numba_backend

    assert numba_backend._threads(numba_backend.PARALLEL_MIN_GAMES - 1) == 1
    expected = min(2, numba_backend.numba.config.NUMBA_NUM_THREADS)
    assert numba_backend._threads(numba_backend.PARALLEL_MIN_GAMES) == expected
    monkeypatch.setattr(numba_backend, "PARALLEL_MIN_GAMES", None)
    assert numba_backend._threads(10**9) == 1
    torch.set_num_threads(1)
    monkeypatch.setattr(numba_backend, "PARALLEL_MIN_GAMES", 1)
    assert numba_backend._threads(10**9) == 1, "one torch thread keeps the kernels serial"


def test_parallel_launch_restores_thread_counts(monkeypatch, two_torch_threads):
    from marl_manip.nash import numba_backend

    monkeypatch.setattr(numba_backend, "PARALLEL_MIN_GAMES", 1)
    numba_backend.numba.set_num_threads(1)
    try:
        solve_bimatrix(*_random_games(64, 4, 4, seed=2), backend="numba")
        assert numba_backend.numba.get_num_threads() == 1, "numba's thread count was changed"
        assert torch.get_num_threads() == 2, "torch's thread count was changed"
    finally:
        numba_backend.numba.set_num_threads(numba_backend.numba.config.NUMBA_NUM_THREADS)


def test_parallel_kernels_have_their_own_disk_cache_entries():
    # numba keys its disk cache by function name and line: a parallel compilation sharing the
    # serial one's entry would silently load the serial code (it did, before _parallel_twin).
    from marl_manip.nash import numba_backend as nb

    for serial, parallel in [
        (nb._lh_batch, nb._lh_batch_parallel),
        (nb._pure_batch, nb._pure_batch_parallel),
        (nb._solve_batch, nb._solve_batch_parallel),
    ]:
        assert serial._cache._cache_file._index_name != parallel._cache._cache_file._index_name
        assert parallel.targetoptions.get("parallel") and not serial.targetoptions.get("parallel")


@pytest.mark.parametrize("kind", ["uniform", "near_team"])
def test_parallel_numba_kernels_give_identical_results(monkeypatch, two_torch_threads, kind):
    from marl_manip.nash import numba_backend

    m1, m2 = _random_games(512, 9, 9, seed=18)
    if kind == "near_team":
        m2 = m1 + 0.01 * m2
    serial = solve_bimatrix(m1, m2, backend="numba")
    retried = solve_bimatrix(m1, m2, backend="numba", labels="all")
    monkeypatch.setattr(numba_backend, "PARALLEL_MIN_GAMES", 1)  # every call in parallel
    par = solve_bimatrix(m1, m2, backend="numba")
    par_retried = solve_bimatrix(m1, m2, backend="numba", labels="all")
    for a, b in ((serial, par), (retried, par_retried)):
        assert torch.equal(a.pi1, b.pi1) and torch.equal(a.pi2, b.pi2)
        assert torch.equal(a.num_iter, b.num_iter) and torch.equal(a.converged, b.converged)
    assert serial.converged.all()
    if kind == "uniform":
        assert (serial.num_iter > 0).any(), "no Lemke-Howson path was exercised"
