"""Build each algorithm's networks, acting policy, loss and target updater from a
:class:`TrainConfig`.

===============  ===================================  ==============================================
algo             value network                        loss
===============  ===================================  ==============================================
``da_rl``        per-agent Q ``[*B, N, A]``           :class:`~marl_manip.losses.IndependentQLoss`
                 (AgentMLP)
``gt_rl``        joint Q ``[*B, N, A, ..., A]``       :class:`~marl_manip.losses.NashQLoss`
                 (``algo.joint_q=full``)
``gt_rl``        utility ``[*B, N, A]`` + pairwise    :class:`~marl_manip.losses.PairwiseNashQLoss`
                 ``[*B, N, N, A, A]``                 (polymatrix stage game)
                 (``algo.joint_q=pairwise``)
``central_dqn``  one Q over joint actions             TorchRL ``DQNLoss`` on the system reward
                 ``[*B, A^N]``
``vdn``          per-agent Q + ``VDNMixer``           TorchRL ``QMixerLoss`` on the system reward
``qmix``         per-agent Q + ``QMixer``             TorchRL ``QMixerLoss`` on the system reward
                 (reads ``state``)
===============  ===================================  ==============================================

``algo.joint_q=auto`` (default) picks the full table while ``|A|^N`` is at most
:data:`FULL_MAX_JOINT_ACTIONS`, else the pairwise one; ``algo.joint_q=full`` is refused beyond it.

Every acting policy ends with TorchRL's ``EGreedyModule`` (annealed by ``exploration.step(frames)``)
and is greedy under ``set_exploration_type(ExplorationType.DETERMINISTIC)``.
"""

from __future__ import annotations

import copy
import dataclasses
import functools

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import MLP, EGreedyModule, QMixer, QValueModule, VDNMixer
from torchrl.objectives import (
    DQNLoss,
    HardUpdate,
    LossModule,
    QMixerLoss,
    ValueEstimators,
)

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.envs.carry_env import KEYS
from marl_manip.losses import IndependentQLoss, NashQLoss, PairwiseNashQLoss, PolyakUpdate
from marl_manip.modules import (
    AgentMLP,
    DuelingHead,
    JointQNet,
    NashPolicy,
    PairwiseNashPolicy,
    PairwiseQNet,
)
from marl_manip.nash import NashValueOperator, solve_polymatrix
from marl_manip.trainers.config import ConfigError, TrainConfig

__all__ = ["Algorithm", "build_algorithm", "learning_rate", "make_optimizer", "JointActionDecoder"]

# The keys the networks and losses share: the env's (KEYS) and the modules' declared defaults.
OBS = KEYS.observation
ACTION = KEYS.action
ACTION_VALUE = IndependentQLoss.default_keys.action_value
CHOSEN_VALUE = IndependentQLoss.default_keys.value
JOINT_Q = NashQLoss.default_keys.joint_action_value
UTILITY = PairwiseNashQLoss.default_keys.utility
PAIRWISE = PairwiseNashQLoss.default_keys.pairwise


@dataclasses.dataclass(frozen=True)
class _SystemKeys:
    """The root keys of the baselines that learn one Q of the system reward (``central_dqn``,
    ``vdn``, ``qmix``): the joint action ``[*B]`` as one index, its Q ``[*B, A^N]`` and chosen
    value ``[*B, 1]``, and the mixed value ``[*B, 1]``."""

    joint_action: str = "joint_action"
    joint_action_value: str = "joint_action_value"
    joint_chosen_value: str = "joint_chosen_action_value"
    mixed_value: str = "chosen_action_value"


SYSTEM_KEYS = _SystemKeys()
_ESTIMATORS = {
    "td0": ValueEstimators.TD0,
    "td1": ValueEstimators.TD1,
    "td_lambda": ValueEstimators.TDLambda,
}


@dataclasses.dataclass
class Algorithm:
    """What the training loop needs.

    Attributes:
        policy: the exploration policy handed to the collector (greedy under DETERMINISTIC
            exploration).
        exploration: its ``EGreedyModule`` (``.step(frames)`` anneals epsilon; ``.eps`` reads it).
        loss: the TorchRL loss module (holds the online and target parameters).
        target_updater: ``HardUpdate`` or :class:`~marl_manip.losses.PolyakUpdate` (TorchRL's
            ``SoftUpdate`` in one multi-tensor op) on ``loss``; ``.step()`` once per update.
        greedy_policy: the policy evaluated, kept as ``best.pt``, rendered: ``policy``'s greedy
            part (no exploration module) on the network of ``algo.eval_network``.
        acting_q: with ``algo.acting_network`` or ``algo.eval_network`` ``"target"``, the
            policies' own copy of the Q network, which :meth:`sync_acting_network` sets to the
            target parameters; ``None`` when both act on the online network itself (they share
            the loss's parameters).
    """

    policy: TensorDictSequential
    exploration: EGreedyModule
    loss: LossModule
    target_updater: HardUpdate | PolyakUpdate
    greedy_policy: TensorDictSequential
    acting_q: TensorDictModule | None = None

    def sync_acting_network(self) -> None:
        """Copy the target network's parameters into the policies' copy of the Q network (a no-op
        when both act on the online one). The trainer calls it after each batch's updates."""
        if self.acting_q is not None:
            target = self.loss.target_value_network_params["module", "0"]
            TensorDict.from_module(self.acting_q).data.update_(target.data)


class JointActionDecoder(nn.Module):
    """Joint action index ``[*B]`` -> per-agent actions ``[*B, N]`` (agent 1 most significant)."""

    def __init__(self, num_actions: int, n_agents: int) -> None:
        super().__init__()
        self.register_buffer(
            "radix", num_actions ** torch.arange(n_agents - 1, -1, -1), persistent=False
        )
        self.num_actions = num_actions

    def forward(self, joint_action: torch.Tensor) -> torch.Tensor:
        return (joint_action.unsqueeze(-1) // self.radix) % self.num_actions


def _mlp_options(cfg: TrainConfig) -> dict:
    """AgentMLP's keyword arguments from ``algo``: parameter sharing, hidden layers, layer norm."""
    a = cfg.algo
    return {
        "share_params": a.share_params,
        "depth": len(a.hidden),
        "num_cells": list(a.hidden),
        "layer_norm": a.layer_norm,
    }


def _per_agent_q(cfg: TrainConfig, env: CooperativeCarryEnv) -> TensorDictModule:
    obs_dim = env.observation_spec[OBS].shape[-1]
    # A shared network gets the agent index itself (AgentMLP), whatever the env's observation holds.
    if cfg.algo.dueling:  # a state value and the advantages, combined into Q by the head
        mlp = AgentMLP(obs_dim, 1 + env.num_actions, env.n_agents, **_mlp_options(cfg))
        net = nn.Sequential(mlp, DuelingHead())
    else:
        net = AgentMLP(obs_dim, env.num_actions, env.n_agents, **_mlp_options(cfg))
    return TensorDictModule(net, in_keys=[OBS], out_keys=[ACTION_VALUE])


def _greedy_per_agent(env: CooperativeCarryEnv) -> QValueModule:
    return QValueModule(
        action_space=None,
        spec=env.full_action_spec_unbatched,
        action_value_key=ACTION_VALUE,
        out_keys=[ACTION, ACTION_VALUE, CHOSEN_VALUE],
    )


def _egreedy(cfg: TrainConfig, spec, action_key) -> EGreedyModule:
    a = cfg.algo
    return EGreedyModule(
        spec=spec,
        eps_init=a.eps_start,
        eps_end=a.eps_end,
        annealing_num_steps=a.eps_anneal_frames,
        action_key=action_key,
    )


def _da_rl(cfg, env):
    qnet = _per_agent_q(cfg, env)
    loss = IndependentQLoss(
        qnet,
        loss_function=cfg.algo.loss_function,
        delay_value=True,
        double_dqn=cfg.algo.double_dqn,
        hysteresis=cfg.algo.hysteresis,
        advantage_learning=cfg.algo.advantage_learning,
    )
    explore = _egreedy(cfg, env.full_action_spec_unbatched, ACTION)
    return TensorDictSequential(qnet, _greedy_per_agent(env), explore), explore, loss


# The trainer's full joint-action table is offered while |A|^N is at most this (algo.joint_q=auto
# takes it there, else the pairwise one): 2 Sawyers (15^2 = 225) get it; 3 (3,375) do not: the
# table's update cost grows with |A|^N and its N-player stage games often lack pure equilibria,
# while each table entry sees few transitions (BENCHMARKS.md, section "Scaling").
FULL_MAX_JOINT_ACTIONS: int = 1024


def gt_rl_representation(joint_q: str, num_actions: int, n_agents: int) -> str:
    """``"full"`` or ``"pairwise"``: what ``algo.joint_q`` means for ``n_agents`` agents.

    Raises:
        ConfigError: ``joint_q="full"`` beyond :data:`FULL_MAX_JOINT_ACTIONS` joint actions.
    """
    joint = num_actions**n_agents
    if joint_q == "auto":
        return "full" if joint <= FULL_MAX_JOINT_ACTIONS else "pairwise"
    if joint_q == "full" and joint > FULL_MAX_JOINT_ACTIONS:
        raise ConfigError(
            f"config value algo.joint_q='full' is refused for env.n_agents={n_agents} with "
            f"{num_actions} actions each: {joint:,} joint actions per agent, more than "
            f"FULL_MAX_JOINT_ACTIONS={FULL_MAX_JOINT_ACTIONS:,} (its update cost and stage games "
            "grow as |A|^N, BENCHMARKS.md 'Scaling'); expected algo.joint_q=pairwise or auto"
        )
    return joint_q


def _gt_rl(cfg, env):
    a = cfg.algo
    if gt_rl_representation(a.joint_q, env.num_actions, env.n_agents) == "pairwise":
        qnet, loss, acting = _gt_rl_pairwise(cfg, env)
    else:
        qnet, loss, acting = _gt_rl_full(cfg, env)
    explore = _egreedy(cfg, env.full_action_spec_unbatched, ACTION)
    return TensorDictSequential(qnet, acting, explore), explore, loss


def _gt_rl_full(cfg, env):
    """Joint-action Q net, :class:`NashQLoss` and :class:`NashPolicy`."""
    a = cfg.algo
    obs_dim = env.observation_spec[OBS].shape[-1]
    net = JointQNet(obs_dim, env.num_actions, env.n_agents, **_mlp_options(cfg))
    qnet = TensorDictModule(net, in_keys=[OBS], out_keys=[JOINT_Q])
    operator = NashValueOperator(
        n_agents=env.n_agents, method=a.nash_method, selection=a.nash_selection
    )
    loss = NashQLoss(qnet, operator=operator, **_nash_loss_options(cfg))
    return qnet, loss, NashPolicy(operator, mode=_acting_mode(cfg))


def _gt_rl_pairwise(cfg, env):
    """Pairwise Q net, :class:`PairwiseNashQLoss` and :class:`PairwiseNashPolicy`."""
    a = cfg.algo
    obs_dim = env.observation_spec[OBS].shape[-1]
    net = PairwiseQNet(
        obs_dim, env.num_actions, env.n_agents, rank=a.pairwise_rank, **_mlp_options(cfg)
    )
    qnet = TensorDictModule(net, in_keys=[OBS], out_keys=[UTILITY, PAIRWISE])
    solver = functools.partial(
        solve_polymatrix,
        selection=a.nash_selection,
        random_starts=a.polymatrix_random_starts,
        max_iter=a.polymatrix_max_iter,
    )
    loss = PairwiseNashQLoss(qnet, solver=solver, **_nash_loss_options(cfg))
    return qnet, loss, PairwiseNashPolicy(solver, mode=_acting_mode(cfg))


def make_optimizer(loss: nn.Module, cfg: TrainConfig) -> torch.optim.Adam:
    """The learner's optimizer: Adam at ``algo.lr`` with ``algo.adam_eps`` over the loss's
    parameters.

    ``fused=True``: torch's one-kernel Adam, a tenth of the multi-tensor (``foreach``) step's time
    on the default job's networks (``benchmarks/learner_update.py``). Its updates are Adam's up
    to float rounding (it fuses the arithmetic in another order: the parameters differ from
    the default Adam's in the last bits), and the same on every run on one machine
    (``tests/trainers/test_optimizer.py``).
    """
    return torch.optim.Adam(loss.parameters(), lr=cfg.algo.lr, eps=cfg.algo.adam_eps, fused=True)


def learning_rate(cfg: TrainConfig, frames: int) -> float:
    """The learner's rate after ``frames`` collected frames: ``algo.lr`` annealed linearly to
    ``algo.lr_end`` over ``algo.lr_anneal_frames`` (null: ``algo.eps_anneal_frames``, with
    epsilon); a constant ``algo.lr`` when ``lr_end`` is null.

    Example:
        >>> from marl_manip.trainers.config import load_config
        >>> cfg = load_config(["algo.lr=0.001", "algo.lr_end=0.0001", "algo.lr_anneal_frames=100"])
        >>> [round(learning_rate(cfg, f), 6) for f in (0, 50, 100, 200)]
        [0.001, 0.00055, 0.0001, 0.0001]
    """
    a = cfg.algo
    if a.lr_end is None:
        return a.lr
    horizon = a.eps_anneal_frames if a.lr_anneal_frames is None else a.lr_anneal_frames
    progress = min(frames / horizon, 1.0)
    return a.lr * (1.0 - progress) + a.lr_end * progress


def _nash_loss_options(cfg: TrainConfig) -> dict:
    a = cfg.algo
    return {"loss_function": a.loss_function, "delay_value": True, "double_nash": a.double_nash}


def _acting_mode(cfg: TrainConfig) -> str:
    return "sample" if cfg.algo.act_sample else "argmax"


def _central_dqn(cfg, env):
    joint = env.num_actions**env.n_agents
    spec = Categorical(joint)
    mlp = MLP(in_features=env.task.state_dim, out_features=joint, num_cells=list(cfg.algo.hidden))
    qnet = TensorDictModule(mlp, in_keys=[KEYS.state], out_keys=[SYSTEM_KEYS.joint_action_value])
    greedy = QValueModule(
        spec=spec,
        action_value_key=SYSTEM_KEYS.joint_action_value,
        out_keys=[
            SYSTEM_KEYS.joint_action,
            SYSTEM_KEYS.joint_action_value,
            SYSTEM_KEYS.joint_chosen_value,
        ],
    )
    explore = _egreedy(cfg, spec, SYSTEM_KEYS.joint_action)
    decode = TensorDictModule(
        JointActionDecoder(env.num_actions, env.n_agents),
        in_keys=[SYSTEM_KEYS.joint_action],
        out_keys=[ACTION],
    )
    actor = TensorDictSequential(qnet, greedy)
    loss = DQNLoss(
        actor,
        action_space=spec,
        loss_function=cfg.algo.loss_function,
        delay_value=True,
        double_dqn=cfg.algo.double_dqn,
    )
    loss.set_keys(
        action_value=SYSTEM_KEYS.joint_action_value,
        action=SYSTEM_KEYS.joint_action,
        value=SYSTEM_KEYS.joint_chosen_value,
        reward=KEYS.system_reward,
        done=KEYS.done,
        terminated=KEYS.terminated,
    )
    return TensorDictSequential(actor, explore, decode), explore, loss


def _mixer(cfg, env):
    qnet = _per_agent_q(cfg, env)
    greedy = TensorDictSequential(qnet, _greedy_per_agent(env))
    if cfg.algo.name == "vdn":
        mixer = TensorDictModule(
            VDNMixer(n_agents=env.n_agents, device="cpu"),
            in_keys=[CHOSEN_VALUE],
            out_keys=[SYSTEM_KEYS.mixed_value],
        )
    else:
        mixer = TensorDictModule(
            QMixer(
                state_shape=(env.task.state_dim,),
                mixing_embed_dim=cfg.algo.mixing_embed_dim,
                n_agents=env.n_agents,
                device="cpu",
            ),
            in_keys=[CHOSEN_VALUE, KEYS.state],
            out_keys=[SYSTEM_KEYS.mixed_value],
        )
    loss = QMixerLoss(
        greedy,
        mixer,
        loss_function=cfg.algo.loss_function,
        delay_value=True,
        action_space="categorical",
    )
    loss.set_keys(
        action_value=ACTION_VALUE,
        local_value=CHOSEN_VALUE,
        global_value=SYSTEM_KEYS.mixed_value,
        action=ACTION,
        reward=KEYS.system_reward,
        done=KEYS.done,
        terminated=KEYS.terminated,
    )
    explore = _egreedy(cfg, env.full_action_spec_unbatched, ACTION)
    return TensorDictSequential(greedy, explore), explore, loss


_BUILDERS = {
    "da_rl": _da_rl,
    "gt_rl": _gt_rl,
    "central_dqn": _central_dqn,
    "vdn": _mixer,
    "qmix": _mixer,
}


def build_algorithm(cfg: TrainConfig, env: CooperativeCarryEnv) -> Algorithm:
    """Networks, policy, loss (with its value estimator) and target updater of ``cfg.algo.name``."""
    policy, explore, loss = _BUILDERS[cfg.algo.name](cfg, env)
    a = cfg.algo
    params = {"gamma": a.gamma}
    if a.value_estimator == "td_lambda":
        params["lmbda"] = a.lmbda
    loss.make_value_estimator(_ESTIMATORS[a.value_estimator], **params)
    if a.target_update == "hard":
        updater = HardUpdate(loss, value_network_update_interval=a.target_update_interval)
    else:
        updater = PolyakUpdate(loss, tau=a.tau)
    online_q, acting_q = policy[0], None
    if "target" in (a.acting_network, a.eval_network):  # a copy, synced to the target
        assert online_q is loss.value_network.module[0], "the policy's Q network is the loss's"
        acting_q = copy.deepcopy(online_q)
    if a.acting_network == "target":
        policy.module[0] = acting_q
    greedy_q = acting_q if a.eval_network == "target" else online_q
    greedy = TensorDictSequential(greedy_q, *(m for m in policy.module[1:] if m is not explore))
    alg = Algorithm(policy, explore, loss, updater, greedy, acting_q)
    alg.sync_acting_network()
    return alg
