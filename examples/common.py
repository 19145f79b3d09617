"""What the example scripts share that is not the algorithm's story: flags, modules, evaluation.

Each script in ``examples/`` keeps its ``train()`` (env, policy, collector, buffer, loss, the loop
with its target update, evaluation) in its own file and imports these helpers, as TorchRL's
``sota-implementations/multiagent`` scripts import theirs from a sibling ``utils`` package. A script
run as ``python examples/<name>.py`` finds this module beside it (its folder is ``sys.path[0]``).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Composite
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import QValueModule
from torchrl.objectives import LossModule

from marl_manip.losses import IndependentQLoss, NashQLoss
from marl_manip.modules import AgentMLP, JointQNet, NashPolicy

OBS, ACTION = ("agents", "observation"), ("agents", "action")
REWARD = ("next", "agents", "reward")
ACTION_VALUE, JOINT_Q = ("agents", "action_value"), ("agents", "joint_action_value")
ALGOS = ("da_rl", "gt_rl")
# The figures' folder unless --out_dir says otherwise (the README's are in docs/examples).
OUT_DIR = "runs/examples"

#: ``--help`` text of the flags the scripts share; a script gives its own with :func:`flag`.
HELP = {
    "algo": "da_rl: IndependentQLoss on per-agent Q values, greedy through TorchRL's QValueModule; "
    "gt_rl: NashQLoss on joint-action Q values, acting on the stage game's Nash equilibrium",
    "seed": "seed of torch and of the envs (the evaluation envs take seed + 1)",
    "frames": "total environment steps, all envs together",
    "max_steps": "episode length",
    "frames_per_batch": "environment steps per collector batch",
    "updates_per_batch": "gradient steps after each batch",
    "batch_size": "transitions per gradient step",
    "lr": "Adam learning rate",
    "gamma": "discount factor",
    "tau": "soft target update rate",
    "eps_end": "epsilon at the end of its annealing",
    "explore_fraction": "epsilon goes 1 -> eps_end over this fraction of the frames",
    "num_cells": "width of each hidden layer of the Q network",
    "eval_every": "batches between greedy evaluations",
    "eval_envs": "envs of each greedy evaluation",
    "plot": "write the curve to OUT_DIR/<script>_<algo>.png",
    "out_dir": "folder of the figure (created if missing; docs/examples refreshes the README's)",
}
CHOICES = {"algo": ALGOS}


def flag(default, help: str):
    """A dataclass field whose ``--help`` text is the script's own, not :data:`HELP`'s."""
    return dataclasses.field(default=default, metadata={"help": help})


def parse_args_into(args_type: type, description: str, argv: list[str] | None = None):
    """One ``--<field>`` flag per field of the dataclass ``args_type`` (``--no-<field>`` for bools),
    its default the dataclass's and shown in ``--help`` with the field's help text (its ``flag``
    help, else :data:`HELP`); ``--algo`` takes one of :data:`ALGOS` (another value is argparse's
    usage error, exit status 2).

    Raises:
        TypeError: a field without a help text.
    """
    parser = argparse.ArgumentParser(
        description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    defaults = args_type()
    for field in dataclasses.fields(args_type):
        help_text = field.metadata.get("help", HELP.get(field.name))
        if help_text is None:
            raise TypeError(f"{args_type.__name__}.{field.name} has no help text (flag() or HELP)")
        kind = {"int": int, "float": float, "str": str, "bool": bool}[field.type]
        flag_kwargs = {"default": getattr(defaults, field.name), "help": help_text}
        if kind is bool:
            parser.add_argument(
                f"--{field.name}", action=argparse.BooleanOptionalAction, **flag_kwargs
            )
        else:
            choices = CHOICES.get(field.name)
            parser.add_argument(f"--{field.name}", type=kind, choices=choices, **flag_kwargs)
    return args_type(**vars(parser.parse_args(argv)))


def check_algo(algo: str) -> None:
    if algo not in ALGOS:
        raise ValueError(f"--algo must be 'da_rl' or 'gt_rl', got {algo!r}")


def make_greedy_policy_and_loss(
    algo: str, spec: Composite, n_agents: int, obs_dim: int, num_cells: int
) -> tuple[TensorDictSequential, LossModule]:
    """The greedy policy and the loss that trains its Q network, for ``--algo``.

    ``da_rl``: an :class:`~marl_manip.modules.AgentMLP` writes per-agent action values
    ``[*B, n_agents, A]``, TorchRL's ``QValueModule`` takes their argmax, and
    :class:`~marl_manip.losses.IndependentQLoss` trains it. ``gt_rl``: a
    :class:`~marl_manip.modules.JointQNet` writes each agent's joint-action Q
    ``[*B, n_agents, A, A]``, :class:`~marl_manip.modules.NashPolicy` plays the stage game's
    Nash equilibrium, and :class:`~marl_manip.losses.NashQLoss` trains it. Both losses keep a target
    network (``delay_value=True``). ``spec`` is the env's unbatched full action spec.
    """
    check_algo(algo)
    n_actions = spec[ACTION].space.n
    if algo == "da_rl":
        net = AgentMLP(obs_dim, n_actions, n_agents, num_cells=num_cells)
        qnet = TensorDictModule(net, in_keys=[OBS], out_keys=[ACTION_VALUE])
        greedy = TensorDictSequential(
            qnet,
            QValueModule(
                action_space=None,
                spec=spec,
                action_value_key=ACTION_VALUE,
                out_keys=[ACTION, ACTION_VALUE, ("agents", "chosen_action_value")],
            ),
        )
        return greedy, IndependentQLoss(qnet, delay_value=True)
    net = JointQNet(obs_dim, n_actions, n_agents, num_cells=num_cells)
    qnet = TensorDictModule(net, in_keys=[OBS], out_keys=[JOINT_Q])
    greedy = TensorDictSequential(qnet, NashPolicy(n_agents=n_agents))
    return greedy, NashQLoss(qnet, delay_value=True)


def mean_return(env: EnvBase, policy, steps: int) -> float:
    """Episode return per agent, averaged over the env batch (``policy=None``: uniform random)."""
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(steps, policy, break_when_any_done=False)
    return rollout[REWARD].sum(-3).mean().item()  # [B, T, N, 1] -> sum over T


def plot_curve(result: dict, title: str, algo: str, script: str, out_dir: str) -> Path:
    """Greedy and random return against frames, to ``<out_dir>/<script>_<algo>.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames, returns = zip(*result["curve"], strict=True)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(frames, returns, marker="o", label=f"{algo} greedy")
    ax.axhline(result["random_return"], color="gray", linestyle="--", label="uniform random")
    ax.set(xlabel="frames", ylabel="return per agent", title=title)
    ax.legend()
    fig.tight_layout()
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{script}_{algo}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
