"""Independent (distributed approximate) Q-learning loss: DA-RL, section 2.1 of the paper."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential, dispatch
from tensordict.utils import NestedKey
from torchrl.objectives.utils import distance_loss

from marl_manip.losses._utils import (
    GreedyStateValue,
    check_action_range,
    check_shape,
    expand_group_flag,
    reduce_per_agent,
)
from marl_manip.losses.group_q import GroupQLoss

LOSS_FUNCTIONS = ("l1", "l2", "smooth_l1")
REDUCTIONS = ("none", "mean", "sum")


class IndependentQLoss(GroupQLoss):
    r"""Independent Q-learning for a group of agents, each on its own reward (DA-RL).

    Each agent ``k`` has a Q head ``Q^k(s, a^k)`` (one output per agent: ``[*B, n_agents, A]``)
    and is trained on its own reward :math:`r^k` with the TD target
    :math:`r^k + \gamma (1 - \text{terminated}) \max_a Q^k_{target}(s', a)`
    (or, with ``double_dqn=True``, the target's value at the online argmax).

    Args:
        value_network (TensorDictModule): reads the observation keys and writes the per-agent
            Q values at ``tensor_keys.action_value`` (default ``("agents", "action_value")``,
            shape ``[*B, n_agents, A]``). The loss appends a greedy stage that writes
            ``max_a Q`` at ``tensor_keys.value``; the value estimator reads that stage.

    Keyword Args:
        loss_function (str): ``"l2"`` (default), ``"l1"`` or ``"smooth_l1"``.
        delay_value (bool): keep a target copy of the parameters (``target_value_network_params``),
            updated by a TorchRL updater such as :class:`~torchrl.objectives.SoftUpdate`.
            Defaults to ``True``.
        double_dqn (bool): next action from the online network, its value from the target
            network. Requires ``delay_value=True``. Defaults to ``False``.
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"``. Applied over the batch
            for each agent; ``"loss"`` is the sum of the per-agent terms.
        use_prioritized_weights (bool or "auto"): weight the loss by
            ``tensor_keys.priority_weight`` when present. Defaults to ``"auto"``.

    Value estimators: TD(0) (default), TD(1) and TD(λ) through :meth:`make_value_estimator`.
    n-step returns: TorchRL's :class:`~torchrl.data.postprocs.MultiStep` (with
    ``reward_keys = (("agents", "reward"),)``) sums the per-agent rewards and writes
    ``"steps_to_next_obs"`` (``[*B]``), which the loss expands to the group and uses as
    :math:`\gamma^{n}`.

    Done and terminated may sit at the root (``[*B, 1]``) or in the group
    (``[*B, n_agents, 1]``); the loss expands root flags itself.

    Output: ``"loss"`` (scalar, sum over agents), ``("agents", "loss")`` ``[n_agents]``,
    ``("agents", "td_error")`` ``[n_agents]`` (mean squared TD error) and ``"q_values"`` (mean
    predicted Q); the per-agent entries sit in the reward key's group (``"agents"``). The priority
    ``tensor_keys.priority`` (``[*B]``, squared TD error averaged over agents) is written into the
    input tensordict for prioritized replay.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import MLP
        >>> from marl_manip.losses import IndependentQLoss
        >>> B, n_agents, obs_dim, A = 8, 2, 5, 3
        >>> qnet = TensorDictModule(
        ...     MLP(in_features=obs_dim, out_features=A, num_cells=[16]),
        ...     in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")])
        >>> loss = IndependentQLoss(qnet)
        >>> loss.make_value_estimator(gamma=0.9)  # doctest: +ELLIPSIS
        IndependentQLoss(...)
        >>> data = TensorDict({
        ...     "agents": TensorDict({
        ...         "observation": torch.randn(B, n_agents, obs_dim),
        ...         "action": torch.randint(A, (B, n_agents))}, [B, n_agents]),
        ...     "next": TensorDict({
        ...         "agents": TensorDict({
        ...             "observation": torch.randn(B, n_agents, obs_dim),
        ...             "reward": torch.randn(B, n_agents, 1)}, [B, n_agents]),
        ...         "done": torch.zeros(B, 1, dtype=torch.bool),
        ...         "terminated": torch.zeros(B, 1, dtype=torch.bool)}, [B]),
        ... }, [B])
        >>> out = loss(data)
        >>> out["loss"].shape, out["agents", "loss"].shape, data["td_error"].shape
        (torch.Size([]), torch.Size([2]), torch.Size([8]))
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        This class defines which tensordict keys can be set using
        ``.set_keys(key_name=key_value)`` and their default values.

        Attributes:
            advantage (NestedKey): where the value estimator writes the advantage.
                Defaults to ``"advantage"``.
            value_target (NestedKey): where the value estimator writes the target.
                Defaults to ``"value_target"``.
            value (NestedKey): greedy state value ``max_a Q`` ``[*B, n_agents, 1]`` written by the
                loss's greedy stage and read by the value estimator.
                Defaults to ``("agents", "chosen_action_value")``.
            action_value (NestedKey): per-agent Q values ``[*B, n_agents, A]`` written by the
                value network. Defaults to ``("agents", "action_value")``.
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
        value: NestedKey = ("agents", "chosen_action_value")
        action_value: NestedKey = ("agents", "action_value")
        action: NestedKey = ("agents", "action")
        priority: NestedKey = "td_error"
        reward: NestedKey = ("agents", "reward")
        done: NestedKey = ("agents", "done")
        terminated: NestedKey = ("agents", "terminated")
        steps_to_next_obs: NestedKey = ("agents", "steps_to_next_obs")
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def __init__(
        self,
        value_network: TensorDictModule,
        *,
        loss_function: str = "l2",
        delay_value: bool = True,
        double_dqn: bool = False,
        reduction: str = "mean",
        use_prioritized_weights: str | bool = "auto",
    ) -> None:
        super().__init__()
        _check_options(loss_function, reduction, delay_value, double_dqn)
        self.loss_function = loss_function
        self.reduction = reduction
        self.delay_value = delay_value
        self.double_dqn = double_dqn
        self.use_prioritized_weights = use_prioritized_weights
        self._in_keys = None
        # Q network, then the greedy stage: the estimator's value network is the pair.
        self.convert_to_functional(
            TensorDictSequential(value_network, GreedyStateValue(self.tensor_keys)),
            "value_network",
            create_target_params=self.delay_value,
        )

    # -------------------------------------------------------------- forward
    def _q_values(self, tensordict: TensorDictBase, params: TensorDictBase) -> torch.Tensor:
        return self._network_output(tensordict, params, self.tensor_keys.action_value)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Computes the per-agent TD loss on ``tensordict`` (see the class docstring for keys)."""
        td = tensordict.clone(False)
        reward = td.get(("next", self.tensor_keys.reward))
        prepare_group_flags(td, self.tensor_keys, reward)
        q = self._q_values(td, self.value_network_params)  # [*B, n_agents, A]
        action = tensordict.get(self.tensor_keys.action)
        check_shape(
            f"Q values {self.tensor_keys.action_value!r}",
            q,
            (*reward.shape[:-1], q.shape[-1]),
            "[*B, n_agents, A], matching the reward's [*B, n_agents, 1]",
        )
        action = _categorical_action(action, reward.shape[:-1], self.tensor_keys.action)
        check_action_range(action, (q.shape[-1],) * action.shape[-1], self.tensor_keys.action)
        pred = q.gather(-1, action.unsqueeze(-1))  # [*B, n_agents, 1]

        next_value = None
        if self.double_dqn:
            next_td = td.get("next").clone(False)
            with torch.no_grad():
                next_a = self._q_values(next_td, self.value_network_params.data).argmax(-1)
                next_q = self._q_values(next_td, self.target_value_network_params)
                next_value = next_q.gather(-1, next_a.unsqueeze(-1))
        target = self.value_estimator.value_estimate(
            td, target_params=self.target_value_network_params, next_value=next_value
        )
        return _td_output(self, tensordict, pred, target)


def prepare_group_flags(td: TensorDictBase, keys, reward: torch.Tensor) -> None:
    """Expands done/terminated (and ``steps_to_next_obs`` when present) to ``reward``'s shape."""
    expand_group_flag(td, keys.done, reward.shape)
    expand_group_flag(td, keys.terminated, reward.shape, fallback=keys.done)
    steps = td.get(keys.steps_to_next_obs, default=None)
    root_steps = td.get(_leaf(keys.steps_to_next_obs), default=None)
    steps = root_steps if steps is None else steps
    if steps is not None:
        lead = reward.shape[:-2]  # [*B]
        if steps.shape in (lead, (*lead, 1)):  # root count, as MultiStep writes it
            steps = steps.reshape(*lead, 1, 1)
        td.set(keys.steps_to_next_obs, steps.expand(reward.shape))


def _leaf(key: NestedKey) -> str:
    return key if isinstance(key, str) else key[-1]


def _categorical_action(action: torch.Tensor, group_shape, key) -> torch.Tensor:
    """Returns integer actions ``[*B, n_agents]``; accepts a trailing singleton."""
    if action.dtype.is_floating_point or action.dtype == torch.bool:
        raise TypeError(
            f"The action {key!r} has dtype {action.dtype}; expected integer (categorical) "
            "actions [*B, n_agents]. One-hot actions are not supported."
        )
    if action.shape == (*group_shape, 1):
        action = action.squeeze(-1)
    check_shape(f"action {key!r}", action, tuple(group_shape), "[*B, n_agents]")
    return action


def _check_options(loss_function, reduction, delay_value, double_dqn) -> None:
    if loss_function not in LOSS_FUNCTIONS:
        raise ValueError(f"loss_function={loss_function!r}; expected one of {LOSS_FUNCTIONS}.")
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction={reduction!r}; expected one of {REDUCTIONS}.")
    if double_dqn and not delay_value:
        raise ValueError("double_dqn=True requires delay_value=True.")


def _td_output(loss_module, tensordict, pred, target) -> TensorDict:
    """Loss terms from ``pred`` and ``target`` ``[*B, n_agents, 1]``; writes the priority."""
    if target.shape != pred.shape:
        raise ValueError(
            f"The value target has shape {tuple(target.shape)} but the predicted Q has shape "
            f"{tuple(pred.shape)}; both must be [*B, n_agents, 1]."
        )
    pred, target = pred.squeeze(-1), target.squeeze(-1)  # [*B, n_agents]
    with torch.no_grad():
        sq_err = (pred - target).pow(2)
        tensordict.set(loss_module.tensor_keys.priority, sq_err.mean(-1), inplace=True)
    loss = distance_loss(pred, target, loss_module.loss_function)
    per_agent = reduce_per_agent(loss_module, loss, tensordict)
    n_agents = pred.shape[-1]
    batch_dims = tuple(range(sq_err.ndim - 1))
    out = TensorDict(
        {
            "loss": per_agent.sum(-1) if loss_module.reduction != "none" else per_agent,
            "q_values": pred.detach().mean(),
        },
        [],
    )
    if loss_module.reduction != "none":
        agents = TensorDict({"loss": per_agent, "td_error": sq_err.mean(batch_dims)}, [n_agents])
        reward_key = loss_module.tensor_keys.reward  # the per-agent terms go in its group
        out.set(
            reward_key[:-1] if isinstance(reward_key, tuple) and len(reward_key) > 1 else "agents",
            agents,
        )
    return out
