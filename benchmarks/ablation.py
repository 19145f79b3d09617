"""What each default buys: DA-RL (and GT-RL) on the default task with one setting changed at a time.

    python benchmarks/ablation.py [--seeds 0 1 2] [--episodes 2000] [--parallel 2]

Each variant is the default job with the listed overrides, run for ``--episodes`` episodes per seed
(``marl-manip train``, one process per run, resumable). Reported per variant: how many seeds reach a
greedy success ratio of 0.9, the median first episode at which they do, the final success ratio and
the wall clock per seed. Writes ``benchmarks/results/ablation.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from marl_manip.trainers.run_logger import first_episode_reaching, read_csv

# The baseline is the default job as it stood before this ablation (hard target copies every 100
# updates); "soft target updates" is what the defaults use now.
HARD = ["algo.target_update=hard"]
VARIANTS = {
    "hard target updates, the baseline (DA-RL)": HARD,
    "eps annealed over 100k frames (was 40k)": [*HARD, "algo.eps_anneal_frames=100000"],
    "1 update per batch (utd 8 -> 1)": [*HARD, "algo.utd=1"],
    "no double DQN": [*HARD, "algo.double_dqn=false"],
    "soft target updates (tau 0.01)": ["algo.target_update=soft"],
    "l2 loss (was smooth_l1)": [*HARD, "algo.loss_function=l2"],
    "hard target updates (GT-RL)": ["algo=gt_rl", *HARD],
    "soft target updates (GT-RL)": ["algo=gt_rl", "algo.target_update=soft"],
}


def run(name: str, overrides: list[str], seed: int, episodes: int, root: Path) -> dict:
    slug = "".join(c if c.isalnum() else "_" for c in name).strip("_")
    run_dir = root / slug / f"s{seed}"
    cmd = [
        sys.executable,
        "-m",
        "marl_manip.cli",
        "train",
        *overrides,
        f"seed={seed}",
        f"episodes={episodes}",
        "eval_every_episodes=100",
        "logger=csv",
        "logger.video=false",
        "progress=false",
        f"run_dir={run_dir}",
        "resume=true",
    ]
    code = subprocess.run(cmd, capture_output=True, text=True).returncode
    if code != 0:
        return {"variant": name, "seed": seed, "error": code}
    summary = json.loads((run_dir / "summary.json").read_text())
    evals = read_csv(run_dir / "eval.csv")
    return {
        "variant": name,
        "seed": seed,
        "episodes_to_90": first_episode_reaching(evals, 0.9),
        "final_success": summary["final_success"],
        "wall_clock_s": round(summary["wall_clock_s"], 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--runs", default="runs/ablation")
    parser.add_argument("--out", default="benchmarks/results/ablation.json")
    args = parser.parse_args()
    jobs = [(name, ov, seed) for seed in args.seeds for name, ov in VARIANTS.items()]
    with ThreadPoolExecutor(max_workers=args.parallel) as pool:
        results = list(pool.map(lambda j: run(*j, args.episodes, Path(args.runs)), jobs))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(
        json.dumps(
            {
                "command": "python benchmarks/ablation.py " + " ".join(sys.argv[1:]),
                "episodes": args.episodes,
                "results": results,
            },
            indent=1,
        )
    )
    print(
        f"| variant | seeds reaching 0.9 within {args.episodes} | median episodes to 0.9 "
        "| final success (mean) | wall clock s (mean) |"
    )
    print("|---|---|---|---|---|")
    for name in VARIANTS:
        rs = [r for r in results if r["variant"] == name and "error" not in r]
        hit = [r["episodes_to_90"] for r in rs if r["episodes_to_90"] is not None]
        med = f"{np.median(hit):.0f}" if hit else "never"
        print(
            f"| {name} | {len(hit)}/{len(rs)} | {med} "
            f"| {np.mean([r['final_success'] for r in rs]):.2f} | "
            f"{np.mean([r['wall_clock_s'] for r in rs]):.0f} |"
        )


if __name__ == "__main__":
    main()
