"""Env steps per second of CooperativeCarryEnv against the physics floor, measured in the same run.

The floor is a bare Python loop over the same number of ``MjData`` calling ``mujoco.mj_kinematics``
(kinematic mode) or ``mujoco.mj_step`` ``substeps`` times (dynamic mode), nothing else. A second
floor, "floor+io", also writes the joints and reads the end effectors as any step must. The ratio
env/floor is reported (1.0 = the env costs nothing beyond the physics).

    python benchmarks/env_throughput.py            # full table
    python benchmarks/env_throughput.py --quick    # smoke run
"""

from __future__ import annotations

import argparse
import platform
import time

import mujoco
import numpy as np
import torch

from marl_manip.envs import CooperativeCarryEnv


def _rate(fn, batch: int, min_time: float) -> float:
    fn()  # warm-up
    n, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < min_time:
        fn()
        n += 1
    return batch * n / elapsed


def measure(dynamics: str, num_envs: int, min_time: float) -> dict:
    env = CooperativeCarryEnv(num_envs=num_envs, dynamics=dynamics, seed=0)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    actions = torch.randint(0, env.num_actions, (num_envs, env.n_agents), generator=gen)
    td.set(("agents", "action"), actions)
    model = env.physics.model
    datas = [mujoco.MjData(model) for _ in range(num_envs)]
    for src, dst in zip(env.physics.datas, datas, strict=True):
        dst.qpos[:], dst.ctrl[:] = src.qpos, src.ctrl
    substeps = env.config.substeps
    qadr, sites = env._idx["qpos_adr"], env._idx["ee_site_ids"]
    q = np.array([d.qpos[qadr] for d in datas])
    ee = np.zeros((num_envs, len(sites), 3))

    if dynamics == "kinematic":

        def floor():
            for d in datas:
                mujoco.mj_kinematics(model, d)

        def floor_io():
            for i, d in enumerate(datas):
                d.qpos[qadr] = q[i]
                mujoco.mj_kinematics(model, d)
                ee[i] = d.site_xpos[sites]
    else:

        def floor():
            for d in datas:
                for _ in range(substeps):
                    mujoco.mj_step(model, d)

        def floor_io():
            for i, d in enumerate(datas):
                d.ctrl[:] = q[i]
                for _ in range(substeps):
                    mujoco.mj_step(model, d)
                ee[i] = d.site_xpos[sites]

    def env_step():
        env.step(td)

    # Interleave to share any drift of the machine's speed between the three.
    rates = {"env": [], "floor": [], "floor_io": []}
    for _ in range(3):
        rates["floor"].append(_rate(floor, num_envs, min_time))
        rates["floor_io"].append(_rate(floor_io, num_envs, min_time))
        rates["env"].append(_rate(env_step, num_envs, min_time))
        if (
            dynamics == "dynamic"
        ):  # keep the episodes alive: a long dynamic run ends them by horizon
            env.reset()
    med = {k: float(np.median(v)) for k, v in rates.items()}
    env.close()
    return {
        "dynamics": dynamics,
        "num_envs": num_envs,
        **med,
        "ratio": med["env"] / med["floor"],
        "ratio_io": med["env"] / med["floor_io"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short smoke run")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    sizes = (1, 16) if args.quick else (1, 16, 64, 256)
    min_time = 0.05 if args.quick else 0.5
    print(
        f"# env_throughput ({platform.processor() or platform.machine()}, "
        f"torch threads={args.threads})"
    )
    print(
        "| dynamics | num_envs | env steps/s | floor steps/s | floor+io steps/s | env/floor "
        "| env/(floor+io) |"
    )
    print("|---|---|---|---|---|---|---|")
    for dynamics in ("kinematic", "dynamic"):
        for num_envs in sizes:
            r = measure(dynamics, num_envs, min_time)
            print(
                f"| {dynamics} | {num_envs} | {r['env']:,.0f} | {r['floor']:,.0f} "
                f"| {r['floor_io']:,.0f} "
                f"| {r['ratio']:.2f} | {r['ratio_io']:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
