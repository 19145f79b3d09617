"""Lost collector workers survived: SIGKILL a worker mid-run and see the run finish its budget.

Each run is ``marl-manip train`` in a child process (a small planar task, two collector workers of
four envs), with ``--faults`` SIGKILLs of one collector worker (a ``multiprocess`` worker process,
or a ``ray::Collector`` actor process of the run's own local Ray) among the trainer's descendants,
once the run's episode log reaches each of the ``--kill-at`` episode counts (plus a seeded random
delay of up to half a second, so that the kill lands anywhere in a batch). Per run it records:
finished (exit status 0 with the whole budget logged, every episode once), the restarts the run
logged, the episodes it dropped (``episodes_dropped`` of ``summary.json``: episodes whose first
frames had been delivered when their collector was lost, so they never ended) and, per fault,
the time to recover: from the kill to the run's one-line restart warning (detection plus rebuild;
the warning is printed once the new collector is built). Writes
``benchmarks/results/fault_recovery.json`` (with the load average before and after).

    python benchmarks/fault_recovery.py                 # both collectors, 3 runs each
    python benchmarks/fault_recovery.py --quick         # one multiprocess run, one fault
    python benchmarks/fault_recovery.py --table benchmarks/results/fault_recovery.json
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402

NAME = "fault_recovery"
ROOT = Path(__file__).resolve().parents[1]
RUN = [
    "env=planar2",
    "env.num_envs=4",
    "env.horizon=20",
    "collector.num_workers=2",
    "collector.frames_per_batch=40",
    "collector.init_random_frames=40",
    "algo.batch_size=32",
    "algo.hidden=[32,32]",
    "eval_every_episodes=1000",
    "eval_episodes=4",
    "checkpoint_every_episodes=1000",
    "logger=csv",
    "logger.video=false",
    "progress=false",
]
RESTART_LINE = "collector rebuilt with the current policy weights"
RUN_TIMEOUT_S = 900.0


def descendant_pids(root: int) -> list[int]:
    """Every live process below ``root`` in the process tree (from ``/proc``)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])  # "pid (comm) state ppid"
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(stat.parent.name))
    found, stack = [], list(children.get(root, []))
    while stack:
        pid = stack.pop()
        found.append(pid)
        stack += children.get(pid, [])
    return sorted(found)


def collector_workers(root: int, kind: str) -> list[int]:
    """The collector worker processes of the trainer ``root``: its ``multiprocessing`` children
    (``kind="multiprocess"``) or the ``ray::Collector`` actors of its local Ray."""
    workers = []
    for pid in descendant_pids(root):
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if kind == "ray" and cmdline.startswith(b"ray::Collector"):
            workers.append(pid)
        elif kind == "multiprocess" and b"multiprocessing.spawn" in cmdline:
            workers.append(pid)
    return workers


def _episodes_logged(run_dir: Path) -> int:
    try:
        return max(len((run_dir / "episodes.csv").read_text().splitlines()) - 1, 0)
    except OSError:
        return 0


def run_once(kind: str, episodes: int, kill_at: list[int], seed: int, work: Path) -> dict:
    """One run of ``kind`` with a SIGKILL of one collector worker at each ``kill_at`` count."""
    run_dir = work / f"{kind}_{seed}"
    cmd = [sys.executable, "-m", "marl_manip.cli", "train", *RUN, f"collector={kind}"]
    cmd += [f"episodes={episodes}", f"seed={seed}", f"run_dir={run_dir}"]
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    restarts_at: list[float] = []
    stderr: list[str] = []

    def read_stderr() -> None:
        for line in proc.stderr:
            stderr.append(line)
            if RESTART_LINE in line:
                restarts_at.append(time.monotonic())

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    rng = random.Random(seed)
    kills: list[float] = []
    deadline = time.monotonic() + RUN_TIMEOUT_S
    for threshold in kill_at:
        while proc.poll() is None and time.monotonic() < deadline:
            workers = collector_workers(proc.pid, kind)
            if _episodes_logged(run_dir) >= threshold and workers:
                time.sleep(rng.uniform(0.0, 0.5))
                workers = collector_workers(proc.pid, kind)
                if workers:
                    os.kill(rng.choice(workers), signal.SIGKILL)
                    kills.append(time.monotonic())
                    break
            time.sleep(0.02)
        while len(restarts_at) < len(kills) and proc.poll() is None:  # one fault at a time
            time.sleep(0.05)
    try:
        returncode = proc.wait(timeout=max(deadline - time.monotonic(), 1.0))
    except subprocess.TimeoutExpired:
        proc.kill()
        returncode = proc.wait()
    reader.join(timeout=10)
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    logged = _episodes_logged(run_dir)
    return {
        "kind": kind,
        "seed": seed,
        "faults": len(kills),
        "kill_at_episodes": kill_at[: len(kills)],
        "returncode": returncode,
        "finished": returncode == 0 and summary.get("episodes", -1) == logged >= episodes,
        "episodes": logged,
        "restarts": summary.get("collector_restarts"),
        "episodes_dropped": summary.get("episodes_dropped"),
        "recover_s": [round(r - k, 2) for k, r in zip(kills, restarts_at, strict=False)],
        "last_error": next((ln.strip() for ln in reversed(stderr) if "error:" in ln), None),
    }


def render(payload: dict) -> str:
    """The BENCHMARKS.md table: one row per collector kind."""
    lines = [
        "| collector | runs | faults injected (SIGKILL of one worker, at episodes) | runs "
        "finished | restarts logged | episodes dropped (all runs) | per fault | time to recover, "
        "s (median, max) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for kind in payload["kinds"]:
        runs = [r for r in payload["results"] if r["kind"] == kind]
        faults = sum(r["faults"] for r in runs)
        dropped = sum(r["episodes_dropped"] or 0 for r in runs)
        recover = [s for r in runs for s in r["recover_s"]]
        at = ", ".join(str(e) for e in payload["kill_at"])
        lines.append(
            f"| {kind} | {len(runs)} | {faults} ({len(payload['kill_at'])} per run, at {at}) | "
            f"{sum(r['finished'] for r in runs)} of {len(runs)} | "
            f"{sum(r['restarts'] or 0 for r in runs)} | {dropped} | "
            + (f"{dropped / faults:.1f} | " if faults else "- | ")
            + (f"{np.median(recover):.1f}, {max(recover):.1f} |" if recover else "- |")
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kinds", default="multiprocess,ray")
    parser.add_argument("--runs", type=int, default=3, help="runs per collector kind")
    parser.add_argument("--episodes", type=int, default=48, help="each run's budget")
    parser.add_argument("--kill-at", default="8,24", help="episode counts at which to kill")
    parser.add_argument("--quick", action="store_true", help="one multiprocess run, one fault")
    parser.add_argument("--out-dir", default=None)
    parser.add_argument("--table", default=None, help="print the table of a results file")
    args = parser.parse_args()
    if args.table:
        print(render(read_results(args.table)))
        return
    kinds = ["multiprocess"] if args.quick else args.kinds.split(",")
    kill_at = [8] if args.quick else [int(e) for e in args.kill_at.split(",")]
    runs, episodes = (1, 16) if args.quick else (args.runs, args.episodes)
    results, load_before = [], os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="fault_recovery") as work:
        for kind in kinds:
            for seed in range(runs):
                results.append(run_once(kind, episodes, kill_at, seed, Path(work)))
                print(json.dumps(results[-1]), flush=True)
    payload = {"kinds": kinds, "kill_at": kill_at, "episodes": episodes}
    payload["load_avg"] = {"before": load_before, "after": os.getloadavg()}
    path = write_results(NAME, results, out_dir=args.out_dir, **payload)
    print(render(read_results(path)))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
