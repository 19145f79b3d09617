"""DA-RL or GT-RL on our cooperative carry task, without our trainer: TorchRL's pieces only.

Two planar 3-joint arms carry one object to a target (RS-1 reward per arm) in a batch of
:class:`~marl_manip.envs.CooperativeCarryEnv` instances; the loop is TorchRL's collector, replay
buffer and target updater around our loss, as ``marl-manip train`` runs it with more around it. DA-
RL learns one Q per agent with :class:`~marl_manip.losses.IndependentQLoss`; GT-RL learns each
agent's joint-action Q with :class:`~marl_manip.losses.NashQLoss` and acts on the stage game's Nash
equilibrium (:class:`~marl_manip.modules.NashPolicy`). Both networks share their parameters
across agents and add the agent index themselves (this env's observation carries one too; a second
costs a few weights).

    python examples/carry.py --algo gt_rl
    python examples/carry.py --algo da_rl --seed 1 --frames 40000

Writes ``runs/examples/carry_<algo>.png`` (greedy return against frames, beside a
uniform-random policy's) and prints the final greedy and random returns.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.modules import EGreedyModule
from torchrl.objectives import SoftUpdate, ValueEstimators

from marl_manip.envs import CooperativeCarryEnv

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
    frames: int = 16_000
    num_envs: int = flag(32, "carry instances stepped as one batch")
    max_steps: int = flag(50, "episode length (the env's horizon)")
    frames_per_batch: int = 160
    updates_per_batch: int = 8
    batch_size: int = 128
    lr: float = 1e-3
    gamma: float = 0.95
    tau: float = 0.05
    eps_end: float = 0.05
    explore_fraction: float = 0.5
    num_cells: int = 64
    eval_every: int = 10
    eval_envs: int = 64
    plot: bool = True
    out_dir: str = OUT_DIR


def make_env(args: Args, num_envs: int, seed: int) -> CooperativeCarryEnv:
    return CooperativeCarryEnv(
        num_envs=num_envs, robot="planar3", n_agents=2, horizon=args.max_steps, seed=seed
    )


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
            f"carry (two planar arms), {args.algo} (seed {args.seed})",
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
