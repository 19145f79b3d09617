"""Training speed: where a ``marl-manip train`` run's wall-clock goes, and how long to first 0.9.

    python benchmarks/train_speed.py                       # the three jobs, then reach on default
    python benchmarks/train_speed.py --jobs default --reach-jobs default gt_rl_sawyer6
    python benchmarks/train_speed.py --summary             # the tables, from the results file alone
    python benchmarks/train_speed.py --quick --out-dir /tmp/train_speed   # smoke run (tiny)

**Speed runs.** Each job (:data:`JOBS`: the default job, DA-RL with RS-1 on two kinematic Sawyers;
GT-RL on six; DA-RL on ``sawyer2_dynamic``; ``default_b256``, the default job with minibatches of
256 at a constant rate, is a reach job only unless ``--jobs`` names it) trains for a fixed budget of
episodes (the config's unit; the frames it took are recorded) as ``marl-manip train ...`` in its own
process, with the config's evaluation and checkpoint cadence. Per run: the process's wall-clock, the
time from launch to the first finished episode (the first row of ``episodes.csv``), the seconds per
phase that ``train()`` writes into ``summary.json`` (``timing``: start-up, collection, learner,
evaluation, checkpoint, logging, shut-down) and what the process spent outside ``train()``
(interpreter, imports, config; ``outside_train``), as shares of the process's wall-clock; frames per
second of the training loop (the phases between start-up and shut-down) and learner updates per
second of the learner phase.

**Baseline.** ``--baseline-tree PATH`` (a checkout of an earlier revision, e.g. ``git worktree
add /tmp/base <rev>``) also runs each reach job's seeds from that tree (started in it, with
``PYTHONPATH=PATH``: its package, not this one), seed by seed alternating with this tree's, so both
see the same machine and load; they are recorded as ``<job>@<rev>`` and the table gives this
tree's median over the baseline's.

**Import time.** The median over ``--import-repeats`` processes of
``python -c "import marl_manip.trainers.train"``: what every ``marl-manip train`` pays first.

**Reach.** For each ``--reach-jobs`` job and seed, a run with a greedy evaluation of 100 fresh
episodes every 100 training episodes, watched from here: the wall-clock from launch to the first
evaluation at 0.9 success (``eval.csv``), after which the run is stopped (SIGTERM, a clean stop). A
run that has not reached it at the job's reach budget counts as not reached (``None``); the median
over seeds is reported when at least half of them reached.

Writes ``benchmarks/results/train_speed.json`` (``--out-dir``) through ``results_io.write_results``
with the load average before and after, keeping the jobs and measurements of the file that were not
rerun this time, and prints the tables, rendered from that file.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import RESULTS_DIR, read_results, write_results  # noqa: E402
from stability import QUICK  # noqa: E402  (the tiny planar job's overrides)

REACH = 0.9
PHASES = ("start_up", "collection", "learner", "evaluation", "checkpoint", "logging", "shut_down")
LOOP_PHASES = PHASES[1:-1]  # the training loop's phases (frames per second are over these)
COMMON = ("logger=csv", "logger.video=false", "progress=false")
INTERRUPTED = 130  # the exit status of a run stopped by a signal (after its checkpoint)


@dataclass(frozen=True)
class Job:
    overrides: tuple[str, ...]
    episodes: int  # the speed run's budget
    reach_episodes: int  # the reach runs' budget


JOBS = {
    "default": Job((), 600, 3000),
    "gt_rl_sawyer6": Job(("env=sawyer6_kinematic", "algo=gt_rl"), 200, 5000),
    "sawyer2_dynamic": Job(("env=sawyer2_dynamic",), 100, 1500),
    # the default job with the learner the defaults replaced (minibatches of 256, a constant rate)
    "default_b256": Job(("algo.batch_size=256", "algo.lr_end=null"), 600, 3000),
}
REACH_ONLY = ("default_b256",)  # jobs that --jobs (the speed runs) leaves out unless named
QUICK_JOB = Job(("env=planar2", *QUICK, "eval_every_episodes=4", "eval_episodes=4"), 8, 8)


def train_command(overrides: tuple[str, ...], run_dir: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "marl_manip.cli",
        "train",
        *overrides,
        *COMMON,
        f"run_dir={run_dir}",
    ]


def _data_rows(path: Path) -> list[list[str]]:
    """The data rows of a CSV log written so far (header skipped; a row being written is left)."""
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        return []
    return [line.split(",") for line in lines[1:] if line]


def watch(
    cmd: list[str],
    run_dir: Path,
    stop_at_reach: bool,
    poll_s: float = 0.1,
    tree: Path | None = None,
) -> dict:
    """Run ``cmd`` (from ``tree``, a checkout whose package it imports, when given); the seconds
    from launch to its first finished episode, to its first evaluation at :data:`REACH` (then stop
    it with SIGTERM when ``stop_at_reach``), and to its exit."""
    start = time.perf_counter()
    env = None if tree is None else {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env, cwd=tree
    )
    first_episode = reach = reach_episode = None
    while proc.poll() is None:
        now = time.perf_counter() - start
        if first_episode is None and _data_rows(run_dir / "episodes.csv"):
            first_episode = now
        if reach is None:
            for episode, _, success, *_ in _data_rows(run_dir / "eval.csv"):
                if float(success) >= REACH:
                    reach, reach_episode = now, int(episode)
                    if stop_at_reach:
                        proc.send_signal(signal.SIGTERM)
                    break
        time.sleep(poll_s)
    stderr = proc.stderr.read()
    stopped = reach is not None and stop_at_reach and proc.returncode == INTERRUPTED
    if proc.returncode != 0 and not stopped:
        tail = stderr.strip().splitlines()[-1:] or [f"exit status {proc.returncode}"]
        raise RuntimeError(f"{' '.join(cmd)} failed: {tail[0]}")
    return {
        "process_s": time.perf_counter() - start,
        "first_episode_s": first_episode,
        "reach_s": reach,
        "reach_episode": reach_episode,
    }


def speed_record(summary: dict, watched: dict) -> dict:
    """One speed run's record from its ``summary.json`` and what :func:`watch` saw: seconds per
    phase, their shares of the process's wall-clock, frames/s of the loop, updates/s of the
    learner."""
    timing = summary["timing"]
    process_s = watched["process_s"]
    seconds = {**timing, "outside_train": max(process_s - sum(timing.values()), 0.0)}
    loop_s = sum(timing.get(p, 0.0) for p in LOOP_PHASES)
    return {
        "episodes": summary["episodes"],
        "frames": summary["frames"],
        "updates": summary["updates"],
        "process_s": round(process_s, 2),
        "first_episode_s": round(watched["first_episode_s"], 2),
        "seconds": {k: round(v, 3) for k, v in seconds.items()},
        "shares": {k: round(v / process_s, 4) for k, v in seconds.items()},
        "frames_per_s": round(summary["frames"] / loop_s, 1),
        "updates_per_s": round(summary["updates"] / timing["learner"], 1),
    }


def tree_revision(tree: Path) -> str:
    """The short git revision checked out at ``tree``."""
    out = subprocess.run(
        ["git", "-C", str(tree), "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip()


def reach_record(seeds: list[int], budget: int, watched: list[dict]) -> dict:
    """The reach runs of one job (and tree) over ``seeds``."""
    times = [w["reach_s"] for w in watched]
    return {
        "seeds": seeds,
        "budget_episodes": budget,
        "reach_s": [None if t is None else round(t, 1) for t in times],
        "reach_episode": [w["reach_episode"] for w in watched],
        "median_s": median_reach(times),
    }


def median_reach(times: list[float | None]) -> float | None:
    """The median over seeds of the seconds to first reach, a run that never reached counting as
    longer than any; ``None`` when fewer than half reached."""
    ordered = sorted(times, key=lambda t: float("inf") if t is None else t)
    middle = ordered[(len(ordered) - 1) // 2 : len(ordered) // 2 + 1]
    return None if None in middle else statistics.mean(middle)


def import_seconds(repeats: int) -> dict:
    """Median wall-clock of ``python -c "import marl_manip.trainers.train"`` over ``repeats``."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import marl_manip.trainers.train"], check=True)
        times.append(time.perf_counter() - start)
    return {"median_s": round(statistics.median(times), 2), "runs_s": [round(t, 2) for t in times]}


def render(payload: dict) -> str:
    results = payload["results"]
    head = ["job", "episodes", "frames", "wall s", "1st episode s", "frames/s", "updates/s"]
    head += ["outside train", *PHASES]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, r in results["speed"].items():
        shares = [f"{100 * r['shares'].get(p, 0.0):.0f}%" for p in ("outside_train", *PHASES)]
        cells = [name, r["episodes"], r["frames"], f"{r['process_s']:.1f}"]
        cells += [f"{r['first_episode_s']:.1f}", f"{r['frames_per_s']:.0f}"]
        cells += [f"{r['updates_per_s']:.0f}", *shares]
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    if results.get("import"):
        median = results["import"]["median_s"]
        lines += ["", f"`import marl_manip.trainers.train`: {median:.2f} s (median)"]
    if results.get("reach"):
        lines += ["", "| job | seeds | s to first 0.9 (per seed) | episode | median s |"]
        lines.append("|---|---|---|---|---|")
        for name, r in results["reach"].items():
            per_seed = ", ".join("-" if t is None else f"{t:.0f}" for t in r["reach_s"])
            episodes = ", ".join("-" if e is None else str(e) for e in r["reach_episode"])
            median = "not reached" if r["median_s"] is None else f"{r['median_s']:.0f}"
            lines.append(f"| {name} | {len(r['seeds'])} | {per_seed} | {episodes} | {median} |")
        ratios = []
        for name, r in results["reach"].items():
            job, _, rev = name.partition("@")
            ours = results["reach"].get(job)
            if rev and ours and ours["median_s"] and r["median_s"]:
                ratio = ours["median_s"] / r["median_s"]
                ratios.append(f"- {job}: median s to first 0.9 {ratio:.2f}x that of {name}")
        lines += ["", *ratios] if ratios else []
    lines += ["", f"load average: {payload['load_average']}"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    speed_jobs = [name for name in JOBS if name not in REACH_ONLY]
    parser.add_argument("--jobs", nargs="*", choices=sorted(JOBS), default=speed_jobs)
    parser.add_argument("--reach-jobs", nargs="*", choices=sorted(JOBS), default=["default"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="reach seeds")
    parser.add_argument("--import-repeats", type=int, default=3, help="0: keep the file's")
    parser.add_argument("--runs", default=None, help="run directories (default: a temporary one)")
    parser.add_argument("--out-dir", default=None, help="results folder (benchmarks/results)")
    parser.add_argument("--notes", default="", help="a note kept in the results file")
    parser.add_argument("--summary", action="store_true", help="print the results file's tables")
    parser.add_argument("--quick", action="store_true", help="smoke run: one tiny planar job")
    parser.add_argument(
        "--baseline-tree",
        default=None,
        help="a checkout of an earlier revision: reach runs of it too",
    )
    args = parser.parse_args(argv)
    path = Path(args.out_dir or RESULTS_DIR) / "train_speed.json"
    if args.summary:
        print(render(read_results(path)))
        return
    jobs = {"quick": QUICK_JOB} if args.quick else {name: JOBS[name] for name in args.jobs}
    reach_jobs = jobs if args.quick else {name: JOBS[name] for name in args.reach_jobs}
    seeds = args.seeds[:1] if args.quick else args.seeds
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(args.runs or scratch).resolve()  # a baseline's runs start in its tree
        results = {"speed": {}}
        if args.import_repeats:
            results["import"] = import_seconds(1 if args.quick else args.import_repeats)
        for name, job in jobs.items():
            run = root / "speed" / name
            cmd = train_command((*job.overrides, f"episodes={job.episodes}"), run)
            watched = watch(cmd, run, stop_at_reach=False)
            summary = json.loads((run / "summary.json").read_text())
            results["speed"][name] = speed_record(summary, watched)
        results["reach"] = {}
        trees = {"": None}
        if args.baseline_tree:
            tree = Path(args.baseline_tree).resolve()
            trees[f"@{tree_revision(tree)}"] = tree
        for name, job in reach_jobs.items():
            watched = {label: [] for label in trees}
            for i, seed in enumerate(seeds):
                overrides = (*job.overrides, f"seed={seed}", f"episodes={job.reach_episodes}")
                if not args.quick:
                    overrides += ("eval_every_episodes=100", "eval_episodes=100")
                labels = list(trees) if i % 2 == 0 else list(trees)[::-1]  # alternating
                for label in labels:
                    run = root / "reach" / f"{name}{label}" / f"s{seed}"
                    cmd = train_command(overrides, run)
                    watched[label].append(watch(cmd, run, True, tree=trees[label]))
            for label, runs in watched.items():
                results["reach"][f"{name}{label}"] = reach_record(seeds, job.reach_episodes, runs)
    if path.is_file() and not args.quick:  # the jobs and measurements not rerun this time stay
        kept = read_results(path)
        results = {
            "import": results.get("import", kept["results"].get("import")),
            "speed": {**kept["results"]["speed"], **results["speed"]},
            "reach": {**kept["results"].get("reach", {}), **results["reach"]},
        }
        jobs = {**{n: JOBS[n] for n in kept["results"]["speed"] if n in JOBS}, **jobs}
    jobs_info = {
        name: {"overrides": list(j.overrides), "episodes": j.episodes} for name, j in jobs.items()
    }
    load = [round(x, 2) for x in (*load_before, *os.getloadavg())]
    out = write_results(
        "train_speed",
        results,
        out_dir=args.out_dir,
        jobs=jobs_info,
        load_average={"before": load[:3], "after": load[3:]},
        notes=args.notes,
    )
    print(render(read_results(out)))


if __name__ == "__main__":
    main()
