"""One learner update of the trainer's algorithms, against the previous network and loss path.

Run::

    python benchmarks/learner_update.py             # 60 timed updates per path and cell
    python benchmarks/learner_update.py --quick     # 6 timed updates

Writes ``benchmarks/results/learner_update.json`` (``--out-dir``/``--name`` to change) through
``results_io.write_results`` and prints the table BENCHMARKS.md shows, rendered from that file
(:func:`render`).

What is measured: the wall time of one update as the trainer runs it (``marl_manip.trainers.
train``: replay ``sample()``, loss forward, backward, gradient clipping, Adam step, target
update), with the trainer's own objects (``build_algorithm``, ``make_optimizer``,
``make_replay_buffer``) for four cells of the default config: DA-RL at 2 and 6 arms, GT-RL with
the full joint table at 2 arms and with rank-1 pair tables at 6. Torch runs on ``--threads``
(default 1, the trainer's ``torch_threads``).

Each cell is built twice from the same seed, so both paths start from the same weights and
draw the same batches:

- ``new``: the package as it is (``AgentMLP``'s layers as batched products; the losses run the
  online network and a target copy bound to the target parameters, nothing swapped per call;
  the Nash-Q prediction computes only the taken joint action's output; the fused Adam; the
  uniform buffer's own ``sample()``; the trainer's ``clip_grad_norm_`` on its list of the
  parameters; ``PolyakUpdate``);
- ``previous`` (the baseline, kept only here): ``AgentMLP`` over TorchRL's ``MultiAgentMLP``
  (``vmap`` and the parameters swapped in per call) and the loss path that swapped the online
  or target parameters into the network for every forward, let the value estimator swap the
  target parameters in for the next-state value, and computed the whole joint table for the
  Nash-Q prediction; the multi-tensor (``foreach``) Adam, TorchRL's ``sample()`` of the
  replay buffer (``TensorDictReplayBuffer.sample``), torch's ``clip_grad_norm_`` on the
  parameters walked at each call and TorchRL's ``SoftUpdate``.

The two paths alternate update by update after ``--warmup`` updates each, so load from other
processes hits both alike; beside the wall time, the thread's CPU time (``time.thread_time``) of
the update and of each phase, which load from other processes inflates less. The first update's
loss of both is recorded (they compute the same function). The arithmetic limit is the new
update's floating-point operations, counted with the FLOP formulas of ``torch.utils.flop_counter``
(the matrix products of forward and backward; the GT-RL stage-game solver's are not products and
are not counted), over the GFLOP/s of a plain ``torch.mm`` of the cell's hidden-layer shape
measured in the same run.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry
from torchrl.data import TensorDictReplayBuffer
from torchrl.modules import MultiAgentMLP
from torchrl.objectives import SoftUpdate

from marl_manip.collectors.replay import make_replay_buffer
from marl_manip.envs import CooperativeCarryEnv
from marl_manip.losses import IndependentQLoss, NashQLoss, PairwiseNashQLoss
from marl_manip.modules import AgentMLP, joint_q, pairwise_q
from marl_manip.trainers import algorithms
from marl_manip.trainers.algorithms import build_algorithm, make_optimizer
from marl_manip.trainers.config import load_config
from marl_manip.trainers.gradients import clip_grad_norm_

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_io import read_results, write_results  # noqa: E402

_DEFAULT_BATCH_CELLS = {
    "da_rl_n2": ("algo=da_rl", "env=sawyer2_kinematic"),
    "da_rl_n6": ("algo=da_rl", "env=sawyer6_kinematic"),
    "gt_rl_full_n2": ("algo=gt_rl", "env=sawyer2_kinematic", "algo.joint_q=full"),
    "gt_rl_pairwise_n6": ("algo=gt_rl", "env=sawyer6_kinematic", "algo.joint_q=pairwise"),
}
# each at the defaults' minibatch of 2048, and at 256 (``_b256``, the learner they replaced)
CELLS = {
    **_DEFAULT_BATCH_CELLS,
    **{f"{k}_b256": (*v, "algo.batch_size=256") for k, v in _DEFAULT_BATCH_CELLS.items()},
}
TARGET_RATIO = 0.5  # new update / previous update
PHASES = ("sample", "loss", "backward", "clip", "adam", "target_update")
ROLLOUT_ENVS, ROLLOUT_STEPS = 128, 32  # transitions in the replay buffer: 4,096 (2x the batch)


class PreviousAgentMLP(nn.Module):
    """The baseline's per-agent MLP: TorchRL's ``MultiAgentMLP`` with the agent's index appended
    to a shared network's input (the same function and initialisation as ``AgentMLP``)."""

    _inputs = AgentMLP._inputs  # the same input layout

    def __init__(
        self,
        n_agent_inputs: int,
        n_agent_outputs: int,
        n_agents: int,
        *,
        share_params: bool = True,
        centralized: bool = False,
        agent_index: bool | None = None,
        **mlp_options,  # depth, num_cells, activation_class, device: MultiAgentMLP's
    ) -> None:
        super().__init__()
        self.n_agents, self.obs_dim, self.centralized = n_agents, n_agent_inputs, centralized
        self.agent_index = share_params if agent_index is None else agent_index
        inputs = n_agent_inputs * (n_agents if centralized else 1)
        options = {"depth": 2, "num_cells": 256, "activation_class": nn.ReLU} | mlp_options
        self.mlp = MultiAgentMLP(
            n_agent_inputs=inputs + (n_agents if self.agent_index else 0),
            n_agent_outputs=n_agent_outputs,
            n_agents=n_agents,
            centralized=False,
            share_params=share_params,
            **options,
        )
        device = options.get("device")
        self.register_buffer("one_hot", torch.eye(n_agents, device=device), persistent=False)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.mlp(self._inputs(observation))

    def hidden_and_head(self, observation: torch.Tensor):
        """As ``AgentMLP.hidden_and_head``: the shared network with its parameters swapped in,
        one network per agent as an einsum per layer."""
        net = self.mlp._empty_net
        *body, (head_name, _) = net.named_children()
        hidden = self._inputs(observation)
        params = self.mlp.params
        if self.mlp.share_params:
            with params.to_module(net, preserve_module_state=False):
                for _, layer in body:
                    hidden = layer(hidden)
                return hidden, params[head_name, "weight"], params[head_name, "bias"]
        for name, layer in body:
            if isinstance(layer, nn.Linear):
                weight, bias = params[name, "weight"], params[name, "bias"]
                hidden = torch.einsum("...ni,noi->...no", hidden, weight) + bias
            else:
                hidden = layer(hidden)
        return hidden, params[head_name, "weight"], params[head_name, "bias"]


def previous_loss(loss_class: type) -> type:
    """``loss_class`` with the previous loss path (see the module docstring)."""

    def _network_output(self, tensordict, key, *, target=False):
        params = self.target_value_network_params if target else self.value_network_params
        with params.to_module(self.value_network, preserve_module_state=False):
            self.value_network.module[0](tensordict)
        return tensordict.get(key)

    def _value_target(self, td, group_shape):
        next_value = None
        if self._double_estimator:
            with torch.no_grad():
                next_value = self._double_next_value(td.get("next").clone(False), group_shape)
        return self.value_estimator.value_estimate(
            td, target_params=self.target_value_network_params, next_value=next_value
        )

    def _joint_payoff_network(self, group_shape):
        # only PairwiseQNet's taken-action path existed; it ran with the online params swapped in
        if loss_class is PairwiseNashQLoss:
            return loss_class._joint_payoff_network(self, group_shape)
        return None

    def _predicted_q(self, td, action, group_shape):
        if loss_class is not PairwiseNashQLoss:
            return loss_class._predicted_q(self, td, action, group_shape)
        with self.value_network_params.to_module(self.value_network, preserve_module_state=False):
            return loss_class._predicted_q(self, td, action, group_shape)

    methods = {
        "_network_output": _network_output,
        "_value_target": _value_target,
        "_joint_payoff_network": _joint_payoff_network,
        "_predicted_q": _predicted_q,
    }
    return type(f"Previous{loss_class.__name__}", (loss_class,), methods)


@contextlib.contextmanager
def previous_path():
    """While open, ``build_algorithm`` builds the baseline (the names it and the networks use
    are pointed at the previous classes, and restored on exit)."""
    replaced = [
        (algorithms, "AgentMLP", PreviousAgentMLP),
        (joint_q, "AgentMLP", PreviousAgentMLP),
        (pairwise_q, "AgentMLP", PreviousAgentMLP),
        (algorithms, "PolyakUpdate", SoftUpdate),
        *[
            (algorithms, cls.__name__, previous_loss(cls))
            for cls in (IndependentQLoss, NashQLoss, PairwiseNashQLoss)
        ],
    ]
    saved = [(module, name, getattr(module, name)) for module, name, _ in replaced]
    try:
        for module, name, value in replaced:
            setattr(module, name, value)
        yield
    finally:
        for module, name, value in saved:
            setattr(module, name, value)


class Learner:
    """One path of one cell: the trainer's algorithm, optimizer and replay buffer."""

    def __init__(self, overrides: tuple[str, ...], previous: bool, seed: int = 0) -> None:
        self.cfg = cfg = load_config(list(overrides))
        env = CooperativeCarryEnv(num_envs=ROLLOUT_ENVS, seed=seed, **cfg.carry_kwargs())
        torch.manual_seed(seed)
        with previous_path() if previous else contextlib.nullcontext():
            self.alg = build_algorithm(cfg, env)
        if previous:
            self.optimizer = torch.optim.Adam(
                self.alg.loss.parameters(), lr=cfg.algo.lr, foreach=True
            )
        else:
            self.optimizer = make_optimizer(self.alg.loss, cfg)
        data = env.rollout(ROLLOUT_STEPS, self.alg.policy, break_when_any_done=False)
        acting_only = [  # as the trainer stores transitions
            k
            for k in self.alg.policy.out_keys
            if k not in self.alg.loss.in_keys and k not in env.action_keys
        ]
        self.buffer = make_replay_buffer(len(data.reshape(-1)), cfg.algo.batch_size, seed=seed)
        self.buffer.extend(data.exclude(*acting_only).reshape(-1))
        plain = functools.partial(TensorDictReplayBuffer.sample, self.buffer)
        self.sample = plain if previous else self.buffer.sample
        max_norm, loss = cfg.algo.max_grad_norm, self.alg.loss
        if previous:  # torch's clip_grad_norm_, walking the parameters at every call
            self.clip = lambda: torch.nn.utils.clip_grad_norm_(loss.parameters(), max_norm)
        else:  # the trainer's, on its list of the parameters (walked once)
            parameters = list(loss.parameters())
            self.clip = lambda: clip_grad_norm_(parameters, max_norm)
        self.n_agents, self.batch = env.n_agents, cfg.algo.batch_size
        self.hidden = max(cfg.algo.hidden)
        env.close()

    def update(self, phases: dict[str, list[float]] | None = None) -> dict:
        """One update, as the trainer's loop runs it; returns the loss output. ``phases``: the
        thread CPU seconds of each phase (:data:`PHASES`) are appended to its lists."""
        marks = [time.thread_time()]
        sample = self.sample()
        marks.append(time.thread_time())
        out = self.alg.loss(sample)
        marks.append(time.thread_time())
        self.optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        marks.append(time.thread_time())
        self.clip()
        marks.append(time.thread_time())
        self.optimizer.step()
        marks.append(time.thread_time())
        self.alg.target_updater.step()
        marks.append(time.thread_time())
        if phases is not None:
            for phase, start, end in zip(PHASES, marks[:-1], marks[1:], strict=True):
                phases[phase].append(end - start)
        return out


def matmul_gflops(rows: int, width: int, repeats: int = 200) -> float:
    """GFLOP/s of a plain ``[rows, width] @ [width, width]`` ``torch.mm`` (median of repeats)."""
    x, w = torch.randn(rows, width), torch.randn(width, width)
    for _ in range(20):
        torch.mm(x, w)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        torch.mm(x, w)
        times.append(time.perf_counter() - start)
    return 2 * rows * width * width / statistics.median(times) / 1e9


class MatmulFlops(TorchDispatchMode):
    """Counts the FLOPs of the ops torch's ``flop_counter`` knows (the matrix products), forward
    and backward, as ``FlopCounterMode`` does but without its module tracking (which does not
    take TensorDict parameters)."""

    def __init__(self) -> None:
        super().__init__()
        self.flops = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        count = flop_registry.get(func._overloadpacket)
        if count is not None:
            self.flops += count(*args, **kwargs, out_val=out)
        return out


def update_flops(learner: Learner) -> int:
    """Matrix-product FLOPs of one update (forward and backward)."""
    with MatmulFlops() as counter:
        learner.update()
    return int(counter.flops)


def measure(cell: str, updates: int, warmup: int) -> dict:
    overrides = CELLS[cell]
    paths = {
        "previous": Learner(overrides, previous=True),
        "new": Learner(overrides, previous=False),
    }
    first = {name: float(p.update()["loss"].detach()) for name, p in paths.items()}
    times = {name: [] for name in paths}
    cpu_times = {name: [] for name in paths}
    phases = {name: {phase: [] for phase in PHASES} for name in paths}
    solve = []
    for i in range(warmup + updates):
        order = ("previous", "new") if i % 2 == 0 else ("new", "previous")
        for name in order:
            start, cpu_start = time.perf_counter(), time.thread_time()
            out = paths[name].update(phases[name] if i >= warmup else None)
            elapsed, cpu = time.perf_counter() - start, time.thread_time() - cpu_start
            if i >= warmup:
                times[name].append(elapsed)
                cpu_times[name].append(cpu)
                if name == "new" and ("nash", "solve_time") in out.keys(True, True):
                    solve.append(float(out["nash", "solve_time"]))
    new = paths["new"]
    gflops = matmul_gflops(new.batch * new.n_agents, new.hidden)
    flops = update_flops(new)
    previous_ms, new_ms = (1e3 * statistics.median(times[name]) for name in paths)
    previous_cpu_ms, new_cpu_ms = (1e3 * statistics.median(cpu_times[name]) for name in paths)
    limit_ms = flops / gflops / 1e6
    return {
        "cell": cell,
        "overrides": list(overrides),
        "n_agents": new.n_agents,
        "batch": new.batch,
        "previous_ms": round(previous_ms, 3),
        "new_ms": round(new_ms, 3),
        "ratio": round(new_ms / previous_ms, 3),
        "previous_cpu_ms": round(previous_cpu_ms, 3),
        "new_cpu_ms": round(new_cpu_ms, 3),
        "cpu_ratio": round(new_cpu_ms / previous_cpu_ms, 3),
        "solver_ms": round(1e3 * statistics.median(solve), 3) if solve else None,
        "gflop": round(flops / 1e9, 4),
        "matmul_gflops": round(gflops, 2),
        "limit_ms": round(limit_ms, 3),
        "new_over_limit": round(new_ms / limit_ms, 2),
        "phases_cpu_ms": {
            name: {k: round(1e3 * statistics.median(v), 3) for k, v in phases[name].items()}
            for name in paths
        },
        "first_loss_previous": first["previous"],
        "first_loss_new": first["new"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="6 timed updates instead of 60")
    parser.add_argument("--updates", type=int, default=None, help="timed updates per path")
    parser.add_argument("--warmup", type=int, default=5, help="untimed updates per path")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--cells", nargs="+", choices=sorted(CELLS), default=list(CELLS))
    parser.add_argument("--out-dir", default=None, help="default benchmarks/results")
    parser.add_argument("--name", default="learner_update", help="results file name")
    args = parser.parse_args()
    updates = args.updates or (6 if args.quick else 60)
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    rows = [measure(cell, updates, args.warmup) for cell in args.cells]
    settings = {"updates": updates, "warmup": args.warmup, "torch_threads": args.threads}
    results = {"rows": rows, "target_ratio": TARGET_RATIO}
    load_avg = {"before": load_before, "after": os.getloadavg()}
    path = write_results(
        args.name, results, out_dir=args.out_dir, settings=settings, load_avg=load_avg
    )
    payload = read_results(path)
    print(render(payload))
    print(render_phases(payload))
    print(f"wrote {path}")


def _load(payload: dict) -> str:
    """The 1-minute load average before and after the run, where the file records it."""
    load = payload.get("load_avg")
    if load is None:
        return ""
    return f"; load average {load['before'][0]:.1f} before, {load['after'][0]:.1f} after"


def render(payload: dict) -> str:
    """The markdown table of a ``learner_update`` results file (what BENCHMARKS.md shows): per
    cell the update's wall and CPU time on both paths, the solver's share and the arithmetic limit
    (``render_phases`` has each phase's CPU time)."""
    res, st = payload["results"], payload["settings"]
    lines = [
        f"learner_update: {st['updates']} timed updates per path after {st['warmup']} warm-up, "
        f"torch threads {st['torch_threads']}; {payload['machine']['cpu']}" + _load(payload),
        "",
        "| cell | arms | batch | ms previous -> new (ratio) | CPU ms previous -> new (ratio) "
        "| solver ms | GFLOP | matmul GFLOP/s | limit ms | new / limit |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        solver = "-" if r["solver_ms"] is None else f"{r['solver_ms']:.2f}"
        lines.append(
            f"| {r['cell']} | {r['n_agents']} | {r['batch']} | {r['previous_ms']:.2f} -> "
            f"{r['new_ms']:.2f} ({r['ratio']:.2f}) | {r['previous_cpu_ms']:.2f} -> "
            f"{r['new_cpu_ms']:.2f} ({r['cpu_ratio']:.2f}) | {solver} | {r['gflop']:.3f} | "
            f"{r['matmul_gflops']:.1f} | {r['limit_ms']:.2f} | {r['new_over_limit']:.2f} |"
        )
    wall = sum(r["ratio"] <= res["target_ratio"] for r in res["rows"])
    cpu = sum(r["cpu_ratio"] <= res["target_ratio"] for r in res["rows"])
    lines += [
        "",
        f"new / previous <= {res['target_ratio']}: {wall} of {len(res['rows'])} cells in wall "
        f"time, {cpu} in CPU time",
    ]
    return "\n".join(lines)


def render_phases(payload: dict) -> str:
    """Each phase's thread CPU time per cell, previous -> new."""
    lines = [
        "| cell | " + " | ".join(f"{p} CPU ms" for p in PHASES) + " |",
        "|---|" + "---|" * len(PHASES),
    ]
    for r in payload["results"]["rows"]:
        old, new = r["phases_cpu_ms"]["previous"], r["phases_cpu_ms"]["new"]
        cells = " | ".join(f"{old[p]:.2f} -> {new[p]:.2f}" for p in PHASES)
        lines.append(f"| {r['cell']} | {cells} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
