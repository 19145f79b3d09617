"""What each default buys: DA-RL (and GT-RL) on the default task with one setting changed at a time.

    python benchmarks/ablation.py [--seeds 0 1 2] [--episodes 2000] [--parallel 2]
    python benchmarks/ablation.py --quick --out-dir /tmp/ablation   # smoke run (two tiny runs)

Each variant is the default job with the listed overrides, run for ``--episodes`` episodes per seed
(``marl-manip train``, one process per run, resumable). Reported per variant: how many seeds reach a
greedy success ratio of 0.9, the median first episode at which they do, the final success ratio and
the wall clock per seed. Writes ``benchmarks/results/ablation.json`` (``--out-dir``) through
``results_io.write_results`` and prints the table BENCHMARKS.md shows, rendered from that file.
Rerunning with the same ``--runs`` folder only collects the finished runs (``resume=true``).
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402

# The baseline is the default job as it stood before this ablation (hard target copies every 100
# updates); "soft target updates" is what the defaults use now. Every variant ran with one network
# shared by the robots (the default then; DA-RL's is one per robot now), which `run` pins.
SHARED = "algo.share_params=true"
HARD = ["algo.target_update=hard"]
VARIANTS = {
    "hard target updates, the baseline (DA-RL)": HARD,
    "eps annealed over 100k frames instead of 40k": [*HARD, "algo.eps_anneal_frames=100000"],
    "1 update per batch (utd 8 -> 1)": [*HARD, "algo.utd=1"],
    "no double DQN": [*HARD, "algo.double_dqn=false"],
    "soft target updates (tau 0.01)": ["algo.target_update=soft"],
    "l2 loss instead of smooth_l1": [*HARD, "algo.loss_function=l2"],
    "hard target updates (GT-RL)": ["algo=gt_rl", *HARD],
    "soft target updates (GT-RL)": ["algo=gt_rl", "algo.target_update=soft"],
}
# --quick: two variants on two planar arms, a few short episodes (tests the pipeline, no result).
QUICK = [
    "env=planar2",
    "env.num_envs=4",
    "env.horizon=20",
    "collector.frames_per_batch=40",
    "collector.init_random_frames=40",
    "algo.batch_size=32",
    "algo.hidden=[32,32]",
]
QUICK_VARIANTS = ("hard target updates, the baseline (DA-RL)", "soft target updates (tau 0.01)")
THRESHOLD = 0.9


def run(
    name: str, overrides: list[str], seed: int, episodes: int, root: Path, eval_every: int
) -> dict:
    slug = "".join(c if c.isalnum() else "_" for c in name).strip("_")
    run_dir = root / slug / f"s{seed}"
    cmd = [
        sys.executable,
        "-m",
        "marl_manip.cli",
        "train",
        SHARED,
        *overrides,
        f"seed={seed}",
        f"episodes={episodes}",
        f"eval_every_episodes={eval_every}",
        "logger=csv",
        "logger.video=false",
        "progress=false",
        f"run_dir={run_dir}",
        "resume=true",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:]
        return {"variant": name, "seed": seed, "error": proc.returncode, "message": tail}
    summary = json.loads((run_dir / "summary.json").read_text())
    evals = read_csv(run_dir / "eval.csv")
    return {
        "variant": name,
        "seed": seed,
        "episodes_to_90": first_episode_reaching(evals, THRESHOLD),
        "final_success": summary["final_success"],
        "wall_clock_s": round(summary["wall_clock_s"], 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--runs", default="runs/ablation", help="run directories (resumable)")
    parser.add_argument(
        "--out-dir", default=None, help="results folder (default benchmarks/results)"
    )
    parser.add_argument("--quick", action="store_true", help=f"smoke run: {QUICK_VARIANTS}, tiny")
    args = parser.parse_args()
    variants = {k: v for k, v in VARIANTS.items() if not args.quick or k in QUICK_VARIANTS}
    if args.quick:
        variants = {k: [*QUICK, *v] for k, v in variants.items()}
        args.seeds, args.episodes = args.seeds[:1], 8
    eval_every = 4 if args.quick else 100
    jobs = [(name, ov, seed) for seed in args.seeds for name, ov in variants.items()]
    with ThreadPoolExecutor(max_workers=args.parallel) as pool:
        results = list(
            pool.map(lambda j: run(*j, args.episodes, Path(args.runs), eval_every), jobs)
        )
    settings = {
        "seeds": args.seeds,
        "episodes": args.episodes,
        "eval_every_episodes": eval_every,
        "threshold": THRESHOLD,
        "variants": variants,
        "quick": args.quick,
    }
    path = write_results("ablation", {"runs": results}, out_dir=args.out_dir, settings=settings)
    print(render(read_results(path)))
    print(f"wrote {path}")
    failed = [r for r in results if "error" in r]
    if failed:
        sys.exit(f"{len(failed)} run(s) failed: {failed}")


def render(payload: dict) -> str:
    """The markdown table of an ``ablation`` results file (what BENCHMARKS.md shows)."""
    st, runs = payload["settings"], payload["results"]["runs"]
    lines = [
        f"| variant | seeds reaching {st['threshold']} within {st['episodes']} "
        f"| median episodes to {st['threshold']} | final success (mean) | wall clock s (mean) |",
        "|---|---|---|---|---|",
    ]
    for name in st["variants"]:
        rs = [r for r in runs if r["variant"] == name and "error" not in r]
        if not rs:
            lines.append(f"| {name} | failed | – | – | – |")
            continue
        hit = [r["episodes_to_90"] for r in rs if r["episodes_to_90"] is not None]
        med = f"{np.median(hit):.0f}" if hit else "never"
        lines.append(
            f"| {name} | {len(hit)}/{len(rs)} | {med} "
            f"| {np.mean([r['final_success'] for r in rs]):.2f} | "
            f"{np.mean([r['wall_clock_s'] for r in rs]):.0f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
