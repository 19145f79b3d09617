"""Env steps per second of CooperativeCarryEnv against bare MuJoCo loops, measured in the same run.

Kinematic mode (torch forward kinematics on ``--device``) is compared with a bare single-threaded
Python loop calling ``mujoco.mj_kinematics`` on as many ``MjData``; dynamic mode (MuJoCo stepped
by ``mujoco.rollout`` on ``physics_threads`` threads) with a bare single-threaded loop calling
``mujoco.mj_step(model, data, substeps)``. Nothing else runs in the baselines: ratio = env / bare
(1.0 = the env costs nothing beyond the physics, above 1 = faster than the bare loop). Beside each
dynamic row, the env's physics alone on as many threads (one bare ``mujoco.rollout`` call as the
env makes it, from the env's reset states: ``rollout_steps_per_s``) bounds what that env can reach.
A timed env step is ``env.step(td)`` on a tensordict holding the observation and action only, as in
a rollout (the ``"next"`` it returns is popped before the next call). Env and
bare loop alternate three times and the medians are kept, so drifts of the machine's speed hit
both. Writes ``benchmarks/results/env_throughput.json`` (with the load average before and after).

    python benchmarks/env_throughput.py                  # full table (torch 1 thread)
    python benchmarks/env_throughput.py --quick          # smoke run
    python benchmarks/env_throughput.py --table benchmarks/results/env_throughput.json
    python benchmarks/env_throughput.py --device cuda --kinematic-sizes 4096,16384 \\
        --dynamic-sizes 64 --physics-threads 1,16
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mujoco import rollout  # noqa: E402
from results_io import read_results, write_results  # noqa: E402

from marl_manip.envs import CooperativeCarryEnv  # noqa: E402

NAME = "env_throughput"


def _rate(fn, batch: int, min_time: float) -> float:
    """Env steps per second of ``fn`` (one call = ``batch`` steps), over at least ``min_time``."""
    fn()  # warm-up
    n, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < min_time:
        fn()
        n += 1
    return batch * n / elapsed


def _interleaved(fns: dict, batch: int, min_time: float, between=None, rounds: int = 3) -> dict:
    rates = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            rates[name].append(_rate(fn, batch, min_time))
            if between is not None:
                between()
    return {name: float(np.median(r)) for name, r in rates.items()}


def _env_and_actions(num_envs: int, device: str, **kw):
    env = CooperativeCarryEnv(num_envs=num_envs, seed=0, device=device, **kw)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    actions = torch.randint(0, env.num_actions, (num_envs, env.n_agents), generator=gen)
    td.set(("agents", "action"), actions.to(env.device or "cpu"))
    return env, td


def _step(env: CooperativeCarryEnv, td) -> None:
    """One ``env.step`` on ``td`` holding the observation and action only, as a rollout's or a
    collector's step gets it: the ``"next"`` it returns is popped again (left in, the next call
    would merge it in as a preset ``"next"``, a cost no rollout pays)."""
    env.step(td).pop("next")


def measure_kinematic(num_envs: int, device: str, datas: list | None, min_time: float) -> dict:
    env, td = _env_and_actions(num_envs, device)
    fns = {"env": lambda: _step(env, td)}
    if datas is not None:
        model, instances = env.model, datas[:num_envs]

        def bare():
            for data in instances:
                mujoco.mj_kinematics(model, data)

        fns["bare"] = bare
    sync = torch.cuda.synchronize if device.startswith("cuda") else None
    if sync is not None:
        step = fns["env"]
        fns["env"] = lambda: (step(), sync())
    rates = _interleaved(fns, num_envs, min_time)
    env.close()
    bare = rates.get("bare")
    return {
        "dynamics": "kinematic",
        "num_envs": num_envs,
        "physics_threads": None,
        "env_steps_per_s": rates["env"],
        "bare_steps_per_s": bare,
        "ratio": rates["env"] / bare if bare else None,
    }


def measure_dynamic(
    num_envs: int, threads: list[int], device: str, min_time: float, rounds: int, **env_kw
) -> list:
    """Dynamic rows at ``num_envs``, one per physics thread count; ``env_kw``: the task's
    settings (default: :class:`~marl_manip.envs.CarryConfig`'s)."""
    envs = {
        t: _env_and_actions(num_envs, device, dynamics="dynamic", physics_threads=t, **env_kw)
        for t in threads
    }
    env0 = envs[threads[0]][0]
    model, substeps = env0.model, env0.config.substeps
    datas = [mujoco.MjData(model) for _ in range(num_envs)]
    rollouts = {t: _BareRollout(model, num_envs, substeps, t) for t in threads}

    def start_from_the_envs_reset():  # the bare loop's and the bare rollouts' states
        for src, dst in zip(env0.physics.datas, datas, strict=True):
            dst.qpos[:], dst.qvel[:], dst.ctrl[:] = src.qpos, src.qvel, src.ctrl
        for r in rollouts.values():
            r.load(datas)

    start_from_the_envs_reset()

    def bare():
        for data in datas:
            mujoco.mj_step(model, data, substeps)

    fns = {
        "bare": bare,
        **{t: (lambda e=e, d=d: _step(e, d)) for t, (e, d) in envs.items()},
        **{("rollout", t): r for t, r in rollouts.items()},
    }

    def reset_all():  # keep the episodes alive and the arms in their workspace
        for env, _ in envs.values():
            env.reset()
        start_from_the_envs_reset()

    rates = _interleaved(fns, num_envs, min_time, between=reset_all, rounds=rounds)
    for env, _ in envs.values():
        env.close()
    for r in rollouts.values():
        r.close()
    return [
        {
            "dynamics": "dynamic",
            "num_envs": num_envs,
            "physics_threads": t,
            "env_steps_per_s": rates[t],
            "bare_steps_per_s": rates["bare"],
            "ratio": rates[t] / rates["bare"],
            "rollout_steps_per_s": rates[("rollout", t)],
        }
        for t in threads
    ]


class _BareRollout:
    """The dynamic env's physics with nothing else: one ``mujoco.rollout`` call of ``substeps``
    on ``threads`` threads (as the env's :class:`~marl_manip.envs.batched_physics.BatchedPhysics`
    makes it: persistent pool, preallocated arrays, ``skip_checks``, ``chunk_size=1``, a cold
    solver start) from fixed states: what an env step on that many threads cannot beat."""

    def __init__(self, model, num_envs: int, substeps: int, threads: int) -> None:
        self.model, self.nstep = model, substeps
        nstate = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.pool = rollout.Rollout(nthread=threads if threads > 1 else 0)
        self.scratch = [mujoco.MjData(model) for _ in range(threads)]
        self.models = [model] * num_envs
        self.state0 = np.zeros((num_envs, nstate))
        self.ctrl = np.zeros((num_envs, substeps, model.nu))
        self.states = np.zeros((num_envs, substeps, nstate))
        self.warmstart = np.zeros((num_envs, model.nv))

    def load(self, datas: list) -> None:
        for i, data in enumerate(datas):
            mujoco.mj_getState(
                self.model, data, self.state0[i], mujoco.mjtState.mjSTATE_FULLPHYSICS
            )
            self.ctrl[i] = data.ctrl

    def __call__(self) -> None:
        self.pool.rollout(
            self.models,
            self.scratch,
            self.state0,
            self.ctrl,
            skip_checks=True,
            nstep=self.nstep,
            initial_warmstart=self.warmstart,
            state=self.states,
            sensordata=None,
            chunk_size=1,
        )

    def close(self) -> None:
        self.pool.close()


def markdown(rows: list) -> str:
    """The results as the table BENCHMARKS.md shows."""
    lines = [
        "| dynamics | num_envs | physics threads | env steps/s | bare loop steps/s | env / bare "
        "| bare rollout / bare |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        bare = f"{r['bare_steps_per_s']:,.0f}" if r["bare_steps_per_s"] else "-"
        ratio = f"{r['ratio']:.2f}" if r["ratio"] else "-"
        threads = r["physics_threads"] or "-"
        ceiling = r.get("rollout_steps_per_s")  # dynamic rows only
        ceiling = f"{ceiling / r['bare_steps_per_s']:.2f}" if ceiling else "-"
        lines.append(
            f"| {r['dynamics']} | {r['num_envs']:,} | {threads} | {r['env_steps_per_s']:,.0f} "
            f"| {bare} | {ratio} | {ceiling} |"
        )
    return "\n".join(lines)


def _sizes(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v]


def main() -> None:
    cores = len(os.sched_getaffinity(0))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short smoke run")
    parser.add_argument(
        "--out-dir", default=None, help="results folder (default benchmarks/results)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--device", default="cpu", help="the env's torch device")
    parser.add_argument("--kinematic-sizes", type=_sizes, default=None)
    parser.add_argument("--dynamic-sizes", type=_sizes, default=None)
    parser.add_argument(
        "--physics-threads", type=_sizes, default=None, help=f"dynamic mode (default 1,{cores})"
    )
    parser.add_argument(
        "--bare-max-envs",
        type=int,
        default=4096,
        help="largest batch given a bare mj_kinematics baseline (an MjData per instance)",
    )
    parser.add_argument(
        "--dynamic-env",
        default=None,
        help="dynamic rows in this env config's task (configs/env/NAME.yaml, e.g. sawyer2_dynamic; "
        "default: CarryConfig's, 20 substeps) and results file env_throughput_NAME.json",
    )
    parser.add_argument(
        "--dynamic-rounds", type=int, default=3, help="dynamic rows: alternations (medians kept)"
    )
    parser.add_argument("--table", default=None, help="print a results file's table and exit")
    args = parser.parse_args()
    if args.table:
        print(markdown(read_results(args.table)["results"]))
        return
    torch.set_num_threads(args.threads)
    kinematic = args.kinematic_sizes or ([16, 64] if args.quick else [64, 256, 1024, 4096])
    dynamic = args.dynamic_sizes or ([4] if args.quick else [16, 64])
    threads = args.physics_threads or sorted({1, max(cores, 2)})
    min_time = 0.02 if args.quick else 0.5
    load_before = os.getloadavg()

    rows = []
    proto = CooperativeCarryEnv(num_envs=1, seed=0)
    bare_n = min(max(kinematic), args.bare_max_envs)
    datas = [mujoco.MjData(proto.model) for _ in range(bare_n)]
    for data in datas:
        data.qpos[:] = proto.task.home_qpos.reshape(-1).numpy()
    for num_envs in kinematic:
        r = measure_kinematic(
            num_envs, args.device, datas if num_envs <= bare_n else None, min_time
        )
        rows.append(r)
        print(markdown([r]).splitlines()[-1], flush=True)
    del datas
    env_kw = {}
    if args.dynamic_env:
        from marl_manip.trainers.config import load_config

        env_kw = load_config([f"env={args.dynamic_env}"]).carry_kwargs()
        env_kw = {k: v for k, v in env_kw.items() if k not in ("dynamics", "physics_threads")}
    dynamic_config = CooperativeCarryEnv(num_envs=1, dynamics="dynamic", **env_kw).config
    for num_envs in dynamic:
        for r in measure_dynamic(
            num_envs, threads, args.device, min_time, args.dynamic_rounds, **env_kw
        ):
            rows.append(r)
            print(markdown([r]).splitlines()[-1], flush=True)
    load_after = os.getloadavg()
    path = write_results(
        NAME if not args.dynamic_env else f"{NAME}_{args.dynamic_env}",
        rows,
        device=args.device,
        out_dir=args.out_dir,
        settings={
            "quick": args.quick,
            "torch_threads": args.threads,
            "min_time_s": min_time,
            "substeps": proto.config.substeps,
            "dynamic_env": args.dynamic_env,
            "dynamic_rounds": args.dynamic_rounds,
            "dynamic_substeps": dynamic_config.substeps,
            "dynamic_dt": dynamic_config.dt,
            "dynamic_observation": dynamic_config.observation,
            "robot": proto.config.robot,
            "n_agents": proto.config.n_agents,
        },
        load_avg={"before": load_before, "after": load_after},
    )
    print(markdown(rows))
    print(f"load average before {load_before}, after {load_after}; wrote {path}")


if __name__ == "__main__":
    main()
