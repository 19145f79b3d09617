"""Shared pieces of the collector tests: the small carry env, a policy whose action is a parameter.

The Q-net's last layer has zero weights and a one-hot bias, so the greedy action of every agent is
the bias's hot index whatever the observation: changing that parameter changes every action, which
is how the tests see which weights a batch was collected with.
"""

from __future__ import annotations

import functools

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import EGreedyModule, QValueModule

from marl_manip.envs import CarryKeys, CooperativeCarryEnv

KEYS = CarryKeys()
NUM_ENVS = 4
make_env = functools.partial(CooperativeCarryEnv, num_envs=NUM_ENVS, robot="planar3", seed=0)


class ParamPolicy:
    """``policy`` (MLP Q-net -> QValueModule -> EGreedyModule) and handles on what tests change."""

    def __init__(self, env: CooperativeCarryEnv, action: int = 1, eps: float = 0.0) -> None:
        obs_dim = env.observation_spec[KEYS.observation].shape[-1]
        self.num_actions = env.num_actions
        self.head = nn.Linear(16, self.num_actions)
        mlp = nn.Sequential(nn.Linear(obs_dim, 16), nn.Tanh(), self.head)
        q_net = TensorDictModule(
            mlp, in_keys=[KEYS.observation], out_keys=[("agents", "action_value")]
        )
        q_value = QValueModule(
            action_space=None,
            spec=env.full_action_spec_unbatched,
            action_value_key=("agents", "action_value"),
            out_keys=[KEYS.action, ("agents", "action_value"), ("agents", "chosen_action_value")],
        )
        self.egreedy = EGreedyModule(
            env.full_action_spec_unbatched,
            eps_init=eps,
            eps_end=eps,
            annealing_num_steps=1,
            action_key=KEYS.action,
        )
        self.policy = TensorDictSequential(q_net, q_value, self.egreedy)
        self.set_action(action)

    def set_action(self, action: int) -> None:
        """Make ``action`` every agent's greedy action (in place, as an optimiser step would)."""
        with torch.no_grad():
            self.head.weight.zero_()
            self.head.bias.zero_()
            self.head.bias[action] = 1.0

    def set_eps(self, eps: float) -> None:
        self.egreedy.eps.fill_(eps)


def check_batch_layout(
    batch: TensorDictBase, frames: int, lead: tuple[int, ...], n_agents: int, obs_dim: int
) -> None:
    """``batch`` is ``[*lead, T]`` with ``frames`` frames and the carry env's keys and trailing
    shapes."""
    assert batch.numel() == frames, f"batch holds {batch.numel()} frames, expected {frames}"
    time = frames // int(torch.tensor(lead).prod())
    assert tuple(batch.batch_size) == (*lead, time), (
        f"batch size {batch.batch_size}, expected {(*lead, time)}"
    )
    shapes = {
        KEYS.observation: ((n_agents, obs_dim), torch.float32),
        KEYS.action: ((n_agents,), torch.int64),
        ("next", *KEYS.reward): ((n_agents, 1), torch.float32),
        ("next", KEYS.done): ((1,), torch.bool),
    }
    for key, (trailing, dtype) in shapes.items():
        assert key in batch.keys(True), f"{key} missing from the batch"
        value = batch.get(key)
        assert tuple(value.shape) == (*batch.batch_size, *trailing), (
            f"{key} has shape {value.shape}"
        )
        assert value.dtype == dtype, f"{key} has dtype {value.dtype}, expected {dtype}"


def actions_of(batch: TensorDictBase) -> set[int]:
    """The set of action indices taken in ``batch``."""
    return set(batch.get(KEYS.action).unique().tolist())
