"""Kinematic-trained policies in physics: zero-shot transfer, and fine-tuning from them.

    python benchmarks/dynamic_transfer.py [--seeds 0 1 2 3 4] [--pretrain 1500] [--finetune 300]
    python benchmarks/dynamic_transfer.py --quick --out-dir /tmp/transfer   # smoke run (tiny)

Per seed and observation (the paper's ``(q, p)``, and ``servo``, whose servo entries are 0 in the
kinematic model): DA-RL with RS-1 trains ``--pretrain`` episodes on ``env=sawyer2_kinematic``; its
checkpoint is evaluated greedily on 64 episodes in the kinematic model and in physics
(``marl-manip eval RUN env.dynamics=dynamic ...``; transfer ratio = physics / kinematic
success); then
``marl-manip train env=sawyer2_dynamic init_from=<checkpoint>`` fine-tunes it for ``--finetune``
episodes, and ``--scratch`` adds the same short run from random weights. "In physics" is
``env=sawyer2_dynamic`` with its defaults (:data:`PHYSICS`: its dynamics, ``dt``, ``delta`` and
``substeps`` override the checkpoint's). Every run steps its physics on one thread. Writes
``benchmarks/results/dynamic_transfer.json`` through ``results_io.write_results`` and prints the
table BENCHMARKS.md shows, rendered from that file.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from marl_manip.trainers.config import load_config
from marl_manip.trainers.evaluate import evaluate_checkpoint
from marl_manip.trainers.run_logger import first_episode_reaching, read_csv

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402

THRESHOLD = 0.9
EVAL_EPISODES = 64
# algo.share_params=true: one network for both robots (the training default is one per robot), so
# that every run of the results file is the same learner and a resumed run keeps its network.
COMMON = ["logger=csv", "logger.video=false", "progress=false", "resume=true"]
COMMON += ["algo.share_params=true"]
#: Fine-tuning runs with the training defaults (epsilon from 1.0 over 40k frames): a start at a low
#: epsilon with learning after one batch unlearns the kinematic policy (BENCHMARKS.md, section
#: "Learning in physics").
FINETUNE: list[str] = []
OBSERVATIONS = ("paper", "servo")
#: The kinematic checkpoint evaluated in the physics of ``env=sawyer2_dynamic`` (its defaults).
_DYNAMIC_ENV = load_config(["env=sawyer2_dynamic"]).env
PHYSICS = [f"env.{k}={getattr(_DYNAMIC_ENV, k)}" for k in ("dynamics", "dt", "delta", "substeps")]
QUICK = [
    "env.num_envs=4",
    "env.horizon=10",
    "collector.frames_per_batch=40",
    "collector.init_random_frames=40",
    "algo.batch_size=32",
    "algo.hidden=[32,32]",
]


def train(run_dir: Path, overrides: list[str]) -> dict:
    cmd = [sys.executable, "-m", "marl_manip.cli", "train", *overrides, *COMMON]
    proc = subprocess.run([*cmd, f"run_dir={run_dir}"], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {(proc.stderr or proc.stdout)[-2000:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    evals = read_csv(run_dir / "eval.csv")
    return {
        "episodes_to_90": first_episode_reaching(evals, THRESHOLD),  # episode 0 included
        "final_success": summary["final_success"],
        "wall_clock_s": round(summary["wall_clock_s"], 1),
        "curve": [[int(r["episode"]), r["success_ratio"]] for r in evals],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--observations", nargs="+", default=list(OBSERVATIONS))
    parser.add_argument("--pretrain", type=int, default=1500)
    parser.add_argument("--finetune", type=int, default=300)
    parser.add_argument("--scratch", action="store_true", help="also train from scratch")
    parser.add_argument("--runs", default="runs/dynamic_transfer", help="run dirs (resumable)")
    parser.add_argument("--out-dir", default=None, help="results folder")
    parser.add_argument("--quick", action="store_true", help="smoke run: one tiny seed")
    args = parser.parse_args()
    extra = QUICK if args.quick else []
    if args.quick:
        args.seeds, args.pretrain, args.finetune = args.seeds[:1], 8, 8
    every = 4 if args.quick else 50
    root = Path(args.runs)
    rows = []
    for seed in args.seeds:
        for obs in args.observations:
            base = [f"seed={seed}", f"env.observation={obs}", *extra]
            kin_dir = root / f"kinematic_{obs}" / f"s{seed}"
            every_kin = f"eval_every_episodes={4 if args.quick else 100}"
            kin = train(
                kin_dir, ["env=sawyer2_kinematic", *base, f"episodes={args.pretrain}", every_kin]
            )
            ckpt = str(kin_dir / "checkpoint.pt")
            physics = [*PHYSICS, "env.physics_threads=1"]
            zero_shot = {
                mode: evaluate_checkpoint(ckpt, EVAL_EPISODES, overrides=ov)["success_ratio"]
                for mode, ov in (("kinematic", []), ("dynamic", physics))
            }
            dyn = ["env=sawyer2_dynamic", "env.physics_threads=1", *base]
            dyn += [f"episodes={args.finetune}", f"eval_every_episodes={every}"]
            tuned = train(
                root / f"finetune_{obs}" / f"s{seed}", [*dyn, *FINETUNE, f"init_from={ckpt}"]
            )
            row = {
                "seed": seed,
                "observation": obs,
                "kinematic": {k: kin[k] for k in ("episodes_to_90", "final_success")},
                "zero_shot": zero_shot,
                "transfer_ratio": zero_shot["dynamic"] / max(zero_shot["kinematic"], 1e-9),
                "finetune": tuned,
            }
            if args.scratch:
                row["scratch"] = train(root / f"scratch_{obs}" / f"s{seed}", [*dyn, *FINETUNE])
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "finetune"}), flush=True)
    settings = {
        "seeds": args.seeds,
        "pretrain_episodes": args.pretrain,
        "finetune_episodes": args.finetune,
        "finetune_overrides": FINETUNE,
        "eval_episodes": EVAL_EPISODES,
        "threshold": THRESHOLD,
        "quick": args.quick,
    }
    path = write_results(
        "dynamic_transfer", {"rows": rows}, out_dir=args.out_dir, settings=settings
    )
    print(render(read_results(path)))
    print(f"wrote {path}")


def _first_after_start(curve: list, settings: dict) -> int | None:
    return next((e for e, ratio in curve if e > 0 and ratio >= settings["threshold"]), None)


def render(payload: dict) -> str:
    """The markdown table of a ``dynamic_transfer`` results file (what BENCHMARKS.md shows)."""
    st, rows = payload["settings"], payload["results"]["rows"]
    lines = [
        f"| observation | seeds | kinematic success after {st['pretrain_episodes']} "
        "| zero-shot in physics | transfer ratio "
        f"| fine-tuned {st['finetune_episodes']} episodes: reached {st['threshold']} "
        "after episode 0 "
        "| final (per seed) | from scratch, final |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for obs in sorted({r["observation"] for r in rows}):
        rs = [r for r in rows if r["observation"] == obs]
        # The first evaluation after fine-tuning started (episode 0 is the checkpoint as it came).
        hit = [h for r in rs if (h := _first_after_start(r["finetune"]["curve"], st)) is not None]
        med = f"median {np.median(hit):.0f}" if hit else "never"
        finals = ", ".join(f"{r['finetune']['final_success']:.2f}" for r in rs)
        scratch = ", ".join(f"{r['scratch']['final_success']:.2f}" for r in rs if "scratch" in r)
        zero = {k: np.mean([r["zero_shot"][k] for r in rs]) for k in ("kinematic", "dynamic")}
        ratio = np.mean([r["transfer_ratio"] for r in rs])
        lines.append(
            f"| {obs} | {len(rs)} | {zero['kinematic']:.2f} | {zero['dynamic']:.2f} | {ratio:.2f} "
            f"| {len(hit)}/{len(rs)} ({med}) | {finals} | {scratch or '–'} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
