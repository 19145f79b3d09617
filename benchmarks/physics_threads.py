"""The dynamic env against its own physics on one thread, with torch at its default thread count.

Run::

    python benchmarks/physics_threads.py            # 64 envs, 3 alternations of the 3 rows
    python benchmarks/physics_threads.py --quick    # 4 envs, smoke run

Writes ``benchmarks/results/physics_threads.json`` (``--out-dir`` to change) and prints the table
BENCHMARKS.md shows, rendered from that file (:func:`render`).

Each row runs in a fresh Python process, so the script itself never sets torch's threads where a
row says "default" (the count torch picks at import: the cores):

- ``default`` / ``env``: ``CooperativeCarryEnv(dynamics="dynamic")`` as a user's script gets it,
  torch at its default threads;
- ``default`` / ``env, torch ops on the caller's threads`` (the baseline, kept only here): the
  same env with its torch ops run at the caller's thread count instead of on one thread;
- ``1`` / ``env``: after ``torch.set_num_threads(1)``, as the trainer sets it.

In each process the env takes ``--steps`` random-action steps of ``--num-envs`` instances on its
default physics threads (the cores) while every physics call it makes is recorded (the states,
controls and substeps it hands to MuJoCo), and right after each step its recorded calls are
replayed as a plain single-threaded loop of ``mj_setState`` + ``mj_step`` on one ``MjData`` (step
and replay side by side, so both see the same moment's load from other processes). ratio =
replay time / env time (above 1: the env, all its bookkeeping included, beats its own physics on
one thread). A process runs ``--passes`` such passes (the median ratio is kept), and the rows
alternate ``--rounds`` times (the median over rounds is reported), so a drift of the machine's
speed hits all rows. Each process records the load average before and after. Beside it, the
process CPU time (all its threads) of the env's steps over that of the replay: 1 when the env
costs its physics' CPU and nothing more, above it by what the env adds, spinning threads
included; load from other processes inflates it less than wall time.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402

NAME = "physics_threads"
TARGET_RATIO = 1.5  # env / its physics replayed on one thread, torch at its default threads
ROWS = {  # name: (torch threads, the env's torch ops on one thread)
    "default": ("default", True),
    "default_caller_threads": ("default", False),
    "one": (1, True),
}
LABELS = {
    "default": "env",
    "default_caller_threads": "env, torch ops on the caller's threads",
    "one": "env",
}


def measure_row(row: str, num_envs: int, steps: int, passes: int) -> dict:
    """One row in this process (see the module docstring): env steps/s, replay steps/s, ratio."""
    import mujoco
    import torch

    from marl_manip.envs import CooperativeCarryEnv

    threads, own_threads = ROWS[row]
    if threads != "default":
        torch.set_num_threads(threads)
    if not own_threads:
        CooperativeCarryEnv._own_torch_threads = lambda self: contextlib.nullcontext()
    load_before = os.getloadavg()
    env = CooperativeCarryEnv(num_envs=num_envs, seed=0, dynamics="dynamic")
    physics, model = env.physics, env.model
    calls = []
    advance = physics._advance

    def recorded_advance(ids, nstep):
        rows = slice(None) if ids is None else ids
        calls.append((physics._state[rows].copy(), physics._ctrl[rows].copy(), nstep))
        return advance(ids, nstep)

    physics._advance = recorded_advance
    gen = torch.Generator().manual_seed(0)
    actions = torch.randint(
        0, env.num_actions, (passes + 1, steps, num_envs, env.n_agents), generator=gen
    )
    data = mujoco.MjData(model)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS

    def replay(calls):
        for state, ctrl, nstep in calls:
            for s, c in zip(state, ctrl, strict=True):
                mujoco.mj_setState(model, data, s, full)
                data.ctrl[:] = c
                data.qacc_warmstart[:] = 0  # as the env's rollouts: a cold solver start
                mujoco.mj_step(model, data, nstep)

    env_s, replay_s, env_cpu, replay_cpu = [], [], [], []
    for p in range(passes + 1):  # the first pass warms up
        td = env.reset()
        env_time = replay_time = env_cpu_time = replay_cpu_time = 0.0
        for a in actions[p]:  # each step, then its physics replayed: the same moment's load
            calls.clear()
            td.set(("agents", "action"), a)
            start, cpu = time.perf_counter(), time.process_time()
            env.step(td).pop("next")
            env_time += time.perf_counter() - start
            env_cpu_time += time.process_time() - cpu
            start, cpu = time.perf_counter(), time.process_time()
            replay(calls)
            replay_time += time.perf_counter() - start
            replay_cpu_time += time.process_time() - cpu
        if p:
            env_s.append(env_time)
            replay_s.append(replay_time)
            env_cpu.append(env_cpu_time)
            replay_cpu.append(replay_cpu_time)
    env.close()
    ratios = [r / e for r, e in zip(replay_s, env_s, strict=True)]
    return {
        "row": row,
        "torch_threads": torch.get_num_threads(),
        "physics_threads": physics.threads,
        "num_envs": num_envs,
        "env_steps_per_s": num_envs * steps / statistics.median(env_s),
        "replay_steps_per_s": num_envs * steps / statistics.median(replay_s),
        "ratio": statistics.median(ratios),
        "cpu_ratio": statistics.median(e / r for e, r in zip(env_cpu, replay_cpu, strict=True)),
        "load_avg": {"before": load_before, "after": os.getloadavg()},
    }


def _child(row: str, num_envs: int, steps: int, passes: int) -> dict:
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": f"{root}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    env.pop("OMP_NUM_THREADS", None)  # torch's default count, not one inherited
    cmd = [sys.executable, __file__, "--row", row, "--num-envs", str(num_envs)]
    cmd += ["--steps", str(steps), "--passes", str(passes)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"row {row} failed:\n{proc.stdout}\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def render(payload: dict) -> str:
    """The markdown table of a ``physics_threads`` results file (what BENCHMARKS.md shows)."""
    st, res = payload["settings"], payload["results"]
    lines = [
        f"physics_threads: {st['num_envs']} envs, {st['steps']} steps a pass, median of "
        f"{st['rounds']} rounds of {st['passes']} passes; {payload['machine']['cpu']}, "
        f"{payload['machine']['cores']} cores",
        "",
        "| torch threads | env | physics threads | env steps/s | replay on 1 thread steps/s "
        "| env / replay | env CPU / replay CPU | load average |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        threads = ROWS[r["row"]][0]
        threads = f"default ({r['torch_threads']})" if threads == "default" else threads
        load = "-".join(f"{v:.1f}" for v in r["load_range"])
        lines.append(
            f"| {threads} | {LABELS[r['row']]} | {r['physics_threads']} "
            f"| {r['env_steps_per_s']:,.0f} | {r['replay_steps_per_s']:,.0f} "
            f"| {r['ratio']:.2f} | {r['cpu_ratio']:.2f} | {load} |"
        )
    default = next(r for r in res["rows"] if r["row"] == "default")
    lines += [
        "",
        f"env / replay >= {res['target_ratio']} with torch at its default threads: "
        f"{'yes' if default['ratio'] >= res['target_ratio'] else 'no'} ({default['ratio']:.2f})",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="4 envs, 3 steps, 1 round")
    parser.add_argument("--num-envs", type=int, default=None, help="default 64")
    parser.add_argument("--steps", type=int, default=None, help="env steps a pass (default 20)")
    parser.add_argument("--passes", type=int, default=3, help="env/replay pairs a process")
    parser.add_argument("--rounds", type=int, default=None, help="alternations of the rows")
    parser.add_argument("--out-dir", default=None, help="default benchmarks/results")
    parser.add_argument("--row", choices=sorted(ROWS), help=argparse.SUPPRESS)  # one row, here
    args = parser.parse_args()
    num_envs = args.num_envs or (4 if args.quick else 64)
    steps = args.steps or (3 if args.quick else 20)
    if args.row:
        print(json.dumps(measure_row(args.row, num_envs, steps, args.passes)))
        return
    rounds = args.rounds or (1 if args.quick else 3)
    runs = {row: [] for row in ROWS}
    for _ in range(rounds):
        for row in ROWS:
            runs[row].append(_child(row, num_envs, steps, args.passes))
            print(row, json.dumps(runs[row][-1]), flush=True)
    rows = []
    for row, results in runs.items():
        loads = [
            v for r in results for v in (r["load_avg"]["before"][0], r["load_avg"]["after"][0])
        ]
        rows.append(
            {
                "row": row,
                "torch_threads": results[0]["torch_threads"],
                "physics_threads": results[0]["physics_threads"],
                **{
                    k: statistics.median(r[k] for r in results)
                    for k in ("env_steps_per_s", "replay_steps_per_s", "ratio", "cpu_ratio")
                },
                "ratios": [r["ratio"] for r in results],
                "load_range": [min(loads), max(loads)],
            }
        )
    settings = {
        "quick": args.quick,
        "num_envs": num_envs,
        "steps": steps,
        "passes": args.passes,
        "rounds": rounds,
    }
    results = {"rows": rows, "target_ratio": TARGET_RATIO}
    path = write_results(NAME, results, out_dir=args.out_dir, settings=settings)
    print(render(read_results(path)))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
