"""The base of the group Q losses (:class:`IndependentQLoss`, :class:`NashQLoss`).

Both wrap the Q network with a value stage (the greedy or the Nash state value) so that TorchRL's
value estimators (TD(0), TD(1), TD(lambda)) can bootstrap through it, keep target parameters via
``convert_to_functional``, declare the same data keys, and turn a prediction and a target
``[*B, n_agents, 1]`` into the same loss terms. No forward swaps parameters: the online network
holds its parameters, a copy of it holds the target ones (:meth:`GroupQLoss._q_network`), and the
next-state value is computed here and handed to the estimator. :class:`GroupQLoss` holds all of
that; a subclass holds its ``_AcceptedKeys``, its value stage and its ``forward``.

A subclass:

1. declares ``_AcceptedKeys`` deriving from :class:`GroupQLoss._AcceptedKeys` (the keys every
   group Q loss reads), adding ``value`` and its Q network's output keys;
2. calls ``super().__init__(loss_function=..., reduction=..., delay_value=...,
   use_prioritized_weights=...)``, then :meth:`GroupQLoss._require_target` for a double-estimator
   option, then :meth:`GroupQLoss._set_value_network` with its Q network and value stage;
3. gives the hooks of :meth:`GroupQLoss.forward`: ``_expected_output`` (what its network writes at
   a key, for error messages), ``_predicted_q`` (runs the Q network with
   :meth:`GroupQLoss._network_output`, or the network's own ``joint_payoff`` found by
   :meth:`GroupQLoss._joint_payoff_network`, checks its output and the action with
   :meth:`GroupQLoss._taken_action`, returns the Q of the action taken), ``_double_estimator``
   (whether the double-estimator option is on) and ``_double_next_value`` (the next-state value
   of that option).
"""

from __future__ import annotations

from collections.abc import Sequence
from copy import deepcopy
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import (
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
    dispatch,
)
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators, dispatch_value_estimator, distance_loss
from torchrl.objectives.value import ValueEstimatorBase

from marl_manip.modules.agent_mlp import refuse_legacy_state_dict

__all__ = ["GroupQLoss"]


class GroupQLoss(LossModule):
    """Base of the per-agent Q losses: ``value_network = TensorDictSequential(q_net, value_stage)``.

    Keyword Args:
        loss_function (str): one of :attr:`LOSS_FUNCTIONS` (``"l1"``, ``"l2"``, ``"smooth_l1"``).
        reduction (str): one of :attr:`REDUCTIONS` (``"none"``, ``"mean"``, ``"sum"``), applied
            over the batch for each agent.
        delay_value (bool): keep target parameters (``target_value_network_params``).
        use_prioritized_weights (bool or "auto"): weight the loss by
            ``tensor_keys.priority_weight`` when present.
    """

    @dataclass
    class _AcceptedKeys:
        """The tensordict keys every group Q loss reads; a subclass adds ``value`` and its own.

        This class defines which tensordict keys can be set using
        ``.set_keys(key_name=key_value)`` and their default values.

        Attributes:
            advantage (NestedKey): where the value estimator writes the advantage.
                Defaults to ``"advantage"``.
            value_target (NestedKey): where the value estimator writes the target.
                Defaults to ``"value_target"``.
            action (NestedKey): actions taken ``[*B, n_agents]`` (integer, categorical).
                Defaults to ``("agents", "action")``.
            priority (NestedKey): where the per-sample priority ``[*B]`` is written.
                Defaults to ``"td_error"``.
            reward (NestedKey): per-agent reward ``[*B, n_agents, 1]`` under ``"next"``.
                Defaults to ``("agents", "reward")``.
            done (NestedKey): done flag under ``"next"``; a missing group entry is taken from
                the root. Defaults to ``("agents", "done")``.
            terminated (NestedKey): terminated flag under ``"next"``; a missing group entry is
                taken from the root, then from done. Defaults to ``("agents", "terminated")``.
            steps_to_next_obs (NestedKey): n-step count written by
                :class:`~torchrl.data.postprocs.MultiStep` (root ``[*B]``/``[*B, 1]`` or group).
                Defaults to ``("agents", "steps_to_next_obs")``.
            priority_weight (NestedKey): importance weights of a prioritized replay buffer.
                Defaults to ``"priority_weight"``.
        """

        advantage: NestedKey = "advantage"
        value_target: NestedKey = "value_target"
        action: NestedKey = ("agents", "action")
        priority: NestedKey = "td_error"
        reward: NestedKey = ("agents", "reward")
        done: NestedKey = ("agents", "done")
        terminated: NestedKey = ("agents", "terminated")
        steps_to_next_obs: NestedKey = ("agents", "steps_to_next_obs")
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    LOSS_FUNCTIONS = ("l1", "l2", "smooth_l1")
    REDUCTIONS = ("none", "mean", "sum")

    default_value_estimator = ValueEstimators.TD0
    out_keys = ["loss"]
    SUPPORTED_VALUE_ESTIMATORS = (
        ValueEstimators.TD0,
        ValueEstimators.TD1,
        ValueEstimators.TDLambda,
    )

    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(
        self,
        *,
        loss_function: str,
        reduction: str,
        delay_value: bool,
        use_prioritized_weights: str | bool,
    ) -> None:
        super().__init__()
        if loss_function not in self.LOSS_FUNCTIONS:
            raise ValueError(
                f"loss_function={loss_function!r}; expected one of {self.LOSS_FUNCTIONS}."
            )
        if reduction not in self.REDUCTIONS:
            raise ValueError(f"reduction={reduction!r}; expected one of {self.REDUCTIONS}.")
        self.loss_function = loss_function
        self.reduction = reduction
        self.delay_value = delay_value
        self.use_prioritized_weights = use_prioritized_weights
        self.negative_td_weight = 1.0  # < 1: hysteretic (IndependentQLoss's ``hysteresis``)
        self._in_keys = None

    def _require_target(self, option: str, enabled: bool) -> None:
        """Raises a ValueError if the double-estimator ``option`` is on without target params."""
        if enabled and not self.delay_value:
            raise ValueError(f"{option}=True requires delay_value=True.")

    def _set_value_network(
        self, q_network: TensorDictModule, value_stage: TensorDictModuleBase
    ) -> None:
        """Registers ``TensorDictSequential(q_network, value_stage)`` as ``value_network``.

        The value stage reads the Q network's output and writes ``tensor_keys.value``
        ``[*B, n_agents, 1]``, the state value the estimator bootstraps on. Target parameters are
        created when ``delay_value`` is set.
        """
        self.convert_to_functional(
            TensorDictSequential(q_network, value_stage),
            "value_network",
            create_target_params=self.delay_value,
        )
        self._unbind_target()

    # ------------------------------------------------------------- networks
    def _q_network(self, *, target: bool) -> TensorDictModuleBase:
        """The Q network on the online parameters, or (``target=True``, with ``delay_value``) a
        copy of it on the target parameters.

        Nothing is swapped per call: the online network holds the parameters of
        ``value_network_params`` itself (TorchRL shares them), and the copy holds the tensors of
        ``target_value_network_params``, which TorchRL's updaters (:class:`SoftUpdate`,
        :class:`HardUpdate`) change in place. The copy is made on first use and again after
        :meth:`load_state_dict` or a device/dtype move (``_apply``), which may replace them.
        """
        online = self.value_network.module[0]
        if not (target and self.delay_value):
            return online
        copy = self.__dict__.get("_target_q_network")
        if copy is None:
            copy = deepcopy(online)
            # not a registered submodule: its tensors are target_value_network_params'
            self.target_value_network_params["module", "0"].to_module(copy)
            self.__dict__["_target_q_network"] = copy
        return copy

    def _unbind_target(self) -> None:
        self.__dict__.pop("_target_q_network", None)

    def _apply(self, fn, *args, **kwargs):
        self._unbind_target()
        return super()._apply(fn, *args, **kwargs)

    def load_state_dict(self, state_dict, *args, **kwargs):
        """:meth:`torch.nn.Module.load_state_dict`; refuses a ``state_dict`` whose AgentMLP
        parameters have the ``MultiAgentMLP`` layout, naming the converter."""
        refuse_legacy_state_dict(state_dict)
        self._unbind_target()
        return super().load_state_dict(state_dict, *args, **kwargs)

    # ----------------------------------------------------------------- keys
    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._refresh_value_network_keys()  # the value stage reads tensor_keys
        if self._value_estimator is not None:
            self._value_estimator.set_keys(**self._estimator_keys())
        self._set_in_keys()

    def _refresh_value_network_keys(self) -> None:
        """Recomputes ``value_network``'s in/out keys after its stages changed theirs.

        As ``TensorDictSequential`` computes them: the inputs no earlier stage writes, and every
        stage's outputs (a key written twice counted at its last writer).
        """
        in_keys, out_keys = [], []
        for stage in self.value_network.module:
            for key in stage.in_keys:
                if key not in out_keys + in_keys:
                    in_keys.append(key)
            out_keys += stage.out_keys
        self.value_network.in_keys = in_keys
        self.value_network.out_keys = [
            key for i, key in enumerate(out_keys) if key not in out_keys[i + 1 :]
        ]

    def _estimator_keys(self) -> dict:
        keys = self.tensor_keys
        return {
            "advantage": keys.advantage,
            "value_target": keys.value_target,
            "value": keys.value,
            "reward": keys.reward,
            "done": keys.done,
            "terminated": keys.terminated,
            "steps_to_next_obs": keys.steps_to_next_obs,
        }

    def _set_in_keys(self):
        net_in_keys = self.value_network.module[0].in_keys
        keys = [
            self.tensor_keys.action,
            ("next", self.tensor_keys.reward),
            ("next", self.tensor_keys.done),
            ("next", self.tensor_keys.terminated),
            *net_in_keys,
            *[("next", key) for key in net_in_keys],
        ]
        self._in_keys = list(dict.fromkeys(keys))

    @property
    def in_keys(self):
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams):
        if value_type is None:
            value_type = self.default_value_estimator
        if isinstance(value_type, ValueEstimatorBase) or (
            isinstance(value_type, type) and issubclass(value_type, ValueEstimatorBase)
        ):
            return LossModule.make_value_estimator(self, value_type, **hyperparams)
        dispatch_value_estimator(
            self,
            value_type,
            supported=self.SUPPORTED_VALUE_ESTIMATORS,
            tensor_keys=self._estimator_keys(),
            value_network=self.value_network,
            **hyperparams,
        )
        return self

    # -------------------------------------------------------------- forward
    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Computes the per-agent TD loss on ``tensordict`` (see the subclass's docstring).

        The prediction is :meth:`_predicted_q`; the target is :meth:`_value_target`.
        """
        td = tensordict.clone(False)
        reward = td.get(("next", self.tensor_keys.reward))
        group_shape = reward.shape[:-1]  # [*B, n_agents]
        self._prepare_group_flags(td, reward)
        pred = self._predicted_q(td, tensordict.get(self.tensor_keys.action), group_shape)
        return self._td_output(tensordict, pred, self._value_target(td, group_shape))

    def _value_target(self, td: TensorDictBase, group_shape: torch.Size) -> torch.Tensor:
        """The value estimator's target ``[*B, n_agents, 1]`` on the next-state value, computed
        here without grad and handed to the estimator: the value stage on the target Q, or
        :meth:`_double_next_value` when :attr:`_double_estimator` is on.

        ``td`` is the shallow copy with the group flags.
        """
        next_td = td.get("next").clone(False)
        with torch.no_grad():
            if self._double_estimator:
                next_value = self._double_next_value(next_td, group_shape)
            else:  # what the estimator computes with the target parameters, without a swap
                network, stage = self._q_network(target=True), self.value_network.module[1]
                written = network(next_td)
                for key in stage.in_keys:
                    self._written_output(network, written, key)
                next_value = stage(written).get(self.tensor_keys.value)
        return self.value_estimator.value_estimate(td, next_value=next_value)

    def _predicted_q(
        self, td: TensorDictBase, action: torch.Tensor, group_shape: torch.Size
    ) -> torch.Tensor:
        """The online Q ``[*B, n_agents, 1]`` of the ``action`` taken (as stored in the input).

        ``td`` is the shallow copy with the group flags; ``group_shape`` is ``[*B, n_agents]``.
        """
        raise NotImplementedError

    @property
    def _double_estimator(self) -> bool:
        """Whether the double-estimator option (``double_dqn``, ``double_nash``) is on."""
        raise NotImplementedError

    def _double_next_value(self, next_td: TensorDictBase, group_shape: torch.Size) -> torch.Tensor:
        """The double estimator's next-state value ``[*B, n_agents, 1]`` (called without grad).

        ``next_td`` is a shallow copy of the ``"next"`` entry.
        """
        raise NotImplementedError

    # ---------------------------------------------------------------- inputs
    def _network_output(
        self, tensordict: TensorDictBase, key: NestedKey, *, target: bool = False
    ) -> torch.Tensor:
        """Run the Q network (not the value stage), online or ``target``; return its output at
        ``key``.

        Raises:
            KeyError: the network did not write ``key`` (the message names the key, what the loss
                expects there and the entries the network wrote).
        """
        network = self._q_network(target=target)
        return self._written_output(network, network(tensordict), key)

    def _written_output(
        self, network: TensorDictModuleBase, written: TensorDictBase, key: NestedKey
    ) -> torch.Tensor:
        """``written[key]``, what ``network`` wrote; a KeyError as in :meth:`_network_output`."""
        output = written.get(key, default=None)
        if output is None:
            wrote = [k for k in network.out_keys if written.get(k, default=None) is not None]
            raise KeyError(
                f"{type(self).__name__} reads {self._expected_output(key)} at {key!r}, but its "
                f"value network wrote {wrote} (its out_keys {network.out_keys}) and {key!r} is "
                "not among them; give the network that out_key or point the loss at the "
                "network's output with loss.set_keys(...)."
            )
        return output

    def _joint_payoff_network(self, group_shape: torch.Size) -> torch.nn.Module | None:
        """The online Q network's module when it computes ``Q^k`` at a joint action itself
        (``joint_payoff(observation, action) -> [*B, N]``, as :class:`JointQNet` and
        :class:`PairwiseQNet` do: only the selected outputs) and reads one observation key;
        otherwise ``None``.

        Raises:
            ValueError: the network's ``n_agents`` differs from the reward group's.
        """
        module = self._q_network(target=False)
        net = getattr(module, "module", None)
        if not (callable(getattr(net, "joint_payoff", None)) and len(module.in_keys) == 1):
            return None
        if net.n_agents != group_shape[-1]:
            raise ValueError(
                f"the value network has n_agents={net.n_agents}; the reward's group has "
                f"{group_shape[-1]} agents ([*B, n_agents, 1] = {(*group_shape, 1)})"
            )
        return net

    def _expected_output(self, key: NestedKey) -> str:
        """What the loss expects at its network output ``key`` (for error messages)."""
        raise NotImplementedError

    def _prepare_group_flags(self, td: TensorDictBase, reward: torch.Tensor) -> None:
        """Expands done/terminated (and ``steps_to_next_obs`` when present) to ``reward``'s shape.

        ``td`` is a shallow copy of the input; ``reward`` is ``[*B, n_agents, 1]``.
        """
        keys = self.tensor_keys
        _expand_group_flag(td, keys.done, reward.shape)
        _expand_group_flag(td, keys.terminated, reward.shape, fallback=keys.done)
        steps = td.get(keys.steps_to_next_obs, default=None)
        root_steps = td.get(_leaf(keys.steps_to_next_obs), default=None)
        steps = root_steps if steps is None else steps
        if steps is not None:
            lead = reward.shape[:-2]  # [*B]
            if steps.shape in (lead, (*lead, 1)):  # root count, as MultiStep writes it
                steps = steps.reshape(*lead, 1, 1)
            td.set(keys.steps_to_next_obs, steps.expand(reward.shape))

    def _categorical_action(self, action: torch.Tensor, group_shape) -> torch.Tensor:
        """Returns integer actions ``[*B, n_agents]``; accepts a trailing singleton."""
        key = self.tensor_keys.action
        if action.dtype.is_floating_point or action.dtype == torch.bool:
            raise TypeError(
                f"The action {key!r} has dtype {action.dtype}; expected integer (categorical) "
                "actions [*B, n_agents]. One-hot actions are not supported."
            )
        if action.shape == (*group_shape, 1):
            action = action.squeeze(-1)
        self._check_shape(f"action {key!r}", action, tuple(group_shape), "[*B, n_agents]")
        return action

    def _taken_action(
        self, action: torch.Tensor, group_shape, n_actions: Sequence[int]
    ) -> torch.Tensor:
        """Integer actions ``[*B, n_agents]``, checked by :meth:`_categorical_action` and range."""
        action = self._categorical_action(action, group_shape)
        self._check_action_range(action, n_actions)
        return action

    def _check_action_range(self, action: torch.Tensor, n_actions: Sequence[int]) -> None:
        """Raises a ValueError if ``action [*B, n_agents]`` leaves ``[0, A_i)`` for some agent."""
        high = torch.tensor(tuple(n_actions), device=action.device)
        if ((action < 0) | (action >= high)).any():
            raise ValueError(
                f"The action {self.tensor_keys.action!r} holds values outside [0, A_i) for "
                f"n_actions={tuple(n_actions)}."
            )

    @staticmethod
    def _check_shape(name: str, tensor: torch.Tensor, expected: tuple, layout: str) -> None:
        """Raises a ValueError naming ``name`` if ``tensor.shape`` differs from ``expected``."""
        if tuple(tensor.shape) != tuple(expected):
            raise ValueError(
                f"{name} has shape {tuple(tensor.shape)}, expected {tuple(expected)} ({layout})."
            )

    # ---------------------------------------------------------------- output
    def _td_output(
        self, tensordict: TensorDictBase, pred: torch.Tensor, target: torch.Tensor
    ) -> TensorDict:
        """Loss terms from ``pred`` and ``target`` ``[*B, n_agents, 1]``; writes the priority.

        Returns ``"loss"`` (summed over agents), ``"q_values"`` and, unless ``reduction`` is
        ``"none"``, ``"loss"`` and ``"td_error"`` ``[n_agents]`` in the reward key's group. The
        priority ``tensor_keys.priority`` ``[*B]`` (squared TD error averaged over agents) is
        written into ``tensordict``, the caller's input.
        """
        if target.shape != pred.shape:
            raise ValueError(
                f"The value target has shape {tuple(target.shape)} but the predicted Q has shape "
                f"{tuple(pred.shape)}; both must be [*B, n_agents, 1]."
            )
        pred, target = pred.squeeze(-1), target.squeeze(-1)  # [*B, n_agents]
        with torch.no_grad():
            sq_err = (pred - target).pow(2)
            tensordict.set(self.tensor_keys.priority, sq_err.mean(-1), inplace=True)
        loss = distance_loss(pred, target, self.loss_function)
        if self.negative_td_weight != 1.0:  # hysteretic: disappointments weigh less
            loss = torch.where(target < pred, loss * self.negative_td_weight, loss)
        per_agent = self._reduce_per_agent(loss, tensordict)
        n_agents = pred.shape[-1]
        batch_dims = tuple(range(sq_err.ndim - 1))
        out = TensorDict(
            {
                "loss": per_agent.sum(-1) if self.reduction != "none" else per_agent,
                "q_values": pred.detach().mean(),
            },
            [],
        )
        if self.reduction != "none":
            agents = TensorDict(
                {"loss": per_agent, "td_error": sq_err.mean(batch_dims)}, [n_agents]
            )
            reward_key = self.tensor_keys.reward  # the per-agent terms go in its group
            out.set(
                reward_key[:-1]
                if isinstance(reward_key, tuple) and len(reward_key) > 1
                else "agents",
                agents,
            )
        return out

    def _reduce_per_agent(self, loss: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        """Reduces ``loss [*B, n_agents]`` over the batch separately for each agent.

        Returns ``loss`` unchanged (``[*B, n_agents]``) when ``reduction`` is ``"none"``,
        otherwise a ``[n_agents]`` tensor. Masks and priority weights are applied by
        :meth:`~torchrl.objectives.LossModule._reduce_loss`.
        """
        weights = self._maybe_get_priority_weight(tensordict)
        if self.reduction == "none":
            return self._reduce_loss(loss, tensordict, weights=weights)
        return torch.stack(
            [
                self._reduce_loss(loss[..., k], tensordict, weights=weights)
                for k in range(loss.shape[-1])
            ]
        )


def _leaf(key: NestedKey) -> str:
    return key if isinstance(key, str) else key[-1]


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def _expand_group_flag(
    tensordict: TensorDictBase,
    key: NestedKey,
    target_shape: torch.Size,
    *,
    fallback: NestedKey | None = None,
) -> None:
    """Writes ``("next", *key)`` expanded to ``target_shape`` (the per-agent reward shape).

    Done and terminated flags may sit at the root (``[*B, 1]``) or in the agent group
    (``[*B, n_agents, 1]``). The flag is read from ``("next", *key)``; where that entry is
    missing, from the root entry with the same leaf name; where that is missing too, from
    ``("next", *fallback)`` (terminated falls back on done, as in TorchRL's estimators).
    The expanded flag is written back at ``("next", *key)`` of ``tensordict``, which must be
    a (shallow) copy of the user's data.

    Raises:
        KeyError: if none of the candidate entries is present.
        ValueError: if the flag cannot be broadcast to ``target_shape``.
    """
    key = _as_tuple(key)
    candidates = [("next", *key), ("next", key[-1])]
    if fallback is not None:
        fallback = _as_tuple(fallback)
        candidates += [("next", *fallback), ("next", fallback[-1])]
    flag = None
    for candidate in candidates:
        flag = tensordict.get(candidate, default=None)
        if flag is not None:
            break
    if flag is None:
        raise KeyError(
            f"None of the entries {candidates} is present in the input tensordict; "
            "the loss needs a done/terminated flag at the root ([*B, 1]) or in the agent "
            "group ([*B, n_agents, 1])."
        )
    n_lead = len(target_shape) - 2  # [*B]
    if flag.ndim == n_lead + 1:  # root flag [*B, 1]: insert the agent dim
        flag = flag.unsqueeze(-2)
    try:
        flag = flag.expand(target_shape)
    except RuntimeError as err:
        raise ValueError(
            f"The flag {candidate} has shape {tuple(flag.shape)}, which cannot be expanded to "
            f"the per-agent reward shape {tuple(target_shape)} ([*B, n_agents, 1])."
        ) from err
    tensordict.set(("next", *key), flag)
