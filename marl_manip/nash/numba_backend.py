"""CPU backend of the Nash solvers: the same algorithms compiled with numba, one pass per game.

- :func:`lemke_howson_numba`: Lemke–Howson with the same tableaux, lexicographic minimum-ratio
  test, tolerances, pivot cap and exact-unit-column cleanup as :mod:`marl_manip.nash.lemke_howson`
  (the torch backend, which it matches pivot for pivot; see ``tests/nash/test_numba_backend.py``).
- :func:`solve_lemke_howson_numba`: the fused path of ``solve_bimatrix`` on CPU: normalise the
  payoffs, run one path and verify the pair, in one pass per game.
- :func:`pure_stage_numba`: the fused pure-equilibrium stage (ranges, NaN/inf check, selection,
  regrets, one-hot strategies and verification of the selected joint action). It first checks
  the joint action of best score, which on (near-)team games is almost always the answer: one
  vectorised pass over the payoffs per game; the full best-response scan runs only otherwise.

This module holds the torch adapters and the thread policy (:data:`PARALLEL_MIN_GAMES`,
:func:`launch_threads`); the kernels are in :mod:`marl_manip.nash.numba_bimatrix`, the launch lock,
compilation and intrinsics in :mod:`marl_manip.nash.numba_runtime`. Each game runs its own path
(no game waits for the slowest one of the batch); large calls spread the games over numba's
threads with ``numba.prange``. Kernels are compiled on first use and cached on disk. numba is
optional: :data:`AVAILABLE` is False when it cannot be imported, and
``solve_bimatrix(backend="auto")`` then uses torch.
"""

from __future__ import annotations

import numpy as np
import torch

from . import numba_bimatrix as kernels
from ._validation import check_choice
from .numba_runtime import AVAILABLE, launch, num_chunks, numba, require_numba

__all__ = [
    "AVAILABLE",
    "BACKENDS",
    "PARALLEL_MIN_GAMES",
    "launch_threads",
    "lemke_howson_numba",
    "pure_stage_numba",
    "resolve_backend",
    "solve_lemke_howson_numba",
]

#: A call with at least this many games spreads them over threads (``numba.prange``) when torch
#: may use more than one (``torch.get_num_threads() > 1``; numba then uses as many, up to
#: ``NUMBA_NUM_THREADS``). ``None`` keeps every call on one thread. Smaller calls stay serial
#: because a parallel launch costs tens of microseconds and, on a machine whose other cores are
#: busy, waits for them: a small call would spend far longer waiting than solving. Results do not
#: depend on the number of threads.
PARALLEL_MIN_GAMES: int | None = 2048


#: The ``backend`` choices of the solvers.
BACKENDS: tuple[str, ...] = ("auto", "torch", "numba")


def resolve_backend(backend: object, device: torch.device) -> str:
    """``"torch"`` or ``"numba"``: what a solver's ``backend`` option means for tensors on
    ``device`` (``"auto"``: numba on CPU where it is installed, else torch).

    Raises:
        ValueError: ``backend`` is not in :data:`BACKENDS`, or ``"numba"`` for non-CPU tensors.
    """
    check_choice(backend, "backend", BACKENDS)
    if backend == "auto":
        return "numba" if (device.type == "cpu" and AVAILABLE) else "torch"
    if backend == "numba" and device.type != "cpu":
        raise ValueError(f"backend='numba' needs CPU tensors, got device {device}")
    return backend


def launch_threads(num_games: int) -> int:
    """Number of threads for a kernel launch over ``num_games`` games (see
    :data:`PARALLEL_MIN_GAMES`)."""
    if PARALLEL_MIN_GAMES is None or num_games < PARALLEL_MIN_GAMES:
        return 1
    return max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS))


def lemke_howson_numba(
    p1: torch.Tensor,
    p2: torch.Tensor,
    labels: torch.Tensor,
    max_pivots: int,
    pivot_tol: float,
    ratio_tol: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Lemke–Howson paths of CPU float64 games with positive payoffs ``[G, A1, A2]``.

    Returns ``(pi1 [G, A1], pi2 [G, A2], path_ok bool[G], num_iter int64[G])``.
    """
    require_numba()
    payoff1 = p1.to(torch.float64).contiguous().numpy()
    payoff2 = p2.to(torch.float64).contiguous().numpy()
    start_labels = labels.to(torch.int64).contiguous().numpy()
    g, m, n = payoff1.shape
    pi1 = np.empty((g, m))
    pi2 = np.empty((g, n))
    path_ok = np.empty(g, np.bool_)
    num_pivots = np.empty(g, np.int64)
    launch(
        kernels.lh_batch,
        kernels.lh_batch_parallel,
        launch_threads(g),
        payoff1,
        payoff2,
        start_labels,
        max_pivots,
        pivot_tol,
        ratio_tol,
        pi1,
        pi2,
        path_ok,
        num_pivots,
    )
    return (
        torch.from_numpy(pi1),
        torch.from_numpy(pi2),
        torch.from_numpy(path_ok),
        torch.from_numpy(num_pivots),
    )


def pure_stage_numba(
    m1: torch.Tensor, m2: torch.Tensor, tie_tol: float, selection: str, tol: float
) -> dict:
    """Fused CPU pure-equilibrium stage of games ``[G, A1, A2]`` (one pass per game).

    Returns the same dict as :func:`marl_manip.nash.pure.pure_stage_torch`, except that the
    games flagged ``bad`` (NaN/inf payoffs, or finite ones whose sum overflows) are not solved:
    the caller redoes them with the torch stage, which checks them exactly.
    """
    require_numba()
    payoff1 = m1.contiguous().numpy()
    payoff2 = m2.contiguous().numpy()
    g, a1, a2 = payoff1.shape
    index = np.empty(g, np.int64)
    found = np.empty(g, np.bool_)
    bad = np.empty(g, np.bool_)
    converged = np.empty(g, np.bool_)
    stats = np.empty((g, kernels.PURE_STATS), np.float64)
    pi1 = np.empty((g, a1), payoff1.dtype)
    pi2 = np.empty((g, a2), payoff1.dtype)
    with np.errstate(over="ignore"):  # a float32 tie_tol beyond 3e38 is inf, as in torch
        tie = payoff1.dtype.type(tie_tol)
    threads = launch_threads(g)
    launch(
        kernels.pure_batch,
        kernels.pure_batch_parallel,
        threads,
        payoff1,
        payoff2,
        tie,
        kernels.SELECTION_CODES[selection],
        tol,
        num_chunks(g, threads),
        index,
        found,
        bad,
        stats,
        pi1,
        pi2,
        converged,
    )
    st = torch.from_numpy(stats)
    regret1, regret2 = st[:, kernels.PURE_REGRET1], st[:, kernels.PURE_REGRET2]
    values = st[:, kernels.PURE_VALUE1 : kernels.PURE_VALUE2 + 1]
    return {
        "index": torch.from_numpy(index),
        "found": torch.from_numpy(found),
        "bad": torch.from_numpy(bad),
        "rng1": st[:, kernels.PURE_RANGE1],
        "rng2": st[:, kernels.PURE_RANGE2],
        "regret1": regret1,
        "regret2": regret2,
        "v1": st[:, kernels.PURE_VALUE1],
        "v2": st[:, kernels.PURE_VALUE2],
        "values": values.clone(),  # its own contiguous storage: it is returned to users
        "gap": torch.maximum(regret1, regret2),
        "converged": torch.from_numpy(converged),
        "pi1": torch.from_numpy(pi1),
        "pi2": torch.from_numpy(pi2),
    }


def solve_lemke_howson_numba(
    m1: torch.Tensor,
    m2: torch.Tensor,
    label: int,
    max_pivots: int,
    pivot_tol: float,
    ratio_tol: float,
    round32: bool = False,
) -> dict:
    """Normalise, solve from ``label`` and verify CPU games ``[G, A1, A2]`` in one pass.

    Payoffs are read as float64; with ``round32`` the strategies are rounded to float32 before
    the verification (for float32 callers, who get that rounded pair).

    Returns a dict: ``pi1 [G, A1]``, ``pi2 [G, A2]``, ``regret1``/``regret2`` (relative to each
    player's range), ``gap`` (payoff units), ``v1``/``v2`` and ``num_iter``.
    """
    require_numba()
    # Convert with torch (numpy's strided float32 -> float64 cast is far slower).
    payoff1 = m1.to(torch.float64).contiguous().numpy()
    payoff2 = m2.to(torch.float64).contiguous().numpy()
    g, m, n = payoff1.shape
    pi1 = np.empty((g, m))
    pi2 = np.empty((g, n))
    stats = np.empty((g, kernels.LH_STATS))
    num_pivots = np.empty(g, np.int64)
    threads = launch_threads(g)
    launch(
        kernels.solve_batch,
        kernels.solve_batch_parallel,
        threads,
        payoff1,
        payoff2,
        tuple(
            kernels.PathOptions(
                int(label), int(max_pivots), float(pivot_tol), float(ratio_tol), bool(round32)
            )
        ),
        pi1,
        pi2,
        stats,
        num_pivots,
        num_chunks(g, threads),
    )
    st = torch.from_numpy(stats)
    return {
        "pi1": torch.from_numpy(pi1),
        "pi2": torch.from_numpy(pi2),
        "regret1": st[:, kernels.LH_REGRET1],
        "regret2": st[:, kernels.LH_REGRET2],
        "gap": st[:, kernels.LH_GAP],
        "v1": st[:, kernels.LH_VALUE1],
        "v2": st[:, kernels.LH_VALUE2],
        "num_iter": torch.from_numpy(num_pivots),
    }
