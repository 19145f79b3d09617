"""Throughput of ``solve_bimatrix`` against QuantEcon and nashpy, on the same games.

Run::

    .venv/bin/python benchmarks/nash_throughput.py            # full run (~5-10 min on 2 cores)
    .venv/bin/python benchmarks/nash_throughput.py --quick    # smoke run (~1 min)

Writes ``benchmarks/results/nash_throughput.json`` (``nash_throughput_2threads.json`` with
``--torch-threads 2``; ``--out-dir``/``--name`` to change) through ``results_io.write_results``,
and prints the tables BENCHMARKS.md shows, rendered from that file (:func:`render`).

What is measured, for each game kind and action count ``A``:

- ``ours``: games/s of ``solve_bimatrix(m1, m2)`` (``method="auto"``, default backend: numba on
  CPU) on the first ``batch`` games of one fixed set, best of ``--repeats`` timed calls after one
  warm-up call; the wall time includes validation and the final verification of every pair.
  ``ours/torch`` is the same call with ``backend="torch"`` (the all-torch path that also runs on
  CUDA). ``LH only`` forces ``method="lemke_howson"`` on every game (no pure shortcut).
- ``verified``: fraction of games whose returned pair is a pair of distributions (within
  ``DIST_TOL``) with relative Nash gap <= ``NASH_TOL``, recomputed here with numpy independently of
  the solver (:func:`verified`; asserted equal to ``converged``).
- ``QE``: QuantEcon's numba ``lemke_howson(g, init_pivot=0)`` in a Python loop over the first
  ``--qe-games`` games of the same set, after its JIT warm-up, best of ``--repeats`` loops;
  ``QE prebuilt`` excludes building
  the ``NormalFormGame`` objects, ``QE +build`` includes it (what a caller holding payoff arrays
  pays). Its rate does not depend on the batch size (one game per call).
- ``nashpy``: ``Game(m1, m2).lemke_howson(0)`` on ``--nashpy-games`` games at each A in
  ``--nashpy-actions``, each under a ``--nashpy-timeout`` s alarm; hangs (timeouts), invalid
  results (exception, NaN, not a distribution, or relative gap > 1e-6) and the rate over the games
  that returned are reported.

Game kinds: ``uniform`` (M¹, M² i.i.d. U[0, 1] in float64; about a third of the 15×15 games
have no pure equilibrium), ``near_team`` (Q-like: M¹ ~ N(0, 1), M² = M¹ + 0.01·N(0, 1), float64)
and ``near_team_f32`` (the same games rounded to float32, the dtype a Q-network emits; the
baselines get the rounded values as float64).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from marl_manip.nash import DIST_TOL, NASH_TOL, solve_bimatrix

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402

# near_team_f32: the near_team games rounded to float32 (what a Q-network emits); QuantEcon and
# nashpy get the same rounded values as float64.
KINDS = ("uniform", "near_team", "near_team_f32")


def make_games(kind: str, n: int, a: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    if kind == "near_team_f32":
        m1, m2 = make_games("near_team", n, a, seed)
        return m1.float(), m2.float()
    gen = torch.Generator().manual_seed(seed)
    if kind == "uniform":
        m1 = torch.rand(n, a, a, generator=gen, dtype=torch.float64)
        m2 = torch.rand(n, a, a, generator=gen, dtype=torch.float64)
    else:
        m1 = torch.randn(n, a, a, generator=gen, dtype=torch.float64)
        m2 = m1 + 0.01 * torch.randn(n, a, a, generator=gen, dtype=torch.float64)
    return m1, m2


def relative_gap(m1: np.ndarray, m2: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Relative Nash gap [G] of pairs x [G, A1], y [G, A2], computed with numpy."""
    u1 = np.einsum("gij,gj->gi", m1, y)
    u2 = np.einsum("gij,gi->gj", m2, x)
    r1 = u1.max(-1) - (u1 * x).sum(-1)
    r2 = u2.max(-1) - (u2 * y).sum(-1)
    rng1 = np.maximum(np.ptp(m1.reshape(len(m1), -1), -1), 1e-300)
    rng2 = np.maximum(np.ptp(m2.reshape(len(m2), -1), -1), 1e-300)
    return np.maximum(r1 / rng1, r2 / rng2)


def verified(m1: np.ndarray, m2: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """bool [G]: the pair is an equilibrium, checked with numpy independently of the solver: both
    strategies are finite distributions (entries >= -DIST_TOL, sums within DIST_TOL of 1) and the
    relative Nash gap is <= NASH_TOL."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    finite = np.isfinite(x).all(-1) & np.isfinite(y).all(-1)
    dist = finite & (x >= -DIST_TOL).all(-1) & (y >= -DIST_TOL).all(-1)
    dist &= (np.abs(x.sum(-1) - 1) <= DIST_TOL) & (np.abs(y.sum(-1) - 1) <= DIST_TOL)
    with np.errstate(invalid="ignore"):
        return dist & (relative_gap(m1, m2, x, y) <= NASH_TOL)


def time_ours(m1, m2, repeats: int, **kw) -> tuple[float, float, float]:
    """(best games/s, median games/s, verified fraction) of solve_bimatrix on the batch."""
    solve_bimatrix(m1[: min(len(m1), 64)], m2[: min(len(m2), 64)], **kw)  # warm-up
    times = []
    sol = None
    for _ in range(repeats):
        t = time.perf_counter()
        sol = solve_bimatrix(m1, m2, **kw)
        times.append(time.perf_counter() - t)
    ok = verified(
        m1.double().numpy(), m2.double().numpy(), sol.pi1.double().numpy(), sol.pi2.double().numpy()
    )
    assert np.array_equal(ok, sol.converged.numpy()), "converged flag disagrees"
    return len(m1) / min(times), len(m1) / float(np.median(times)), float(ok.mean())


def time_quantecon(m1, m2, n: int, repeats: int) -> tuple[float, float, float]:
    """(games/s prebuilt, games/s incl. NormalFormGame construction, verified fraction).

    Best of ``repeats`` loops, like ours.
    """
    import quantecon.game_theory as gt

    a1, b1 = m1[:n].double().numpy(), m2[:n].double().numpy()
    b1t = np.ascontiguousarray(b1.transpose(0, 2, 1))
    gt.lemke_howson(gt.NormalFormGame((gt.Player(a1[0]), gt.Player(b1t[0]))))  # JIT warm-up
    build = solve = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        games = [gt.NormalFormGame((gt.Player(a1[i]), gt.Player(b1t[i]))) for i in range(n)]
        build = min(build, time.perf_counter() - t)
        t = time.perf_counter()
        out = [gt.lemke_howson(g, init_pivot=0) for g in games]
        solve = min(solve, time.perf_counter() - t)
    x = np.stack([o[0] for o in out])
    y = np.stack([o[1] for o in out])
    ok = verified(a1, b1, x, y)
    return n / solve, n / (solve + build), float(ok.mean())


class _Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise _Timeout


def time_nashpy(m1, m2, n: int, timeout: float) -> dict:
    import nashpy

    signal.signal(signal.SIGALRM, _alarm)
    hangs = invalid = 0
    spent = 0.0
    returned = 0
    for i in range(n):
        a, b = m1[i].double().numpy(), m2[i].double().numpy()
        t = time.perf_counter()
        try:
            signal.setitimer(signal.ITIMER_REAL, timeout)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                x, y = nashpy.Game(a, b).lemke_howson(initial_dropped_label=0)
            signal.setitimer(signal.ITIMER_REAL, 0)
        except _Timeout:
            hangs += 1
            continue
        except Exception:  # nashpy raised: an invalid result
            signal.setitimer(signal.ITIMER_REAL, 0)
            invalid += 1
            continue
        spent += time.perf_counter() - t
        returned += 1
        x, y = np.asarray(x, float), np.asarray(y, float)
        good = (
            x.shape == (a.shape[0],)
            and y.shape == (a.shape[1],)
            and bool(verified(a[None], b[None], x[None], y[None])[0])
        )
        invalid += not good
    return {
        "games": n,
        "hangs": hangs,
        "invalid": invalid,
        "rate": returned / spent if spent > 0 else float("nan"),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke run: small batches, few games")
    p.add_argument("--batches", type=int, nargs="+", default=[1, 256, 4096, 65536])
    p.add_argument("--actions", type=int, nargs="+", default=[5, 15, 30])
    p.add_argument("--repeats", type=int, default=5, help="timed calls per cell (batch <= 4096)")
    p.add_argument("--qe-games", type=int, default=2000, help="games in the QuantEcon loop")
    p.add_argument("--nashpy-games", type=int, default=100)
    p.add_argument("--nashpy-actions", type=int, nargs="+", default=[15])
    p.add_argument("--nashpy-timeout", type=float, default=1.0, help="seconds per game")
    p.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch.set_num_threads; the numba kernels follow it for calls of at least "
        "marl_manip.nash.numba_backend.PARALLEL_MIN_GAMES games (default 1: serial, as "
        "QuantEcon's loop)",
    )
    p.add_argument("--torch-backend-max-batch", type=int, default=4096)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    p.add_argument(
        "--name",
        default=None,
        help="results file name (default nash_throughput, nash_throughput_<N>threads for "
        "--torch-threads N > 1)",
    )
    args = p.parse_args()
    if args.name is None:
        suffix = f"_{args.torch_threads}threads" if args.torch_threads > 1 else ""
        args.name = f"nash_throughput{suffix}"
    if args.quick:
        args.batches, args.actions, args.nashpy_actions = [1, 256], [5, 15], [5]
        args.repeats, args.qe_games, args.nashpy_games = 1, 200, 10
        args.torch_backend_max_batch = 256
    torch.set_num_threads(args.torch_threads)
    try:
        from marl_manip.nash import numba_backend

        threads = numba_backend.launch_threads(max(args.batches))
        kernels = (
            "serial"
            if threads == 1
            else (
                f"parallel on {threads} threads for batches >= {numba_backend.PARALLEL_MIN_GAMES}"
            )
        )
    except ImportError:
        kernels = "numba missing (torch backend)"
    start = time.perf_counter()
    rows, nashpy_rows = [], []
    print(HEADER, flush=True)  # every cell as it is measured; the file's table follows
    for kind in KINDS:
        for a in args.actions:
            m1, m2 = make_games(kind, max(args.batches), a, args.seed + a)
            qe_pre, qe_build, qe_ok = time_quantecon(
                m1, m2, min(args.qe_games, len(m1)), args.repeats
            )
            # QuantEcon's numba code can start numba's OpenMP layer, which resets the process's
            # OpenMP thread count (torch's, which our kernels follow): set it again.
            torch.set_num_threads(args.torch_threads)
            for batch in args.batches:
                b1, b2 = m1[:batch], m2[:batch]
                reps = args.repeats if batch <= 4096 else 1
                rate, med, ok = time_ours(b1, b2, reps)
                row = {"kind": kind, "actions": a, "batch": batch, "ours_best": rate}
                row.update({"ours_median": med, "verified": ok, "torch_backend": None})
                if batch <= args.torch_backend_max_batch:
                    t_rate, _, t_ok = time_ours(b1, b2, reps, backend="torch")
                    assert t_ok == ok, "torch backend verified a different fraction"
                    row["torch_backend"] = t_rate
                lh_rate, _, lh_ok = time_ours(b1, b2, reps, method="lemke_howson")
                row.update({"lh_only": lh_rate, "lh_only_verified": lh_ok})
                row.update({"qe_prebuilt": qe_pre, "qe_build": qe_build, "qe_verified": qe_ok})
                row.update({"ratio_prebuilt": rate / qe_pre, "ratio_build": rate / qe_build})
                rows.append(row)
                print(render_row(row), flush=True)
            nashpy_here = a in args.nashpy_actions and kind != "near_team_f32"
            if nashpy_here and args.nashpy_games > 0:  # the first games of the set
                r = time_nashpy(m1, m2, min(args.nashpy_games, len(m1)), args.nashpy_timeout)
                nashpy_rows.append({"kind": kind, "actions": a, **r})
    settings = {
        "torch_threads": args.torch_threads,
        "numba_bimatrix": kernels,
        "nash_tol": NASH_TOL,
        "dist_tol": DIST_TOL,
        "repeats": args.repeats,
        "qe_games": args.qe_games,
        "nashpy_timeout_s": args.nashpy_timeout,
        "seed": args.seed,
        "quick": args.quick,
        "wall_time_s": round(time.perf_counter() - start, 1),
    }
    path = write_results(
        args.name,
        {"rows": rows, "nashpy": nashpy_rows},
        out_dir=args.out_dir,
        settings=settings,
    )
    print()
    print(render(read_results(path)))
    print(f"wrote {path}")


HEADER = (
    "| games | A | batch | ours g/s best (median) | verified | ours/torch g/s | LH only g/s "
    "| QE prebuilt g/s | QE +build g/s | QE verified | ours / QE prebuilt | ours / QE +build |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def render_row(r: dict) -> str:
    t_cell = "–" if r["torch_backend"] is None else f"{r['torch_backend']:,.0f}"
    return (
        f"| {r['kind']} | {r['actions']} | {r['batch']} | {r['ours_best']:,.0f} "
        f"({r['ours_median']:,.0f}) | {r['verified']:.2%} | {t_cell} "
        f"| {r['lh_only']:,.0f} ({r['lh_only_verified']:.0%}) | {r['qe_prebuilt']:,.0f} "
        f"| {r['qe_build']:,.0f} | {r['qe_verified']:.2%} | {r['ratio_prebuilt']:.1f}× "
        f"| {r['ratio_build']:.1f}× |"
    )


def render(payload: dict) -> str:
    """The markdown tables of a ``nash_throughput`` results file (what BENCHMARKS.md shows): per
    game set and size, our rate at each batch and its ratio to QuantEcon's prebuilt loop; every
    other measured column stays in the file (``render_row``)."""
    st, res = payload["settings"], payload["results"]
    lines = [
        f"nash_throughput: {payload['machine']['cpu']}, torch {payload['machine']['torch']} "
        f"({st['torch_threads']} threads), numba kernels {st['numba_bimatrix']}, "
        f"tol {st['nash_tol']}, dist tol {st['dist_tol']}",
        "",
    ]
    batches = sorted({r["batch"] for r in res["rows"]})
    cells: dict[tuple, list[dict]] = {}
    for r in res["rows"]:
        cells.setdefault((r["kind"], r["actions"]), []).append(r)
    lines += [
        "| games | A | QE prebuilt g/s | "
        + " | ".join(f"ours g/s at {b} (× QE)" for b in batches)
        + " | verified, ours / QE |",
        "|---|---|---|" + "---|" * len(batches) + "---|",
    ]
    for (kind, a), rs in cells.items():
        by_batch = {r["batch"]: r for r in rs}
        rates = " | ".join(
            f"{by_batch[b]['ours_best']:,.0f} ({by_batch[b]['ratio_prebuilt']:.1f}×)"
            if b in by_batch
            else "–"
            for b in batches
        )
        ours, qe = min(r["verified"] for r in rs), min(r["qe_verified"] for r in rs)
        lines.append(
            f"| {kind} | {a} | {rs[0]['qe_prebuilt']:,.0f} | {rates} | {ours:.2%} / {qe:.2%} |"
        )
    nashpy = [r for r in res["nashpy"] if r["games"] > 0]
    if nashpy:
        lines += [
            "",
            "nashpy's lemke_howson on the first games of a set: "
            + "; ".join(
                f"{r['kind']} A={r['actions']}: {r['hangs']} of {r['games']} hang past "
                f"{st['nashpy_timeout_s']:g} s, {r['invalid']} invalid, {r['rate']:,.0f} g/s"
                for r in nashpy
            )
            + ".",
        ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
