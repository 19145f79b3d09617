"""Learning in physics: what each dynamic-mode setting buys, one change at a time.

    python benchmarks/dynamic_learning.py [--variants NAME ...] [--seeds 0] [--episodes 1500]
    python benchmarks/dynamic_learning.py --quick --out-dir /tmp/dynamic   # smoke run (tiny)

Each variant is ``marl-manip train env=sawyer2_dynamic`` (RS-1) with the listed overrides, run for
``--episodes`` episodes per seed (one process per run, ``--parallel`` at once, resumable; every run
steps its physics on one thread). Reported per variant, as ``benchmarks/ablation.py`` does: how
many seeds reach a greedy success ratio of 0.9, the median first episode at which they do, the
final success ratio and the wall clock per seed, plus every run's numbers. Writes
``benchmarks/results/dynamic_learning.json`` (``--out-dir``) through ``results_io.write_results``
and prints the table BENCHMARKS.md shows, rendered from that file. The file keeps the runs of
the variants an invocation does not run, so variants can be measured one invocation at a time.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ablation import THRESHOLD, run  # noqa: E402
from ablation import render as render_summary  # noqa: E402
from results_io import RESULTS_DIR, read_results, write_results  # noqa: E402

# algo.share_params=true: one network for both robots, so that each row changes one setting
# against the same learner (the training default is one network per robot: the rows that measure
# it say algo.share_params=false).
DYNAMIC = ["env=sawyer2_dynamic", "env.physics_threads=1", "algo.share_params=true"]
# The paper's observation and step, spelled out so that the rows stay what they say when the
# defaults of configs/env/sawyer2_dynamic.yaml move.
PAPER_SETTINGS = ["env.observation=paper", "env.dt=0.04", "env.delta=1.0", "env.substeps=20"]
# The control period of the variants before it doubled (the same move per action).
DT04 = ["env.dt=0.04", "env.delta=1.0", "env.substeps=20"]
VARIANTS = {
    "the paper's state (q, p) (DA-RL)": [*DYNAMIC, *PAPER_SETTINGS],
    "servo state: + (q_ref - q, qvel dt) (DA-RL)": [*DYNAMIC, "env.observation=servo", *DT04],
    "servo state, lr 5e-4 instead of 1e-3 (DA-RL)": [
        *DYNAMIC,
        "env.observation=servo",
        "algo.lr=0.0005",
    ],
    "servo state, dt 0.08 s at 0.5 rad/s, 40 substeps (the same move, twice the time) (DA-RL)": [
        *DYNAMIC,
        "env.observation=servo",
        "env.dt=0.08",
        "env.delta=0.5",
        "env.substeps=40",
    ],
    # ablation.run puts its shared-network pin first; the later share_params=false wins.
    "servo state, dt 0.08 s, one network per robot, the training default (DA-RL)": [
        "env=sawyer2_dynamic",
        "env.physics_threads=1",
        "algo.share_params=false",
    ],
    "the paper's state (q, p) (GT-RL)": [*DYNAMIC, "algo=gt_rl", *PAPER_SETTINGS],
    "servo state: + (q_ref - q, qvel dt) (GT-RL)": [
        *DYNAMIC,
        "algo=gt_rl",
        "env.observation=servo",
        *DT04,
    ],
    "servo state, dt 0.08 s at 0.5 rad/s, 40 substeps (the same move, twice the time) (GT-RL)": [
        *DYNAMIC,
        "algo=gt_rl",
        "env.observation=servo",
        "env.dt=0.08",
        "env.delta=0.5",
        "env.substeps=40",
    ],
    "servo state, dt 0.08 s, one network per robot, the training default (GT-RL)": [
        "env=sawyer2_dynamic",
        "env.physics_threads=1",
        "algo=gt_rl",
        "algo.share_params=false",
    ],
}
QUICK = [
    "env.num_envs=4",
    "env.horizon=10",
    "collector.frames_per_batch=40",
    "collector.init_random_frames=40",
    "algo.batch_size=32",
    "algo.hidden=[32,32]",
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=None, help="names (default: all)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--episodes", type=int, default=1500)
    parser.add_argument("--parallel", type=int, default=1)
    parser.add_argument("--runs", default="runs/dynamic_learning", help="run dirs (resumable)")
    parser.add_argument(
        "--out-dir", default=None, help="results folder (default benchmarks/results)"
    )
    parser.add_argument("--quick", action="store_true", help="smoke run: two tiny runs")
    args = parser.parse_args()
    names = args.variants or list(VARIANTS)
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        parser.error(f"unknown variant(s) {unknown}; expected names from {list(VARIANTS)}")
    variants = {n: VARIANTS[n] for n in names}
    if args.quick:
        variants = {k: [*v, *QUICK] for k, v in list(variants.items())[:2]}
        args.seeds, args.episodes = args.seeds[:1], 8
    eval_every = 4 if args.quick else 100
    jobs = [(name, ov, seed) for seed in args.seeds for name, ov in variants.items()]
    with ThreadPoolExecutor(max_workers=args.parallel) as pool:
        results = list(
            pool.map(lambda j: run(*j, args.episodes, Path(args.runs), eval_every), jobs)
        )
    # Keep the file's runs of the variants and seeds not in this invocation.
    old = Path(args.out_dir or RESULTS_DIR) / "dynamic_learning.json"
    if old.is_file() and not args.quick:
        previous = json.loads(old.read_text())
        if previous["settings"]["episodes"] == args.episodes:
            done = {(r["variant"], r["seed"]) for r in results}
            kept = [r for r in previous["results"]["runs"] if (r["variant"], r["seed"]) not in done]
            results = kept + results
            variants = {**previous["settings"]["variants"], **variants}
    if not args.quick:  # the table's order
        variants = {k: variants[k] for k in VARIANTS if k in variants}
        results = [r for r in results if r["variant"] in variants]
    settings = {
        "seeds": sorted({r["seed"] for r in results}),
        "episodes": args.episodes,
        "eval_every_episodes": eval_every,
        "threshold": THRESHOLD,
        "variants": variants,
        "quick": args.quick,
    }
    path = write_results(
        "dynamic_learning", {"runs": results}, out_dir=args.out_dir, settings=settings
    )
    payload = read_results(path)
    print(render(payload))
    print(render_runs(payload))
    print(f"wrote {path}")
    failed = [r for r in results if "error" in r]
    if failed:
        sys.exit(f"{len(failed)} run(s) failed: {failed}")


def render(payload: dict) -> str:
    """The markdown table of a ``dynamic_learning`` results file (what BENCHMARKS.md shows): per
    variant, as ``benchmarks/ablation.py`` renders it."""
    return render_summary(payload)


def render_runs(payload: dict) -> str:
    """One row per run: its first evaluation at the threshold, final success and wall clock."""
    st = payload["settings"]
    lines = [
        f"| variant | seed | first episode at {st['threshold']} | final success "
        f"({st['episodes']} episodes) | wall clock s |",
        "|---|---|---|---|---|",
    ]
    for name in st["variants"]:
        for r in sorted(
            (r for r in payload["results"]["runs"] if r["variant"] == name), key=lambda r: r["seed"]
        ):
            if "error" in r:
                lines.append(f"| {name} | {r['seed']} | failed | – | – |")
                continue
            first = "never" if r["episodes_to_90"] is None else r["episodes_to_90"]
            lines.append(
                f"| {name} | {r['seed']} | {first} | {r['final_success']:.2f} "
                f"| {r['wall_clock_s']:.0f} |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
