"""The numba backend: agreement with the torch path, thread policy, parallel twins, disk cache."""

from __future__ import annotations

import pytest
import torch

from marl_manip.nash import solve_bimatrix
from marl_manip.nash.lemke_howson import lemke_howson_flat
from marl_manip.nash.numba_backend import pure_stage_numba
from marl_manip.nash.pure import pure_stage_torch
from marl_manip.nash.verify import normalize_payoffs

from .games import assert_equilibrium, random_games


@pytest.mark.parametrize("a1,a2", [(5, 5), (12, 7), (20, 20)])
def test_torch_and_numba_backends_take_the_same_paths(a1, a2):
    m1, m2 = random_games(64, a1, a2, seed=7)
    n1, _ = normalize_payoffs(m1, 2)
    n2, _ = normalize_payoffs(m2, 2)
    labels = torch.arange(64) % (a1 + a2)
    t = lemke_howson_flat(n1, n2, labels, backend="torch")
    nb = lemke_howson_flat(n1, n2, labels, backend="numba")
    assert torch.equal(t[3], nb[3]), "pivot counts differ between backends"
    assert torch.equal(t[2], nb[2]), "termination flags differ between backends"
    assert torch.allclose(t[0], nb[0], atol=1e-10) and torch.allclose(t[1], nb[1], atol=1e-10)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fused_numba_path_equals_torch_path(dtype):
    m1, m2 = random_games(256, 11, 13, seed=17)
    m1, m2 = m1.to(dtype), m2.to(dtype)
    a = solve_bimatrix(m1, m2, backend="numba")
    b = solve_bimatrix(m1, m2, backend="torch")
    assert torch.equal(a.num_iter, b.num_iter) and torch.equal(a.pure, b.pure)
    assert torch.allclose(a.pi1, b.pi1, atol=1e-6) and torch.allclose(a.pi2, b.pi2, atol=1e-6)
    assert torch.allclose(a.nash_gap, b.nash_gap, atol=1e-6) and a.converged.all()
    assert_equilibrium(m1, m2, a.pi1, a.pi2)


@pytest.fixture
def two_torch_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_large_calls_use_torch_threads(monkeypatch, two_torch_threads):
    from marl_manip.nash import numba_backend

    assert numba_backend.launch_threads(numba_backend.PARALLEL_MIN_GAMES - 1) == 1
    expected = min(2, numba_backend.numba.config.NUMBA_NUM_THREADS)
    assert numba_backend.launch_threads(numba_backend.PARALLEL_MIN_GAMES) == expected
    monkeypatch.setattr(numba_backend, "PARALLEL_MIN_GAMES", None)
    assert numba_backend.launch_threads(10**9) == 1
    torch.set_num_threads(1)
    monkeypatch.setattr(numba_backend, "PARALLEL_MIN_GAMES", 1)
    assert numba_backend.launch_threads(10**9) == 1, "one torch thread keeps the kernels serial"


def test_parallel_launch_restores_thread_counts(monkeypatch, two_torch_threads):
    from marl_manip.nash import numba_backend

    monkeypatch.setattr(numba_backend, "PARALLEL_MIN_GAMES", 1)
    numba_backend.numba.set_num_threads(1)
    try:
        solve_bimatrix(*random_games(64, 4, 4, seed=2), backend="numba")
        assert numba_backend.numba.get_num_threads() == 1, "numba's thread count was changed"
        assert torch.get_num_threads() == 2, "torch's thread count was changed"
    finally:
        numba_backend.numba.set_num_threads(numba_backend.numba.config.NUMBA_NUM_THREADS)


def test_parallel_kernels_have_their_own_disk_cache_entries():
    # numba keys its disk cache by function name and line: a parallel compilation sharing the
    # serial one's entry would silently load the serial code (parallel_twin renames it).
    from marl_manip.nash import numba_bimatrix as nb

    for serial, parallel in [
        (nb.lh_batch, nb.lh_batch_parallel),
        (nb.pure_batch, nb.pure_batch_parallel),
        (nb.solve_batch, nb.solve_batch_parallel),
    ]:
        assert serial._cache._cache_file._index_name != parallel._cache._cache_file._index_name
        assert parallel.targetoptions.get("parallel") and not serial.targetoptions.get("parallel")


@pytest.mark.parametrize("kind", ["uniform", "near_team"])
def test_parallel_numba_bimatrix_give_identical_results(monkeypatch, two_torch_threads, kind):
    from marl_manip.nash import numba_backend

    m1, m2 = random_games(512, 9, 9, seed=18)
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
    assert_equilibrium(m1, m2, serial.pi1, serial.pi2)
    if kind == "uniform":
        assert (serial.num_iter > 0).any(), "no Lemke-Howson path was exercised"


def _stage_games(kind: str, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(3)
    if kind == "integer":  # many ties: the best-score joint action is often not an equilibrium
        m1 = torch.randint(0, 3, (200, 4, 6), generator=gen).to(dtype)
        m2 = torch.randint(0, 3, (200, 4, 6), generator=gen).to(dtype)
    elif kind == "near_team":  # the numba stage's shortcut: the best score is an equilibrium
        m1 = torch.randn(200, 7, 5, generator=gen, dtype=torch.float64)
        m2 = (m1 + 0.01 * torch.randn(200, 7, 5, generator=gen, dtype=torch.float64)).to(dtype)
        m1 = m1.to(dtype)
    else:  # uniform: a third of the games have no pure equilibrium
        m1 = torch.rand(200, 6, 6, generator=gen, dtype=torch.float64).to(dtype)
        m2 = torch.rand(200, 6, 6, generator=gen, dtype=torch.float64).to(dtype)
    return m1, m2


@pytest.mark.parametrize("kind", ["integer", "near_team", "uniform"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("selection", ["welfare", "first", "player1", "player2"])
def test_pure_stage_backends_agree(kind, dtype, selection):
    m1, m2 = _stage_games(kind, dtype)
    t = pure_stage_torch(m1, m2, 1e-9, selection, 1e-6)
    n = pure_stage_numba(m1, m2, 1e-9, selection, 1e-6)
    assert torch.equal(t["found"], n["found"]), "backends disagree on which games have a pure NE"
    assert t["found"].any(), "no game with a pure equilibrium: the check would be vacuous"
    assert torch.equal(t["index"][t["found"]], n["index"][n["found"]]), "selected joint actions"
    for key in ("rng1", "rng2", "regret1", "regret2", "v1", "v2", "values", "gap"):
        assert torch.equal(t[key], n[key]), f"{key} differs"
    for key in ("converged", "pi1", "pi2", "bad"):
        assert torch.equal(t[key], n[key]), f"{key} differs"
