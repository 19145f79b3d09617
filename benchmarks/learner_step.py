"""One learner update of NashQLoss against IndependentQLoss, with the default task's shapes.

Run::

    .venv/bin/python benchmarks/learner_step.py            # 100 timed updates per method
    .venv/bin/python benchmarks/learner_step.py --quick    # 20 timed updates
    .venv/bin/python benchmarks/learner_step.py --device cuda
    .venv/bin/python benchmarks/learner_step.py --independent-params

Writes ``benchmarks/results/learner_step.json`` (``learner_step_independent.json`` with
``--independent-params``; ``--out-dir``/``--name`` to change) through ``results_io.write_results``
and prints the table BENCHMARKS.md shows, rendered from that file (:func:`render`).

What is measured: the wall time of one update — loss forward (online Q at s, target Q at s' and,
for NashQLoss, the stage-game solve of all ``batch`` next states), backward, Adam step and the
SoftUpdate of the target parameters — at batch 256 with the default task's shapes (obs_dim 22,
2 agents, 15 actions: a 225-entry joint-action head). Both networks are 2 hidden layers of 256
(ReLU) through TorchRL's ``MultiAgentMLP``, shared by the agents unless
``--independent-params``; IndependentQLoss with
``double_dqn=True``. The two methods alternate update by update after ``--warmup`` updates each,
so load from other processes hits both alike; the table gives the median and mean per update,
the ratio of medians and NashQLoss's share of time in the Nash operator (the loss's
``("nash", "solve_time")`` over the update's time). ``--data carry`` feeds transitions of the
real CooperativeCarryEnv (random policy) instead of Gaussian observations; the solver's cost
depends on how many stage games have pure equilibria, reported as ``pure``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import MultiAgentMLP
from torchrl.objectives import SoftUpdate

from marl_manip.losses import IndependentQLoss, NashQLoss
from marl_manip.modules import JointQNet

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402

OBS, ACTION = ("agents", "observation"), ("agents", "action")
OBS_DIM, N_AGENTS, N_ACTIONS, BATCH, DEPTH, NUM_CELLS = 22, 2, 15, 256, 2, 256
TARGET_RATIO = 2.0


def synthetic_batch(batch: int, device, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    group = [batch, N_AGENTS]
    td = TensorDict(
        {
            "agents": TensorDict(
                {
                    "observation": torch.randn(*group, OBS_DIM, generator=g),
                    "action": torch.randint(N_ACTIONS, group, generator=g),
                },
                group,
            ),
            "next": TensorDict(
                {
                    "agents": TensorDict(
                        {
                            "observation": torch.randn(*group, OBS_DIM, generator=g),
                            "reward": torch.randn(*group, 1, generator=g),
                        },
                        group,
                    ),
                    "done": torch.zeros(batch, 1, dtype=torch.bool),
                    "terminated": torch.zeros(batch, 1, dtype=torch.bool),
                },
                [batch],
            ),
        },
        [batch],
    )
    return td.to(device)


def carry_batch(batch: int, device, seed: int = 0) -> TensorDict:
    from marl_manip.envs import CooperativeCarryEnv

    steps = 8
    env = CooperativeCarryEnv(num_envs=batch // steps, seed=seed)
    data = env.rollout(steps, break_when_any_done=False).reshape(-1)
    return data.to(device)


def build(method: str, device, share_params: bool):
    if method == "IndependentQLoss":
        net = MultiAgentMLP(
            OBS_DIM,
            N_ACTIONS,
            N_AGENTS,
            centralized=False,
            share_params=share_params,
            depth=DEPTH,
            num_cells=NUM_CELLS,
            activation_class=torch.nn.ReLU,
            device=device,
        )
        qnet = TensorDictModule(net, in_keys=[OBS], out_keys=[("agents", "action_value")])
        loss = IndependentQLoss(qnet, double_dqn=True)
    else:
        net = JointQNet(
            OBS_DIM,
            N_ACTIONS,
            N_AGENTS,
            depth=DEPTH,
            num_cells=NUM_CELLS,
            share_params=share_params,
            device=device,
        )
        qnet = TensorDictModule(net, in_keys=[OBS], out_keys=[("agents", "joint_action_value")])
        loss = NashQLoss(qnet)
    loss.make_value_estimator(gamma=0.99)
    return loss, SoftUpdate(loss, tau=0.005), torch.optim.Adam(loss.parameters(), lr=1e-3)


def update(loss, updater, optim, data, device) -> tuple[float, float, float]:
    """(seconds, solver seconds, pure fraction) of one learner update."""
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    out = loss(data)
    optim.zero_grad()
    out["loss"].backward()
    optim.step()
    updater.step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    elapsed = time.perf_counter() - start
    if "nash" in out.keys():
        return elapsed, float(out["nash", "solve_time"]), float(out["nash", "pure_frac"])
    return elapsed, 0.0, float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="20 timed updates instead of 100")
    parser.add_argument("--updates", type=int, default=None, help="timed updates per method")
    parser.add_argument("--warmup", type=int, default=10, help="untimed updates per method")
    parser.add_argument("--batch", type=int, default=BATCH)
    parser.add_argument("--data", choices=("random", "carry"), default="random")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=os.cpu_count(), help="torch threads")
    parser.add_argument(
        "--independent-params",
        action="store_true",
        help="one MLP per agent (share_params=False): the agents' joint Q are "
        "then unrelated, so the stage games are general-sum with many mixed "
        "equilibria (the solver's hard case)",
    )
    parser.add_argument(
        "--out-dir", default=None, help="where the results file goes (default benchmarks/results)"
    )
    parser.add_argument(
        "--name",
        default=None,
        help="results file name (default learner_step, learner_step_independent with "
        "--independent-params)",
    )
    args = parser.parse_args()
    if args.name is None:
        args.name = "learner_step_independent" if args.independent_params else "learner_step"
    n_updates = args.updates or (20 if args.quick else 100)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    make = synthetic_batch if args.data == "random" else carry_batch
    data = make(args.batch, device)

    methods = ("IndependentQLoss", "NashQLoss")
    built = {m: build(m, device, share_params=not args.independent_params) for m in methods}
    times = {m: [] for m in methods}
    solve = {m: [] for m in methods}
    pure = []
    for i in range(args.warmup + n_updates):
        for m in methods:
            t, s, p = update(*built[m], data.clone(), device)
            if i >= args.warmup:
                times[m].append(t)
                solve[m].append(s)
                if m == "NashQLoss":
                    pure.append(p)

    rows = []
    base = statistics.median(times["IndependentQLoss"])
    for m in methods:
        med = statistics.median(times[m])
        rows.append(
            {
                "method": m,
                "median_ms": round(1e3 * med, 3),
                "mean_ms": round(1e3 * statistics.mean(times[m]), 3),
                "ratio_median": round(med / base, 3),
                "operator_share": round(sum(solve[m]) / sum(times[m]), 3)
                if m == "NashQLoss"
                else None,
                "pure_frac": round(statistics.mean(pure), 3) if m == "NashQLoss" else None,
            }
        )
    ratio = statistics.median(times["NashQLoss"]) / base
    settings = {
        "batch": args.batch,
        "obs_dim": OBS_DIM,
        "n_agents": N_AGENTS,
        "n_actions": N_ACTIONS,
        "mlp": f"{DEPTH}x{NUM_CELLS} ReLU",
        "params": "independent" if args.independent_params else "shared",
        "data": args.data,
        "updates": n_updates,
        "warmup": args.warmup,
        "torch_threads": args.threads,
    }
    results = {"rows": rows, "ratio": round(ratio, 3), "target_ratio": TARGET_RATIO}
    path = write_results(
        args.name, results, device=str(device), out_dir=args.out_dir, settings=settings
    )
    print(render(read_results(path)))
    print(f"wrote {path}")


def render(payload: dict) -> str:
    """The markdown table of a ``learner_step`` results file (what BENCHMARKS.md shows)."""
    res, st = payload["results"], payload["settings"]
    lines = [
        f"learner_step: batch {st['batch']}, {st['n_agents']} agents, {st['n_actions']} actions, "
        f"MLP {st['mlp']} ({st['params']} params), data={st['data']}, "
        f"{st['updates']} timed updates after {st['warmup']} warm-up, "
        f"torch threads {st['torch_threads']}; {payload['machine']['cpu']}",
        "",
        "| method | median ms/update | mean ms/update | ratio (median) | operator share | pure |",
        "|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        share = "-" if r["operator_share"] is None else f"{100 * r['operator_share']:.0f}%"
        pure = "-" if r["pure_frac"] is None else f"{r['pure_frac']:.2f}"
        lines.append(
            f"| {r['method']} | {r['median_ms']:.2f} | {r['mean_ms']:.2f} | "
            f"{r['ratio_median']:.2f} | {share} | {pure} |"
        )
    verdict = "meets" if res["ratio"] <= res["target_ratio"] else "misses"
    lines.append("")
    lines.append(
        f"NashQLoss / IndependentQLoss = {res['ratio']:.2f} "
        f"({verdict} the target <= {res['target_ratio']})"
    )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
