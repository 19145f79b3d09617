"""Collect the paper sweep's runs into ``benchmarks/results/paper_reproduction.json`` and figures.

    marl-manip sweep config=paper                     # the runs (resumable)
    python benchmarks/paper_reproduction.py [--runs runs/paper] [--out-dir benchmarks/results] \
        [--docs docs]
    python benchmarks/paper_reproduction.py --quick --runs R --out-dir D   # no figures
    marl-manip sweep config=paper_dynamic             # the same experiment in physics
    python benchmarks/paper_reproduction.py --sweep paper_dynamic   # -> paper_dynamic.json
    python benchmarks/paper_reproduction.py --runs R --name NAME --quick   # other runs -> NAME.json

``--sweep NAME`` (default ``paper``) names the sweep config whose runs are collected: runs from
``runs/NAME``, results file ``NAME.json`` (``paper_reproduction.json`` for ``paper``), figures
``docs/NAME_figure*.png``.

Writes ``paper_reproduction.json`` through ``results_io.write_results`` (the command, date and the
machine detected) and prints the table BENCHMARKS.md shows, rendered from that file.

Per run: ``algo, reward, seed, episodes, episodes_to_80`` (first greedy evaluation with success
ratio >= 0.8, ``null`` if never), ``episodes_to_90`` (likewise), ``final_success`` and
``wall_clock_s``; the stability of each run (:func:`stability`): ``lowest_after_80`` (the lowest
evaluation after the first one at >= 0.8) and ``from_4000_mean`` / ``from_4000_min`` (the
evaluations from episode 4,000 on, the paper's "converge after about 4,000 episodes"; ``null`` for a
run shorter than that); per (algo, reward): the
mean and 95% interval across seeds of Figure 2's system reward and Figure 3's success ratio.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from marl_manip.trainers.plotting import aggregate_curves, find_runs, plot_curves
from marl_manip.trainers.run_logger import first_episode_reaching, lowest_after_reaching, read_csv

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402

PAPER_ALGOS = ("da_rl", "gt_rl")
#: claim (d) of the paper: both methods converge after about this many episodes
SETTLED_FROM_EPISODE = 4000
#: sweep config -> (results file name, figure prefix)
OUTPUTS = {
    "paper": ("paper_reproduction", "paper_"),
    "paper_dynamic": ("paper_dynamic", "paper_dynamic_"),
}


def stability(evals: list[dict[str, float]]) -> dict:
    """``lowest_after_80``, ``from_4000_mean`` and ``from_4000_min`` of one run's evaluations (see
    the module docstring); ``None`` where the run never reached 0.8 or ended before 4,000."""
    settled = [r["success_ratio"] for r in evals if r["episode"] >= SETTLED_FROM_EPISODE]
    return {
        "lowest_after_80": lowest_after_reaching(evals, 0.8),
        "from_4000_mean": float(np.mean(settled)) if settled else None,
        "from_4000_min": min(settled) if settled else None,
    }


def run_entry(run: Path) -> dict | None:
    summary_path = run / "summary.json"
    if not summary_path.is_file():
        return None  # unfinished
    cfg = json.loads((run / "config.json").read_text())
    summary = json.loads(summary_path.read_text())
    evals = read_csv(run / "eval.csv")
    return {
        "algo": cfg["algo"]["name"],
        "reward": cfg["reward"]["name"],
        "seed": cfg["seed"],
        "episodes": summary["episodes"],
        "episodes_to_80": first_episode_reaching(evals, 0.8),
        "episodes_to_90": first_episode_reaching(evals, 0.9),
        "final_success": summary["final_success"],
        "wall_clock_s": round(summary["wall_clock_s"], 1),
        **stability(evals),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweep", default="paper", choices=sorted(OUTPUTS), help="sweep config")
    parser.add_argument("--runs", default=None, help="run directories (default runs/SWEEP)")
    parser.add_argument(
        "--out-dir", default=None, help="results folder (default benchmarks/results)"
    )
    parser.add_argument("--docs", default="docs")
    parser.add_argument("--quick", action="store_true", help="no figures (a smoke run)")
    parser.add_argument("--name", default=None, help="results file name (default: the sweep's)")
    args = parser.parse_args()
    name, prefix = OUTPUTS[args.sweep]
    name = args.name or name
    sweep_command = f"marl-manip sweep config={args.sweep}"
    args.runs = args.runs or f"runs/{args.sweep}"
    runs = find_runs(args.runs)
    finished = [run for run in runs if (run / "summary.json").is_file()]
    if not finished:
        sys.exit(f"no finished runs under {args.runs!r}; run `{sweep_command}` first")
    entries = [e for e in map(run_entry, finished) if e is not None]
    curves = aggregate_curves(finished)
    results = {
        "runs": sorted(entries, key=lambda e: (e["algo"], e["reward"], e["seed"])),
        "curves": curves,
    }
    path = write_results(
        name,
        results,
        out_dir=args.out_dir,
        settings={"runs_dir": args.runs, "sweep_command": sweep_command},
    )
    if not args.quick:
        paper = {k: v for k, v in curves.items() if k.split("/")[0] in PAPER_ALGOS}
        baselines = {k: v for k, v in curves.items() if k.split("/")[1] == "rs1"}
        plot_curves(paper, args.docs, prefix=prefix)
        if args.sweep == "paper":
            plot_curves(baselines, args.docs, prefix="baselines_rs1_")
    payload = read_results(path)
    print(render(payload))
    print(render_runs(payload))
    print(f"wrote {path}")


def render(payload: dict) -> str:
    """The markdown table of a ``paper_reproduction`` results file (what BENCHMARKS.md shows)."""
    groups: dict[tuple, list[dict]] = {}
    for e in payload["results"]["runs"]:
        groups.setdefault((e["algo"], e["reward"]), []).append(e)
    # Results files written before the stability fields existed render without those columns.
    with_stability = all("from_4000_mean" in e for e in payload["results"]["runs"])
    extra = " final success (min) | from 4,000 on: mean / min |" if with_stability else ""
    lines = [
        "| algo | reward | seeds | reached 80% | median episodes to 80% | final success (mean) "
        "| wall clock s (mean) |" + extra,
        "|---|---|---|---|---|---|---|" + "---|---|" * with_stability,
    ]
    for (algo, reward), es in sorted(groups.items()):
        reached = [e["episodes_to_80"] for e in es if e["episodes_to_80"] is not None]
        med = f"{np.median(reached):.0f}" if reached else "never"
        row = (
            f"| {algo} | {reward} | {len(es)} | {len(reached)}/{len(es)} | {med} | "
            f"{np.mean([e['final_success'] for e in es]):.2f} "
            f"| {np.mean([e['wall_clock_s'] for e in es]):.0f} |"
        )
        if with_stability:
            settled = [e for e in es if e["from_4000_mean"] is not None]
            row += f" {min(e['final_success'] for e in es):.2f} | " + (
                f"{np.mean([e['from_4000_mean'] for e in settled]):.2f} / "
                f"{min(e['from_4000_min'] for e in settled):.2f} |"
                if settled
                else "– |"
            )
        lines.append(row)
    return "\n".join(lines)


def render_runs(payload: dict) -> str:
    """One row per run: first evaluations at 80% and 90%, final success and the stability fields."""

    def cell(value, fmt="{:.2f}"):
        return "–" if value is None else fmt.format(value)

    lines = [
        "| algo | reward | seed | episodes | first 80% | first 90% | final success "
        "| lowest after 80% | from 4,000 on: mean / min |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for e in payload["results"]["runs"]:
        lines.append(
            f"| {e['algo']} | {e['reward']} | {e['seed']} | {e['episodes']} "
            f"| {cell(e['episodes_to_80'], '{}')} | {cell(e['episodes_to_90'], '{}')} "
            f"| {e['final_success']:.2f} | {cell(e.get('lowest_after_80'))} "
            f"| {cell(e.get('from_4000_mean'))} / {cell(e.get('from_4000_min'))} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
