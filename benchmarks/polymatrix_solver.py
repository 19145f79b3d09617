"""solve_polymatrix on the learner's stage games: cost per call and how many games it verifies.

Run::

    python benchmarks/polymatrix_solver.py              # N = 3, 4 and 6, 15 repeats per setting
    python benchmarks/polymatrix_solver.py --runs runs/scaling   # also on trained networks' games
    python benchmarks/polymatrix_solver.py --algos gt_rl:pairwise gt_rl:pairwise_dense  # both nets
    python benchmarks/polymatrix_solver.py --quick      # N = 4, batch 32, 3 repeats (tests)

Writes ``benchmarks/results/polymatrix_solver.json`` (``--out-dir``/``--name`` to change) through
``results_io.write_results`` and prints the BENCHMARKS.md table rendered from it (:func:`render`;
``--table FILE`` renders a file).

The games (``games`` in a row) of each ``--algos`` cell of ``benchmarks/scaling.py`` (``algo`` in
a row; default ``gt_rl:pairwise``, the learner's rank-1 pair tables; ``gt_rl:pairwise_dense`` its
free ``A x A`` tables), in float32 as the learner passes them:

- ``"init"``: the ``--batch`` next-state stage games of the first learner batch that
  ``benchmarks/scaling.py`` times, i.e. that cell's target network at initialisation
  (seed 0) on transitions of the N-Sawyer kinematic task under its own exploration policy:
  learner-like at the start of learning only.
- ``"trained"`` (with ``--runs DIR``): the target network of that cell's finished run,
  ``DIR/<cell>_n<N>_s0_e<E>/checkpoint.pt`` (the largest budget found), on ``--batch``
  next observations drawn (seeded) from the filled part of that run's replay buffer: the games
  the learner solves at the end of learning.

Each setting ``(backend, random_starts, br_rounds, max_iter)`` solves one batch in one call,
repeated ``--repeats`` times with the settings interleaved; ``cpu_ms`` is the median CPU time
(``time.thread_time``, torch on one thread: load from other processes does not count), ``wall_ms``
the median wall time. ``pure_frac`` / ``converged_frac``: verified pure equilibria / games whose
returned profile passes the Nash-gap check (``NASH_TOL``); ``gap_mean``: the mean Nash gap in
reward units; ``value_diff_mean``: the mean absolute difference of the returned values (the
learner's bootstrap) from those of :data:`REFERENCE`, the most thorough setting; ``value_scale``:
the mean absolute reference value. ``agree_with_torch``: share of games where the profile equals
the torch backend's of the same setting (the numba search runs in float64 on the raw payoffs,
torch in the input dtype on normalised ones, so float32 near-ties can resolve differently).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402
from scaling import cell_overrides, find_run, replay_batch  # noqa: E402

from marl_manip.envs import CooperativeCarryEnv  # noqa: E402
from marl_manip.nash import solve_polymatrix  # noqa: E402
from marl_manip.nash.tolerances import POLYMATRIX_BR_ROUNDS  # noqa: E402
from marl_manip.trainers.algorithms import build_algorithm  # noqa: E402
from marl_manip.trainers.checkpoint import load_checkpoint  # noqa: E402
from marl_manip.trainers.config import AlgoConfig, load_config, merge_config  # noqa: E402

#: The learner's search (``algo.polymatrix_random_starts``, ``algo.polymatrix_max_iter``).
LEARNER = (
    AlgoConfig.polymatrix_random_starts,
    POLYMATRIX_BR_ROUNDS,
    AlgoConfig.polymatrix_max_iter,
)
#: The setting whose values the others are compared with (``value_diff_mean``).
REFERENCE = ("numba", 16, 20, 1000)
#: (backend, random_starts, br_rounds, max_iter); the first two are the learner's setting on each
#: backend, the third the learner's setting before (8 starts, 100 iterations).
SETTINGS = tuple(
    dict.fromkeys(
        (
            ("torch", *LEARNER),
            ("numba", *LEARNER),
            ("numba", 8, 10, 100),
            ("numba", 0, 10, LEARNER[2]),
            ("numba", LEARNER[0], 10, 20),
            REFERENCE,
        )
    )
)


def learner_games(algo: str, n: int, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(utility [batch, N, A], pairwise [batch, N, N, A, A])`` of the first learner batch."""
    torch.manual_seed(0)
    cfg = load_config(cell_overrides(algo, n, 0))
    env = CooperativeCarryEnv(num_envs=batch, seed=0, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    data = env.rollout(1, alg.policy, break_when_any_done=False)[:, 0]
    env.close()
    loss = alg.loss
    with torch.no_grad():
        return loss._payoffs(data["next"].clone(), target=True)


def trained_run(runs: Path, algo: str, n: int) -> Path | None:
    """The seed-0 run of cell ``algo`` with ``n`` arms in ``runs`` with a checkpoint and the
    largest budget."""
    return find_run(runs, algo, n, 0, needs="checkpoint.pt")


def trained_games(run_dir: Path, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The stage games of a trained run's target network on ``batch`` replayed next states
    (:func:`scaling.replay_batch`)."""
    state = load_checkpoint(run_dir / "checkpoint.pt")
    cfg = merge_config(state["config"])  # the run's own network and task
    env = CooperativeCarryEnv(num_envs=1, seed=0, **cfg.carry_kwargs())
    loss = build_algorithm(cfg, env).loss
    env.close()
    loss.load_state_dict(state["loss"])
    with torch.no_grad():
        return loss._payoffs(replay_batch(state, batch)["next"], target=True)


def measure(utility: torch.Tensor, pairwise: torch.Tensor, repeats: int) -> list[dict]:
    """One row per setting of :data:`SETTINGS` on the games ``utility``, ``pairwise``."""
    calls = {}
    for backend, starts, rounds, iters in SETTINGS:
        calls[(backend, starts, rounds, iters)] = lambda b=backend, s=starts, r=rounds, i=iters: (
            solve_polymatrix(utility, pairwise, backend=b, random_starts=s, br_rounds=r, max_iter=i)
        )
    times = {key: ([], []) for key in calls}
    solutions = {key: call() for key, call in calls.items()}  # also compiles the kernels
    for _ in range(repeats):
        for key, call in calls.items():
            wall, cpu = time.perf_counter(), time.thread_time()
            call()
            times[key][0].append(1e3 * (time.perf_counter() - wall))
            times[key][1].append(1e3 * (time.thread_time() - cpu))
    reference = solutions[REFERENCE].values.double()
    rows = []
    for key, sol in solutions.items():
        backend, starts, rounds, iters = key
        ref = solutions.get(("torch", starts, rounds, iters)) if backend != "torch" else None
        row = {
            "n_agents": utility.shape[-2],
            "batch": utility.shape[0],
            "backend": backend,
            "random_starts": starts,
            "br_rounds": rounds,
            "max_iter": iters,
            "wall_ms": statistics.median(times[key][0]),
            "cpu_ms": statistics.median(times[key][1]),
            "pure_frac": float(sol.pure.float().mean()),
            "converged_frac": float(sol.converged.float().mean()),
            "gap_mean": float(sol.nash_gap.double().mean()),
            "value_diff_mean": float((sol.values.double() - reference).abs().mean()),
            "value_scale": float(reference.abs().mean()),
        }
        if ref is not None:
            same = torch.isclose(sol.strategies, ref.strategies, atol=1e-5).all(-1).all(-1)
            row["agree_with_torch"] = float(same.float().mean())
        rows.append(row)
    return rows


def _group(row: dict) -> tuple[int, str, str]:
    """``(arms, games, algo)`` of a row; files before the trained games have only ``"init"``
    games, files before ``--algos`` only the ``gt_rl:pairwise`` cell (free pair tables then)."""
    return row["n_agents"], row.get("games", "init"), row.get("algo", "gt_rl:pairwise")


def render(rows: list[dict]) -> str:
    lines = [
        "| arms | games | algo | backend | random starts | BR rounds | FP iters | CPU ms / call "
        "| × learner's | pure | converged | mean gap | mean abs ΔV vs ref. | same as torch |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        _, games, algo = group = _group(r)
        base = next(  # the learner's setting on the numba backend, same N, games and cell
            b["cpu_ms"] for b in rows if _group(b) == group and b["backend"] == "numba"
        )
        agree, diff = r.get("agree_with_torch"), r.get("value_diff_mean")
        lines.append(
            f"| {r['n_agents']} | {games} | {algo} | {r['backend']} | {r['random_starts']} "
            f"| {r['br_rounds']} | {r['max_iter']} | {r['cpu_ms']:.1f} | {r['cpu_ms'] / base:.2f} "
            f"| {r['pure_frac']:.3f} | {r['converged_frac']:.3f} | {r['gap_mean']:.4f} "
            f"| {'–' if diff is None else f'{diff:.4f}'} "
            f"| {'–' if agree is None else f'{agree:.3f}'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arms", type=int, nargs="+")
    parser.add_argument("--batch", type=int)
    parser.add_argument("--repeats", type=int)
    parser.add_argument("--runs", help="also solve the games of the trained runs found here")
    parser.add_argument(
        "--algos",
        nargs="+",
        default=["gt_rl:pairwise"],
        choices=["gt_rl:pairwise", "gt_rl:pairwise_dense", "gt_rl:pairwise_shared"],
        help="whose stage games (scaling.py cells)",
    )
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out-dir", default=None)
    parser.add_argument("--name", default="polymatrix_solver")
    parser.add_argument("--table", metavar="RESULTS", help="print the table of a results file")
    args = parser.parse_args(argv)
    if args.table:
        print(render(read_results(args.table)["results"]))
        return Path(args.table)
    arms = args.arms or ([4] if args.quick else [3, 4, 6])
    batch = args.batch or (32 if args.quick else 256)
    repeats = args.repeats or (3 if args.quick else 15)
    torch.set_num_threads(1)
    rows = []
    for n in arms:
        for algo in args.algos:
            games = learner_games(algo, n, batch)
            rows += [{"games": "init", "algo": algo, **r} for r in measure(*games, repeats)]
            run_dir = trained_run(Path(args.runs), algo, n) if args.runs else None
            if run_dir is not None:
                games = trained_games(run_dir, batch)
                rows += [
                    {"games": "trained", "algo": algo, "run_dir": str(run_dir), **r}
                    for r in measure(*games, repeats)
                ]
    path = write_results(
        args.name,
        rows,
        out_dir=args.out_dir,
        settings={
            "arms": arms,
            "batch": batch,
            "repeats": repeats,
            "torch_threads": 1,
            "runs": args.runs,
            "algos": args.algos,
        },
    )
    print(render(rows))
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
