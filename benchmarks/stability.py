"""Reach and hold: does a learner keep what it learns, over seeds?

    python benchmarks/stability.py [--cells NAME ...] [--variants NAME ...] [--seeds 0 1 ...]
    python benchmarks/stability.py --summary          # the table, from the results file alone
    python benchmarks/stability.py --summary --figures docs   # and docs/stability_<cell>.png
    python benchmarks/stability.py --quick --out-dir /tmp/stability   # smoke run (tiny)
    python benchmarks/stability.py --from-runs        # the file from finished runs, training none

A cell is a task and a budget (the targets' table: 2 Sawyers RS-1 and RS-2 for 3,000 episodes, 6
Sawyers for 5,000, ``sawyer2_dynamic`` for 1,500; two planar arms, the default suite's learning
test, and the same with tight tolerances); a variant
is an algorithm with the overrides under study. Each run is ``marl-manip train ... resume=true`` in
its own process (``--parallel`` at once; an interrupted study resumes its runs from their
checkpoints and skips finished ones), with a greedy evaluation of ``--eval-episodes`` fresh
episodes every ``--eval-every`` training episodes.

Per run: the first evaluation at the cell's reach threshold (0.9; RS-2 0.8), the lowest evaluation
from then to the end of the budget, and the last. A run *holds* when that lowest one stays at or
above the hold floor (0.8; RS-2 0.7). Per (cell, variant): the median episode of first reach (a run
that never reaches counts as the budget), how many runs hold, how many end at the threshold, and
the interquartile mean (IQM) over seeds of the last and of the lowest-after-reach evaluations with
95% bootstrap confidence intervals (Agarwal et al., NeurIPS 2021; one task per cell, so the
stratified bootstrap is the plain one over runs; 2,000 resamples, seeded).

Writes ``benchmarks/results/stability.json`` (``--out-dir``) through ``results_io.write_results``,
keeping the runs of cells and variants not rerun this time, and prints the table BENCHMARKS.md
shows, rendered from that file.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import RESULTS_DIR, read_results, write_results  # noqa: E402

from marl_manip.trainers.plotting import iqm_ci95, plot_figure, success_curve  # noqa: E402
from marl_manip.trainers.run_logger import (  # noqa: E402
    first_episode_reaching,
    lowest_after_reaching,
    read_csv,
)


@dataclass(frozen=True)
class Cell:
    overrides: tuple[str, ...]
    episodes: int
    reach: float = 0.9  # the first evaluation at this counts as reaching the target
    hold: float = 0.8  # a run holds while no later evaluation falls below this
    eval_every: int = 100  # training episodes between greedy evaluations
    eval_episodes: int = 100  # fresh episodes per evaluation


CELLS = {
    "sawyer2_rs1": Cell(("env=sawyer2_kinematic", "reward=rs1"), 3000),
    "sawyer2_rs2": Cell(("env=sawyer2_kinematic", "reward=rs2"), 3000, reach=0.8, hold=0.7),
    "sawyer6_rs1": Cell(("env=sawyer6_kinematic", "reward=rs1"), 5000),
    "sawyer2_dynamic_rs1": Cell(("env=sawyer2_dynamic", "env.physics_threads=1"), 1500),
    # two planar arms, the default tolerances (5 cm, 0.1 rad): the default suite's learning test
    "planar2": Cell(("env=planar2", "algo.eps_anneal_frames=15000"), 600, eval_every=50),
    # two planar arms, tight tolerances (3 cm L1, 0.05 rad), 32-episode evaluations
    "planar2_tight": Cell(
        ("env=planar2", "env.pos_tol=0.03", "env.ang_tol=0.05", "algo.eps_anneal_frames=15000"),
        400,
        eval_every=50,
        eval_episodes=32,
    ),
}
# The learner the defaults replaced: minibatches of 256 at a constant learning rate of 1e-3.
BATCH_256 = ("algo.batch_size=256", "algo.lr_end=null")
VARIANTS = {
    # the defaults: minibatches of 2048, the learning rate annealed 1e-3 -> 1e-4 over 40,000 frames
    "da_rl": ("algo=da_rl",),
    "gt_rl": ("algo=gt_rl",),
    # single changes to the defaults: the batch, the rate's floor and schedule, the target's rate,
    # the width, advantage learning, hysteresis, epsilon's schedule
    "da_rl:batch_4096": ("algo=da_rl", "algo.batch_size=4096"),
    "da_rl:lr_end_3e-5": ("algo=da_rl", "algo.lr_end=0.00003"),
    "da_rl:lr_end_3e-4": ("algo=da_rl", "algo.lr_end=0.0003"),
    "da_rl:lr_80k": ("algo=da_rl", "algo.lr_anneal_frames=80000"),
    "gt_rl:lr_80k": ("algo=gt_rl", "algo.lr_anneal_frames=80000"),
    "da_rl:tau_0.005": ("algo=da_rl", "algo.tau=0.005"),
    "da_rl:hidden_256": ("algo=da_rl", "algo.hidden=[256,256]"),
    "da_rl:al_0.5": ("algo=da_rl", "algo.advantage_learning=0.5"),
    "da_rl:hysteretic_0.5": ("algo=da_rl", "algo.hysteresis=0.5"),
    "da_rl:eps_20k": ("algo=da_rl", "algo.eps_anneal_frames=20000"),
    "da_rl:eps_80k": ("algo=da_rl", "algo.eps_anneal_frames=80000"),
    # the policy acts on the target network (a Polyak average of the online one, tau 0.01),
    # collecting and evaluated
    "da_rl:act_target": ("algo=da_rl", "algo.acting_network=target", "algo.eval_network=target"),
    # a shorter horizon: the discount at 0.9 instead of 0.95
    "da_rl:gamma_0.9": ("algo=da_rl", "algo.gamma=0.9"),
    # each hidden layer of the Q networks normalized before its ReLU (LayerNorm, no affine)
    "da_rl:layer_norm": ("algo=da_rl", "algo.layer_norm=true"),
    "gt_rl:layer_norm": ("algo=gt_rl", "algo.layer_norm=true"),
    # the defaults with the learning rate annealed with epsilon (the same on the Sawyer cells;
    # 15,000 frames instead of 40,000 on the planar ones)
    "da_rl:lr_with_eps": ("algo=da_rl", "algo.lr_anneal_frames=null"),
    "gt_rl:lr_with_eps": ("algo=gt_rl", "algo.lr_anneal_frames=null"),
    # the learner of 256 at a constant rate, and single changes to it (:b256_*)
    "da_rl:batch_256": ("algo=da_rl", *BATCH_256),
    "gt_rl:batch_256": ("algo=gt_rl", *BATCH_256),
    # four times the batch, at a constant rate and annealed
    "da_rl:batch_1024": ("algo=da_rl", "algo.batch_size=1024", "algo.lr_end=null"),
    "gt_rl:batch_1024": ("algo=gt_rl", "algo.batch_size=1024", "algo.lr_end=null"),
    "da_rl:batch_1024_lr_decay": ("algo=da_rl", "algo.batch_size=1024"),
    # a constant, lower learning rate
    "da_rl:b256_lr_3e-4": ("algo=da_rl", *BATCH_256, "algo.lr=0.0003"),
    # Adam's epsilon at 1e-4 instead of 1e-8: steps that shrink with the gradients
    "da_rl:b256_adam_eps_1e-4": ("algo=da_rl", *BATCH_256, "algo.adam_eps=0.0001"),
    # epsilon annealed over 20,000 frames instead of 40,000
    "da_rl:b256_eps_20k": ("algo=da_rl", *BATCH_256, "algo.eps_anneal_frames=20000"),
    # dueling per-robot Q networks (a state value plus mean-centred advantages)
    "da_rl:b256_dueling": ("algo=da_rl", *BATCH_256, "algo.dueling=true"),
    # advantage learning: the taken action's target lowered by 0.9 times its action gap
    "da_rl:b256_al_0.9": ("algo=da_rl", *BATCH_256, "algo.advantage_learning=0.9"),
    # the policy acts on the target network (a Polyak average of the online one), collecting and
    # evaluated
    "da_rl:b256_act_target": (
        "algo=da_rl",
        *BATCH_256,
        "algo.acting_network=target",
        "algo.eval_network=target",
    ),
    "gt_rl:b256_act_target": (
        "algo=gt_rl",
        *BATCH_256,
        "algo.acting_network=target",
        "algo.eval_network=target",
    ),
    # collecting on the online network, evaluated (and kept as best.pt) on the target network
    "da_rl:b256_eval_target": ("algo=da_rl", *BATCH_256, "algo.eval_network=target"),
    "gt_rl:b256_eval_target": ("algo=gt_rl", *BATCH_256, "algo.eval_network=target"),
}
QUICK = ("env.num_envs=4", "env.horizon=20", "collector.frames_per_batch=40")
QUICK += ("collector.init_random_frames=40", "algo.batch_size=32", "algo.hidden=[16,16]")


def run_dir(root: Path, cell: str, variant: str, seed: int) -> Path:
    return root / cell / variant / f"s{seed}"


def train_command(cell: Cell, variant: str, seed: int, out: Path) -> list[str]:
    """The ``marl-manip train`` command of one run (resumable)."""
    return [
        sys.executable,
        "-m",
        "marl_manip.cli",
        "train",
        *cell.overrides,
        *VARIANTS[variant],
        f"seed={seed}",
        f"episodes={cell.episodes}",
        f"eval_every_episodes={cell.eval_every}",
        f"eval_episodes={cell.eval_episodes}",
        f"checkpoint_every_episodes={max(cell.eval_every, 100)}",
        "logger=csv",
        "logger.video=false",
        "progress=false",
        f"run_dir={out}",
        "resume=true",
    ]


def run_record(cell: Cell, out: Path) -> dict:
    """One finished run's reach, hold and end (from its ``eval.csv`` and ``summary.json``)."""
    evals = read_csv(out / "eval.csv")
    first = first_episode_reaching(evals, cell.reach)
    lowest = lowest_after_reaching(evals, cell.reach)
    summary = json.loads((out / "summary.json").read_text())
    return {
        "first_reach": first,
        "lowest_after": lowest,
        "last": evals[-1]["success_ratio"],
        "holds": lowest is not None and lowest >= cell.hold,
        "curve": [[r["episode"], r["success_ratio"]] for r in evals],
        "wall_clock_s": round(summary["wall_clock_s"], 1),
    }


def train_run(cmd: list[str], out: Path, cell: Cell) -> dict:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 or not (out / "summary.json").is_file():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:]
        return {"error": proc.returncode, "message": tail}
    return run_record(cell, out)


def iqm_ci(values: list[float]) -> tuple[float, float, float]:
    """IQM and its 95% percentile-bootstrap interval over runs (seeded: the same file, the same
    interval)."""
    return tuple(float(x) for x in iqm_ci95(np.asarray(values, dtype=float)))


def summarize(cell: Cell, runs: list[dict]) -> dict:
    """One (cell, variant) row over its seeds."""
    done = [r for r in runs if "error" not in r]
    if not done:
        return {"runs": 0}
    reach = [r["first_reach"] if r["first_reach"] is not None else cell.episodes for r in done]
    lowest = [r["lowest_after"] if r["lowest_after"] is not None else 0.0 for r in done]
    last = [r["last"] for r in done]
    return {
        "runs": len(done),
        "reached": sum(r["first_reach"] is not None for r in done),
        "median_first_reach": float(np.median(reach)),
        "holds": sum(r["holds"] for r in done),
        "end_at_reach": sum(x >= cell.reach for x in last),
        "iqm_last": iqm_ci(last),
        "iqm_lowest_after": iqm_ci(lowest),
        "median_wall_clock_s": float(np.median([r["wall_clock_s"] for r in done])),
    }


# The variants whose runs the per-seed table lists (the others: their summary row only).
PER_SEED = ("da_rl", "gt_rl", "da_rl:batch_256", "gt_rl:batch_256")


def render(payload: dict) -> str:
    """The BENCHMARKS.md table (one row per cell and variant) and the per-seed table of the
    :data:`PER_SEED` variants."""
    lines = [
        "| cell | variant | budget | runs | median first reach | hold | end | IQM last [95% CI] "
        "| IQM lowest after reach [95% CI] | wall clock / run (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    per_seed = [
        "| cell | variant | seeds | first reach (episode) | lowest after reach | last |",
        "|---|---|---|---|---|---|",
    ]
    for cell_name, variants in payload["results"].items():
        cell = payload["cells"][cell_name]
        for variant, block in variants.items():
            s = block["summary"]
            if not s.get("runs"):
                continue
            last, low = s["iqm_last"], s["iqm_lowest_after"]
            lines.append(
                f"| {cell_name} | {variant} | {cell['episodes']:,} | {s['runs']} | "
                f"{s['median_first_reach']:,.0f} (reach {cell['reach']}) | "
                f"{s['holds']}/{s['runs']} (>= {cell['hold']}) | {s['end_at_reach']}/{s['runs']} | "
                f"{last[0]:.2f} [{last[1]:.2f}, {last[2]:.2f}] | "
                f"{low[0]:.2f} [{low[1]:.2f}, {low[2]:.2f}] | {s['median_wall_clock_s']:.0f} |"
            )
            if variant not in PER_SEED:
                continue
            runs = sorted(block["runs"].items(), key=lambda kv: int(kv[0]))
            done = [r for _, r in runs if "error" not in r]
            first = ", ".join(
                "never" if r["first_reach"] is None else str(r["first_reach"]) for r in done
            )
            lowest = ", ".join(
                "-" if r["lowest_after"] is None else f"{r['lowest_after']:.2f}" for r in done
            )
            ends = ", ".join(f"{r['last']:.2f}" for r in done)
            seeds = ", ".join(seed for seed, r in runs if "error" not in r)
            per_seed.append(f"| {cell_name} | {variant} | {seeds} | {first} | {lowest} | {ends} |")
    return "\n".join(lines) + "\n\n" + "\n".join(per_seed)


def plot(payload: dict, out_dir: Path) -> list[Path]:
    """``stability_<cell>.png`` per cell: the success ratio over training of each
    :data:`PER_SEED` variant, the IQM over its seeds with a 95% bootstrap band (Figure 3's
    statistic)."""
    paths = []
    for cell_name, variants in payload["results"].items():
        curves = {}
        for variant, block in variants.items():
            if variant not in PER_SEED:
                continue
            runs = [r for r in block["runs"].values() if "error" not in r]
            curve = success_curve([[tuple(point) for point in r["curve"]] for r in runs])
            if curve is not None:
                curves[variant] = {"seeds": len(runs), "success_ratio": curve}
        title = f"{cell_name}: {', '.join(payload['cells'][cell_name]['overrides'])}"
        path = out_dir / f"stability_{cell_name}.png"
        paths.append(plot_figure(curves, "success_ratio", path, title=title))
    return paths


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", nargs="+", choices=sorted(CELLS), default=sorted(CELLS))
    parser.add_argument("--variants", nargs="+", choices=sorted(VARIANTS), default=sorted(VARIANTS))
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--parallel", type=int, default=2, help="runs at once (2)")
    parser.add_argument("--runs", default="runs/stability", help="run directories (resumable)")
    parser.add_argument("--out-dir", default=None, help="results folder (benchmarks/results)")
    parser.add_argument("--summary", action="store_true", help="print the results file's table")
    parser.add_argument("--figures", default=None, help="write stability_<cell>.png here (docs)")
    parser.add_argument("--quick", action="store_true", help="smoke run: planar2, 1 seed, tiny")
    parser.add_argument(
        "--from-runs", action="store_true", help="read finished runs only; train none"
    )
    args = parser.parse_args(argv)
    path = Path(args.out_dir or RESULTS_DIR) / "stability.json"
    if args.summary:
        print(render(read_results(path)))
        if args.figures:
            print("\n".join(map(str, plot(read_results(path), Path(args.figures)))))
        return
    cells = {name: CELLS[name] for name in args.cells}
    if args.quick:
        quick = Cell((*CELLS["planar2"].overrides, *QUICK), 8, eval_every=4, eval_episodes=4)
        cells, args.seeds = {"planar2": quick}, args.seeds[:1]
    root = Path(args.runs)
    jobs = [
        (name, variant, seed) for name in cells for variant in args.variants for seed in args.seeds
    ]
    if args.from_runs:  # the file rebuilt from the run directories that finished
        jobs = [job for job in jobs if (run_dir(root, *job) / "summary.json").is_file()]
        records = [run_record(cells[job[0]], run_dir(root, *job)) for job in jobs]
    else:
        with ThreadPoolExecutor(args.parallel) as pool:
            records = pool.map(
                lambda job: train_run(
                    train_command(cells[job[0]], job[1], job[2], run_dir(root, *job)),
                    run_dir(root, *job),
                    cells[job[0]],
                ),
                jobs,
            )
            records = list(records)
    previous = read_results(path) if path.is_file() else {"results": {}, "cells": {}}
    results, cell_info = previous["results"], previous["cells"]
    for (name, variant, seed), record in zip(jobs, records, strict=True):
        block = results.setdefault(name, {}).setdefault(variant, {"runs": {}})
        block["runs"][str(seed)] = record
    order = {variant: i for i, variant in enumerate(VARIANTS)}  # the rows in VARIANTS' order
    for name, variants in results.items():
        results[name] = dict(sorted(variants.items(), key=lambda kv: order.get(kv[0], len(order))))
    for name, cell in cells.items():
        cell_info[name] = {
            "overrides": list(cell.overrides),
            "episodes": cell.episodes,
            "reach": cell.reach,
            "hold": cell.hold,
            "eval_every": cell.eval_every,
            "eval_episodes": cell.eval_episodes,
        }
        for block in results.get(name, {}).values():
            block["summary"] = summarize(cell, list(block["runs"].values()))
    out = write_results("stability", results, out_dir=args.out_dir, cells=cell_info)
    print(render(read_results(out)))
    if args.figures:
        print("\n".join(map(str, plot(read_results(out), Path(args.figures)))))


if __name__ == "__main__":
    main()
