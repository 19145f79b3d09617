"""DA-RL or GT-RL on PettingZoo's MPE ``simple_spread`` through TorchRL's ``PettingZooWrapper``.

Two agents must cover two landmarks together (shared reward: minus each landmark's distance to its
nearest agent, and a penalty for collisions); the PettingZoo parallel env (package ``mpe2``) is
wrapped by TorchRL with both agents in one ``"agents"`` group, so the losses' default keys apply.
DA-RL learns one Q per agent with :class:`~marl_manip.losses.IndependentQLoss`; GT-RL learns each
agent's joint-action Q with :class:`~marl_manip.losses.NashQLoss` and acts on the stage game's Nash
equilibrium (:class:`~marl_manip.modules.NashPolicy`). Both networks share their parameters
across agents and add the agent index themselves: MPE observations say nothing of it.

    python examples/pettingzoo_simple_spread.py --algo gt_rl
    python examples/pettingzoo_simple_spread.py --algo da_rl --seed 1 --frames 40000

Needs ``pettingzoo`` and ``mpe2`` (the ``dev`` extra). Writes
``runs/examples/pettingzoo_simple_spread_<algo>.png`` (greedy return against frames, beside a
uniform-random policy's) and prints the final greedy and random returns.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import torch
from mpe2 import simple_spread_v3
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import EnvBase, SerialEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import MarlGroupMapType
from torchrl.modules import EGreedyModule
from torchrl.objectives import SoftUpdate, ValueEstimators

from common import (
    ACTION,
    OBS,
    OUT_DIR,
    check_algo,
    flag,
    make_greedy_policy_and_loss,
    mean_return,
    parse_args_into,
    plot_curve,
)


@dataclasses.dataclass
class Args:
    algo: str = "gt_rl"
    seed: int = 0
    frames: int = 20_000
    num_envs: int = flag(
        8, "PettingZoo envs stepped one after the other in one process (SerialEnv)"
    )
    max_steps: int = 25
    frames_per_batch: int = 200
    updates_per_batch: int = 8
    batch_size: int = 128
    lr: float = 1e-3
    gamma: float = 0.9
    tau: float = 0.05
    eps_end: float = 0.05
    explore_fraction: float = 0.5
    num_cells: int = 64
    eval_every: int = 10
    eval_envs: int = 16
    plot: bool = True
    out_dir: str = OUT_DIR


def make_env(args: Args, num_envs: int, seed: int) -> EnvBase:
    def one_env() -> PettingZooWrapper:
        return PettingZooWrapper(
            simple_spread_v3.parallel_env(N=2, max_cycles=args.max_steps, continuous_actions=False),
            group_map=MarlGroupMapType.ALL_IN_ONE_GROUP,  # one "agents" group, [*B, 2, ...]
            categorical_actions=True,
            done_on_any=False,
        )

    env = SerialEnv(num_envs, one_env)
    env.set_seed(seed)
    return env


def train(args: Args) -> dict:
    check_algo(args.algo)

    # Seeding
    torch.manual_seed(args.seed)

    # Envs: one batch for collecting, one for greedy evaluation (its own seed)
    env = make_env(args, args.num_envs, args.seed)
    eval_env = make_env(args, args.eval_envs, args.seed + 1)
    spec = env.full_action_spec_unbatched
    n_agents, obs_dim = env.observation_spec[OBS].shape[-2:]  # [*B, n_agents, obs_dim]

    # Policy and loss: greedy (argmax Q or the stage game's Nash equilibrium), then epsilon-greedy
    greedy, loss = make_greedy_policy_and_loss(
        args.algo, spec, n_agents, obs_dim, num_cells=args.num_cells
    )
    explore = EGreedyModule(
        spec,
        eps_init=1.0,
        eps_end=args.eps_end,
        annealing_num_steps=int(args.frames * args.explore_fraction),
        action_key=ACTION,
    )
    policy = TensorDictSequential(greedy, explore)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=args.gamma)
    target_updater = SoftUpdate(loss, tau=args.tau)
    optimizer = torch.optim.Adam(loss.parameters(), lr=args.lr)

    # Collector and replay buffer
    collector = Collector(
        env,
        policy,
        frames_per_batch=args.frames_per_batch,
        total_frames=args.frames,
        auto_register_policy_transforms=False,
    )
    buffer = ReplayBuffer(storage=LazyTensorStorage(args.frames), batch_size=args.batch_size)

    # Loop: collect, store, update, anneal epsilon, push weights, evaluate now and then
    random_return = mean_return(eval_env, None, args.max_steps)
    curve = [(0, mean_return(eval_env, greedy, args.max_steps))]
    frames, start = 0, time.perf_counter()
    for i, batch in enumerate(collector, start=1):
        frames += batch.numel()
        buffer.extend(batch.reshape(-1))
        for _ in range(args.updates_per_batch):
            out = loss(buffer.sample())
            optimizer.zero_grad()
            out["loss"].backward()
            optimizer.step()
            target_updater.step()
        explore.step(batch.numel())
        collector.update_policy_weights_()
        if i % args.eval_every == 0 or frames >= args.frames:
            curve.append((frames, mean_return(eval_env, greedy, args.max_steps)))
            print(
                f"frames {frames:6d}  greedy return {curve[-1][1]:+.3f}  "
                f"(random {random_return:+.3f})  loss {out['loss'].item():.4f}  "
                f"{time.perf_counter() - start:.0f}s",
                flush=True,
            )
    collector.shutdown()  # closes env too
    eval_env.close()

    result = {"greedy_return": curve[-1][1], "random_return": random_return, "curve": curve}
    if args.plot:
        plot_curve(
            result,
            f"PettingZoo MPE simple_spread, {args.algo} (seed {args.seed})",
            args.algo,
            Path(__file__).stem,
            args.out_dir,
        )
    return result


def parse_args(argv: list[str] | None = None) -> Args:
    return parse_args_into(Args, __doc__.split("\n\n")[0], argv)


if __name__ == "__main__":
    result = train(parse_args())
    print(json.dumps({k: result[k] for k in ("greedy_return", "random_return")}))
