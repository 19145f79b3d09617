"""How DA-RL and GT-RL scale with the number of arms: success after a fixed budget, learner time,
memory.

    python benchmarks/scaling.py [--arms 2 3 4] [--episodes 2000] [--seed 0]

For each (algo, N): a training run of ``--episodes`` episodes on N Sawyers (kinematic, default task;
a run is ``marl-manip train`` in its own process, so its peak memory is its own), then one learner
update (forward, backward, Adam) timed in this process at batch 256 on transitions of that task.
GT-RL's joint-action head has ``15^N`` outputs per agent; where that exceeds the head's limit
(``MAX_JOINT_ACTIONS``) the run is refused and the refusal is reported. Writes
``benchmarks/results/scaling.json`` and ``docs/scaling.png``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.trainers.algorithms import build_algorithm
from marl_manip.trainers.config import load_config
from marl_manip.trainers.run_logger import first_episode_reaching, read_csv


def learner_ms(overrides: list[str], updates: int = 20) -> tuple[float, int, float | None]:
    """Median ms per update at batch 256, parameter count, and the stage games' pure fraction."""
    cfg = load_config(overrides)
    env = CooperativeCarryEnv(num_envs=256, seed=0, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    batch = env.rollout(1, alg.policy, break_when_any_done=False)[:, 0]  # [256] transitions
    optimizer = torch.optim.Adam(alg.loss.parameters(), lr=cfg.algo.lr)
    times, pure = [], None
    for i in range(updates + 3):
        start = time.perf_counter()
        out = alg.loss(batch.clone())
        optimizer.zero_grad()
        out["loss"].backward()
        optimizer.step()
        if i >= 3:
            times.append(time.perf_counter() - start)
        if ("nash", "pure_frac") in out.keys(True, True):
            pure = float(out["nash", "pure_frac"])
    params = sum(p.numel() for p in alg.loss.parameters())
    env.close()
    return 1e3 * float(np.median(times)), params, pure


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arms", type=int, nargs="+", default=[2, 3, 4])
    parser.add_argument("--algos", nargs="+", default=["da_rl", "gt_rl"])
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--runs", default="runs/scaling")
    parser.add_argument("--out", default="benchmarks/results/scaling.json")
    parser.add_argument("--plot", default="docs/scaling.png")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for n in args.arms:
        for algo in args.algos:
            base = [
                f"algo={algo}",
                f"env.n_agents={n}",
                f"env.name=sawyer{n}_kinematic",
                f"seed={args.seed}",
            ]
            row = {
                "algo": algo,
                "n_agents": n,
                "joint_actions_per_agent": 15**n if algo == "gt_rl" else 15,
            }
            try:
                row["learner_ms"], row["parameters"], row["pure_frac"] = learner_ms(base)
            except ValueError as err:  # GT-RL's joint head refused
                row["refused"] = str(err).splitlines()[0]
                rows.append(row)
                print(json.dumps(row), flush=True)
                continue
            run_dir = Path(args.runs) / f"{algo}_n{n}"
            cmd = [
                sys.executable,
                "-m",
                "marl_manip.cli",
                "train",
                *base,
                f"episodes={args.episodes}",
                "logger=csv",
                "logger.video=false",
                "progress=false",
                f"run_dir={run_dir}",
                "resume=true",
            ]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                row["error"] = (
                    proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed"
                )
            else:
                summary = json.loads((run_dir / "summary.json").read_text())
                evals = read_csv(run_dir / "eval.csv")
                row.update(
                    final_success=summary["final_success"],
                    best_success=max(r["success_ratio"] for r in evals),
                    episodes_to_80=first_episode_reaching(evals, 0.8),
                    wall_clock_s=round(summary["wall_clock_s"], 1),
                    peak_rss_mb=round(summary["peak_rss_mb"], 1),
                )
            rows.append(row)
            print(json.dumps(row), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "command": "python benchmarks/scaling.py " + " ".join(sys.argv[1:]),
                "episodes": args.episodes,
                "seed": args.seed,
                "rows": rows,
            },
            indent=1,
        )
    )
    _plot(rows, Path(args.plot))
    print(
        "| algo | arms | joint actions/agent | final success | episodes to 80% "
        "| learner ms/update | params | peak RSS MB |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "refused" in r:
            print(
                f"| {r['algo']} | {r['n_agents']} | {r['joint_actions_per_agent']:,} "
                f"| refused: {r['refused']} | | | | |"
            )
            continue
        print(
            f"| {r['algo']} | {r['n_agents']} | {r['joint_actions_per_agent']:,} "
            f"| {r.get('final_success', 'n/a')} | "
            f"{r.get('episodes_to_80')} | {r['learner_ms']:.1f} | {r['parameters']:,} "
            f"| {r.get('peak_rss_mb')} |"
        )


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.5), dpi=120)
    for algo in sorted({r["algo"] for r in rows}):
        ok = [r for r in rows if r["algo"] == algo and "final_success" in r]
        ax1.plot([r["n_agents"] for r in ok], [r["final_success"] for r in ok], "o-", label=algo)
        timed = [r for r in rows if r["algo"] == algo and "learner_ms" in r]
        ax2.plot([r["n_agents"] for r in timed], [r["learner_ms"] for r in timed], "o-", label=algo)
    ax1.set(xlabel="arms", ylabel="greedy success after budget", ylim=(-0.02, 1.02))
    ax2.set(xlabel="arms", ylabel="learner ms / update (batch 256)", yscale="log")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)


if __name__ == "__main__":
    main()
