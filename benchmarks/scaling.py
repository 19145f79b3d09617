"""How the learners scale with the number of arms: learner cost per update, and learning runs.

    python benchmarks/scaling.py [--arms 2 3 4 6] [--algos da_rl da_rl:shared gt_rl:pairwise ...]
        [--seeds 0 1 2] [--episodes 5000] [--train] [--runs runs/scaling] [--quick] [--out-dir DIR]
        [--name scaling]

Two parts, both written to ``<out-dir>/scaling.json`` (default ``benchmarks/results``) by
``write_results``:

- **Learner cost**, measured here for every (algo, N) cell: each learner is built on N Sawyers
  (kinematic, default task), fed the same ``--batch`` transitions of that task, and timed for
  ``--updates`` updates (forward, backward, Adam), the algorithms interleaved update by update (in a
  seeded random order each round, so that no learner always follows the same one) so
  that a machine whose load drifts slows all of them alike. ``learner_ms`` is the median wall
  time, ``learner_ratio_vs_da_rl`` its ratio to DA-RL's median at the same N in the same process;
  ``learner_cpu_ms`` and ``learner_cpu_ratio_vs_da_rl`` the same for the process's CPU time
  (``time.thread_time``; torch runs on one thread here). On a loaded machine the wall times also
  hold the waits for a core, which are about the same for every update and compress the wall
  ratios towards 1; the CPU ratios do not have that bias. ``--name`` names the results file
  (default ``scaling``; e.g. ``learner_cost`` for a cost-only run that leaves ``scaling.json``
  alone).
  GT-RL's representations: ``gt_rl:full`` (joint table, ``15^N`` entries per agent; refused by the
  trainer beyond ``FULL_MAX_JOINT_ACTIONS = 1024``, i.e. from 3 arms, the refusal recorded),
  ``gt_rl:pairwise`` (``algo.joint_q=pairwise``, rank-1 pair tables: ``ALGO_OPTIONS["gt_rl"]``'s
  ``pairwise_rank``) and ``gt_rl:pairwise_dense`` (the same with free ``A x A`` pair tables,
  ``algo.pairwise_rank=null``). ``da_rl:shared`` and ``gt_rl:pairwise_shared``: DA-RL and GT-RL
  pairwise with one network for all robots (``algo.share_params=true``; the default of both is
  one per robot); ``vdn:per_robot`` and ``qmix:per_robot`` the mixers' agents with one network per
  robot (``algo.share_params=false``; their default is one shared network).
- **Learning runs**: a cell (algo, N, seed) is read from ``<runs>/<cell>_s<seed>_e<episodes>/``
  (``summary.json``, ``eval.csv``) where a ``marl-manip train`` run left one (the largest budget
  found is used and reported, with its directory); with ``--train`` a missing ``--episodes`` run
  is made first, in its own process (so its peak RSS is its own), by ``marl-manip train`` with
  :func:`cell_overrides`. A cell without a run is reported as ``"trained": false``: nothing is
  filled in for it.

``--replay RUN_DIR`` (with ``--arms`` the run's N): the learner costs on a batch drawn from that
finished run's replay buffer, the run's own learner rebuilt from its checkpoint (e.g. a trained
GT-RL pairwise network, whose stage games are those of late learning) and the others from
initialisation; the rows say ``replay_run`` and ``from_checkpoint``.

``--quick`` (for tests): N in {2, 3}, batch 16, 3 updates, no runs, unless overridden.
Writes ``docs/scaling.png`` unless ``--no-plot``; ``--table FILE`` prints the BENCHMARKS.md table of
a results file (a line per cell and seed), ``--summary FILE`` its summary (a line per cell, medians
over the seeds), ``--grid FILE`` the summary's main columns as one line per algo and a column per N.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from marl_manip.envs import CooperativeCarryEnv  # noqa: E402
from marl_manip.trainers.algorithms import build_algorithm, make_optimizer  # noqa: E402
from marl_manip.trainers.checkpoint import load_checkpoint  # noqa: E402
from marl_manip.trainers.config import load_config, merge_config  # noqa: E402
from marl_manip.trainers.run_logger import (  # noqa: E402
    first_episode_reaching,
    lowest_after_reaching,
    read_csv,
)

ALGOS = (
    "da_rl",
    "da_rl:shared",
    "gt_rl:full",
    "gt_rl:pairwise",
    "gt_rl:pairwise_dense",
    "gt_rl:pairwise_shared",
    "vdn",
    "vdn:per_robot",
    "qmix",
    "qmix:per_robot",
)
# algo:VARIANT -> the overrides it stands for: GT-RL's representations (pairwise: with the
# default algo.pairwise_rank; pairwise_dense: free A x A pair tables), DA-RL / GT-RL pairwise
# with one network shared by the robots (their default is one network per robot),
# and VDN / QMIX with one network per robot (their default is one shared network).
VARIANTS = {
    "full": ("algo.joint_q=full",),
    "pairwise": ("algo.joint_q=pairwise",),
    "pairwise_dense": ("algo.joint_q=pairwise", "algo.pairwise_rank=null"),
    "shared": ("algo.share_params=true",),
    "pairwise_shared": ("algo.joint_q=pairwise", "algo.share_params=true"),
    "per_robot": ("algo.share_params=false",),
}
ENV_FOR_ARMS = {2: "sawyer2_kinematic", 3: "sawyer3_kinematic"}


def cell_overrides(algo: str, n: int, seed: int) -> list[str]:
    """The ``marl-manip train`` overrides of one cell."""
    name, _, variant = algo.partition(":")
    env = ENV_FOR_ARMS.get(n, f"sawyer{n}_kinematic")
    out = [f"algo={name}", f"env={env}", f"env.n_agents={n}", f"seed={seed}"]
    return [*out, *(VARIANTS[variant] if variant else ())]


def cell_name(algo: str, n: int) -> str:
    return f"{algo.replace(':', '_')}_n{n}"


def replay_batch(state: dict, batch_size: int) -> TensorDict:
    """``batch_size`` transitions drawn (seeded) from the filled part of a checkpoint's replay."""
    storage = state["replay"]["_storage"]
    index = torch.randint(
        int(storage["_len"]), (batch_size,), generator=torch.Generator().manual_seed(0)
    )
    flat = storage["_storage"]  # {"next.agents.observation": [capacity, ...], ...}
    batch = TensorDict({key: value[index] for key, value in flat.items()}, [batch_size])
    return batch.unflatten_keys(".")


def run_algo(run_dir: Path, n: int) -> str | None:
    """The algo of a run directory named by :func:`cell_name` (``<cell>_s<seed>_e<episodes>``)."""
    return next((a for a in ALGOS if run_dir.name.startswith(f"{cell_name(a, n)}_s")), None)


def learner_costs(
    algos: list[str], n: int, batch_size: int, updates: int, replay: Path | None = None
) -> dict[str, dict]:
    """Per algo: median ms per update (interleaved), parameter count, the loss of the first
    (untimed) update, or the refusal.

    ``replay``: a finished run's directory: the learners are fed ``batch_size`` transitions drawn
    from its checkpoint's replay buffer instead of the task's first batch, and the learner of that
    run's algo is rebuilt from the checkpoint's config and (trained) loss state; the others start
    from initialisation.
    """
    torch.manual_seed(0)
    learners, rows = {}, {}
    # One task and one set of transitions for every learner (the algos differ only in algo.*).
    env = CooperativeCarryEnv(
        num_envs=batch_size, seed=0, **load_config(cell_overrides("da_rl", n, 0)).carry_kwargs()
    )
    state = load_checkpoint(replay / "checkpoint.pt") if replay is not None else None
    batch = replay_batch(state, batch_size) if state is not None else None
    trained = run_algo(replay, n) if replay is not None else None
    for algo in algos:
        if algo == trained:
            cfg = merge_config(state["config"])
        else:
            cfg = load_config(cell_overrides(algo, n, 0))
        try:
            alg = build_algorithm(cfg, env)
        except ValueError as err:  # the full joint table refused
            rows[algo] = {"refused": str(err).splitlines()[0]}
            continue
        if algo == trained:
            alg.loss.load_state_dict(state["loss"])
        if batch is None:
            batch = env.rollout(1, alg.policy, break_when_any_done=False)[:, 0]  # [batch]
        optimizer = make_optimizer(alg.loss, cfg)  # the trainer's
        learners[algo] = (alg.loss, optimizer)
        rows[algo] = {
            "parameters": int(sum(p.numel() for p in alg.loss.parameters())),
            "times_ms": [],
            "cpu_times_ms": [],
        }
        if replay is not None:
            rows[algo] |= {"replay_run": str(replay), "from_checkpoint": algo == trained}
    env.close()
    # Each round runs every learner once, in a seeded random order: an update's time depends on
    # what ran just before it (the caches it finds), and a fixed order would give each learner
    # the same predecessor every round.
    order = torch.Generator().manual_seed(0)
    for i in range(updates + 1):  # the first round warms up and is not kept
        names = list(learners)
        for k in torch.randperm(len(names), generator=order).tolist():
            algo, (loss, optimizer) = names[k], learners[names[k]]
            start, cpu_start = time.perf_counter(), time.thread_time()
            out = loss(batch.clone())
            optimizer.zero_grad()
            out["loss"].backward()
            optimizer.step()
            if i:
                rows[algo]["times_ms"].append(1e3 * (time.perf_counter() - start))
                rows[algo]["cpu_times_ms"].append(1e3 * (time.thread_time() - cpu_start))
            else:
                rows[algo]["first_loss"] = float(out["loss"])
            if ("nash", "converged_frac") in out.keys(True, True):
                rows[algo]["nash_converged_frac"] = float(out["nash", "converged_frac"])
                rows[algo]["nash_pure_frac"] = float(out["nash", "pure_frac"])
    for algo in learners:
        rows[algo]["learner_ms"] = float(np.median(rows[algo].pop("times_ms")))
        rows[algo]["learner_cpu_ms"] = float(np.median(rows[algo].pop("cpu_times_ms")))
    base = rows.get("da_rl", {})
    for algo in learners:
        if base:
            rows[algo]["learner_ratio_vs_da_rl"] = rows[algo]["learner_ms"] / base["learner_ms"]
            rows[algo]["learner_cpu_ratio_vs_da_rl"] = (
                rows[algo]["learner_cpu_ms"] / base["learner_cpu_ms"]
            )
    return rows


def find_run(runs: Path, algo: str, n: int, seed: int, needs: str = "summary.json") -> Path | None:
    """The run of a cell with the largest budget among those holding ``needs`` (by default the
    ``summary.json`` of a finished run), if any."""
    found = []
    for path in runs.glob(f"{cell_name(algo, n)}_s{seed}_e*"):
        if (path / needs).exists():
            found.append((int(path.name.rsplit("_e", 1)[1]), path))
    return max(found)[1] if found else None


def train_command(algo: str, n: int, seed: int, episodes: int, run_dir: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "marl_manip.cli",
        "train",
        *cell_overrides(algo, n, seed),
        f"episodes={episodes}",
        "logger=csv",
        "logger.video=false",
        "progress=false",
        f"run_dir={run_dir}",
    ]


def run_row(run_dir: Path) -> dict:
    """What a finished ``marl-manip train`` run left: success, episodes to 80/90 % and the lowest
    evaluation from there on, RSS."""
    summary = json.loads((run_dir / "summary.json").read_text())
    evals = read_csv(run_dir / "eval.csv")
    return {
        "trained": True,
        "run_dir": str(run_dir),
        "episodes": summary["episodes"],
        "final_success": summary["final_success"],
        "best_success": max(r["success_ratio"] for r in evals),
        "episodes_to_80": first_episode_reaching(evals, 0.8),
        "episodes_to_90": first_episode_reaching(evals, 0.9),
        "lowest_after_80": lowest_after_reaching(evals, 0.8),
        "lowest_after_90": lowest_after_reaching(evals, 0.9),
        "wall_clock_s": round(summary["wall_clock_s"], 1),
        "peak_rss_mb": round(summary["peak_rss_mb"], 1),
    }


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arms", type=int, nargs="+")
    parser.add_argument("--algos", nargs="+", choices=ALGOS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=5000, help="budget of runs --train makes")
    parser.add_argument("--train", action="store_true", help="run the missing learning runs")
    parser.add_argument("--runs", default="runs/scaling")
    parser.add_argument("--batch", type=int, help="learner batch (default 256; quick 16)")
    parser.add_argument("--updates", type=int, help="timed updates (default 20; quick 3)")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out-dir", default=None)
    parser.add_argument("--name", default="scaling", help="results file name (without .json)")
    parser.add_argument(
        "--replay",
        metavar="RUN_DIR",
        help="time the learners on a batch from this run's replay, its algo from its checkpoint",
    )
    parser.add_argument("--no-plot", action="store_true")
    parser.add_argument("--table", metavar="RESULTS", help="print the table of a results file")
    parser.add_argument(
        "--summary", metavar="RESULTS", help="print the per-cell summary of a results file"
    )
    parser.add_argument(
        "--grid", metavar="RESULTS", help="print the per-algo, per-N grid of a results file"
    )
    args = parser.parse_args(argv)
    shown = args.table or args.summary or args.grid
    if shown:
        render = markdown_table if args.table else summary_table if args.summary else grid_table
        print(render(read_results(shown)["results"]))
        return Path(shown)
    arms = args.arms or ([2, 3] if args.quick else [2, 3, 4, 6])
    algos = args.algos or list(ALGOS)
    batch = args.batch or (16 if args.quick else 256)
    updates = args.updates or (3 if args.quick else 20)
    torch.set_num_threads(1)
    runs = Path(args.runs)
    replay = Path(args.replay) if args.replay else None
    if replay is not None:
        n_run = json.loads((replay / "config.json").read_text())["env"]["n_agents"]
        if arms != [n_run] or run_algo(replay, n_run) is None:
            parser.error(
                f"--replay {replay} is a run of {n_run} arms named {replay.name!r}; expected "
                f"--arms {n_run} and a directory named <algo cell>_s<seed>_e<episodes>"
            )

    rows = []
    for n in arms:
        costs = learner_costs(algos, n, batch, updates, replay)
        for algo in algos:
            for seed in args.seeds:
                row = {"algo": algo, "n_agents": n, "seed": seed, **costs[algo]}
                target = runs / f"{cell_name(algo, n)}_s{seed}_e{args.episodes}"
                run_dir = find_run(runs, algo, n, seed)
                if args.train and "refused" not in row and not (target / "summary.json").exists():
                    cmd = train_command(algo, n, seed, args.episodes, target)
                    proc = subprocess.run(cmd, capture_output=True, text=True)
                    if proc.returncode != 0:
                        row["train_error"] = (proc.stderr.strip().splitlines() or ["failed"])[-1]
                    else:
                        run_dir = target
                row.update(run_row(run_dir) if run_dir is not None else {"trained": False})
                rows.append(row)
                print(json.dumps(row), flush=True)
    path = write_results(
        args.name,
        rows,
        out_dir=args.out_dir,
        settings={
            "batch": batch,
            "updates": updates,
            "arms": arms,
            "algos": algos,
            "replay": args.replay,
        },
    )
    if not args.no_plot:
        _plot(rows, Path("docs/scaling.png"))
    print(markdown_table(rows))
    print(summary_table(rows))
    print(f"wrote {path}")
    return path


def markdown_table(rows: list[dict]) -> str:
    """The BENCHMARKS.md table of a results file's rows (one line per cell and seed)."""
    lines = [
        "| algo | arms | seed | learner ms / update | × DA-RL | CPU ms / update | × DA-RL (CPU) "
        "| params | episodes | final success | episodes to 80% / 90% | peak RSS MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "refused" in r:
            cost = f"refused: {r['refused'][:60]}… | – | – | – | –"
        else:
            ratio, cpu_ratio = r.get("learner_ratio_vs_da_rl"), r.get("learner_cpu_ratio_vs_da_rl")
            cpu = r.get("learner_cpu_ms")  # absent from files written before the CPU column
            cost = (
                f"{r['learner_ms']:.1f} | {'–' if ratio is None else f'{ratio:.1f}'} "
                f"| {'–' if cpu is None else f'{cpu:.1f}'} "
                f"| {'–' if cpu_ratio is None else f'{cpu_ratio:.1f}'} | {r['parameters']:,}"
            )
        if r.get("trained"):
            run = (
                f"{r['episodes']} | {r['final_success']:.2f} | "
                f"{r['episodes_to_80'] or 'never'} / {r['episodes_to_90'] or 'never'} "
                f"| {r['peak_rss_mb']:.0f}"
            )
        else:
            run = "not run | – | – | –"
        lines.append(f"| {r['algo']} | {r['n_agents']} | {r['seed']} | {cost} | {run} |")
    return "\n".join(lines)


def _median_episodes(values: list[int | None]) -> str:
    """The median of episodes-to-threshold over seeds, a run that never reached it counting as
    later than any that did ("never" when the median is such a run)."""
    median = float(np.median([math.inf if v is None else v for v in values]))
    return "never" if math.isinf(median) else f"{median:.0f}"


def _budgets(runs: list[dict]) -> str:
    """The episode budgets of runs (their directories' ``_e<E>`` suffix), e.g. ``"5,000"``."""
    budgets = sorted({int(r["run_dir"].rsplit("_e", 1)[1]) for r in runs})
    return "/".join(f"{b:,}" for b in budgets)


def summary_table(rows: list[dict]) -> str:
    """One line per cell (algo, N) over its seeds: learner cost, parameters, the runs' final
    success (min / median), how many runs' last evaluation is still >= 0.9, and the median
    episodes to 80% / 90%."""
    lines = [
        "| algo | arms | learner ms / update | × DA-RL | × DA-RL (CPU) | params | runs "
        "| final success min / median | last ≥ 0.9 | median episodes to 80% / 90% "
        "| peak RSS MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for algo, n in dict.fromkeys((r["algo"], r["n_agents"]) for r in rows):
        cell = [r for r in rows if (r["algo"], r["n_agents"]) == (algo, n)]
        first = cell[0]
        if "refused" in first:
            cost = "refused | – | – | –"
        else:
            ratio = first.get("learner_ratio_vs_da_rl")
            cpu_ratio = first.get("learner_cpu_ratio_vs_da_rl")
            cost = (
                f"{first['learner_ms']:.1f} | {'–' if ratio is None else f'{ratio:.1f}'} "
                f"| {'–' if cpu_ratio is None else f'{cpu_ratio:.1f}'} | {first['parameters']:,}"
            )
        ran = [r for r in cell if r.get("trained")]
        if ran:
            finals = [r["final_success"] for r in ran]
            held = sum(f >= 0.9 for f in finals)
            runs = (
                f"{len(ran)} × {_budgets(ran)} "
                f"| {min(finals):.2f} / {float(np.median(finals)):.2f} | {held}/{len(ran)} "
                f"| {_median_episodes([r['episodes_to_80'] for r in ran])} / "
                f"{_median_episodes([r['episodes_to_90'] for r in ran])} "
                f"| {max(r['peak_rss_mb'] for r in ran):.0f}"
            )
        else:
            runs = "0 | – | – | – | –"
        lines.append(f"| {algo} | {n} | {cost} | {runs} |")
    return "\n".join(lines)


def grid_table(rows: list[dict]) -> str:
    """One line per algo, a column per N: the cell's median episodes to 90%, how many of its runs'
    last evaluations are >= 0.9, and its learner update against DA-RL's (``refused`` where the
    trainer refuses the cell)."""
    arms = sorted({r["n_agents"] for r in rows})
    lines = [
        "| algo | " + " | ".join(f"{n} arms" for n in arms) + " |",
        "|---|" + "---|" * len(arms),
    ]
    for algo in dict.fromkeys(r["algo"] for r in rows):
        cells = []
        for n in arms:
            cell = [r for r in rows if (r["algo"], r["n_agents"]) == (algo, n)]
            ran = [r for r in cell if r.get("trained")]
            if not cell or "refused" in cell[0]:
                cells.append("refused" if cell else "–")
                continue
            ratio = cell[0].get("learner_ratio_vs_da_rl")
            cost = "–" if ratio is None else f"{ratio:.1f}×"
            if ran:
                held = sum(r["final_success"] >= 0.9 for r in ran)
                runs = f"{_median_episodes([r['episodes_to_90'] for r in ran])} · {held}/{len(ran)}"
            else:
                runs = "not run"
            cells.append(f"{runs} · {cost}")
        lines.append(f"| {algo} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.5), dpi=120)
    for algo in dict.fromkeys(r["algo"] for r in rows):
        timed = {
            r["n_agents"]: r["learner_ms"] for r in rows if r["algo"] == algo and "learner_ms" in r
        }
        ax2.plot(list(timed), list(timed.values()), "o-", label=algo)
        ran = [r for r in rows if r["algo"] == algo and r.get("trained")]
        if ran:
            ax1.plot(
                [r["n_agents"] for r in ran], [r["final_success"] for r in ran], "o", label=algo
            )
    ax1.set(xlabel="arms", ylabel="greedy success after budget", ylim=(-0.02, 1.02))
    ax2.set(xlabel="arms", ylabel="learner ms / update", yscale="log")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)


if __name__ == "__main__":
    main()
