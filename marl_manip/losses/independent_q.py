"""Independent (distributed approximate) Q-learning loss: DA-RL, section 2.1 of the paper."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey

from marl_manip.checks import is_real
from marl_manip.losses.group_q import GroupQLoss


class GreedyStateValue(TensorDictModuleBase):
    """Writes ``max_a Q^k(s, a)`` of a per-agent Q ``[*B, n_agents, A]`` as ``[*B, n_agents, 1]``.

    The keys are read from the owning loss's ``tensor_keys`` at call time, so that
    ``set_keys`` on the loss rewires this stage too.
    """

    def __init__(self, tensor_keys) -> None:
        super().__init__()
        self._keys = tensor_keys

    @property
    def in_keys(self):
        return [self._keys.action_value]

    @property
    def out_keys(self):
        return [self._keys.value]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q = tensordict.get(self._keys.action_value)
        tensordict.set(self._keys.value, q.max(dim=-1, keepdim=True).values)
        return tensordict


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
        hysteresis (float): weight in ``(0, 1]`` of the loss on negative TD errors (hysteretic
            Q-learning, see below). Defaults to ``1.0``.
        advantage_learning (float): ``alpha`` in ``[0, 1)`` of the advantage-learning target (see
            below). Defaults to ``0.0`` (the Q-learning target).
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"``. Applied over the batch
            for each agent; ``"loss"`` is the sum of the per-agent terms.
        use_prioritized_weights (bool or "auto"): weight the loss by
            ``tensor_keys.priority_weight`` when present. Defaults to ``"auto"``.

    Hysteretic Q-learning (Matignon et al., IROS 2007; Omidshafiei et al., ICML 2017) for
    independent learners of a cooperative task: ``hysteresis=beta < 1`` weights the loss of a
    transition whose TD error is negative (target below the prediction, often a teammate's
    exploratory action) by ``beta``, so each agent learns slower from disappointments than from
    successes; ``1`` (default) is plain Q-learning.

    Advantage learning (Baird, 1999; Bellemare et al., AAAI 2016, "Increasing the Action Gap"):
    ``advantage_learning=alpha > 0`` lowers the target of the action taken by ``alpha`` times its
    gap to the greedy one under the target network,
    :math:`y - \alpha\,(\max_b Q^k_{target}(s, b) - Q^k_{target}(s, a^k))`. The greedy actions of
    the fixed point are Q-learning's, but every other action's value sits further below, so the
    small per-update errors of a network trained on a slowly changing reward (RS-1's per-step
    distance, a few hundredths near the target) no longer flip the greedy action.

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
    class _AcceptedKeys(GroupQLoss._AcceptedKeys):
        """The keys of :class:`GroupQLoss._AcceptedKeys`, and:

        Attributes:
            value (NestedKey): greedy state value ``max_a Q`` ``[*B, n_agents, 1]`` written by the
                loss's greedy stage and read by the value estimator.
                Defaults to ``("agents", "chosen_action_value")``.
            action_value (NestedKey): per-agent Q values ``[*B, n_agents, A]`` written by the
                value network. Defaults to ``("agents", "action_value")``.
        """

        value: NestedKey = ("agents", "chosen_action_value")
        action_value: NestedKey = ("agents", "action_value")

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def __init__(
        self,
        value_network: TensorDictModule,
        *,
        loss_function: str = "l2",
        delay_value: bool = True,
        double_dqn: bool = False,
        hysteresis: float = 1.0,
        advantage_learning: float = 0.0,
        reduction: str = "mean",
        use_prioritized_weights: str | bool = "auto",
    ) -> None:
        super().__init__(
            loss_function=loss_function,
            reduction=reduction,
            delay_value=delay_value,
            use_prioritized_weights=use_prioritized_weights,
        )
        self._require_target("double_dqn", double_dqn)
        self.double_dqn = double_dqn
        if not is_real(hysteresis):
            raise TypeError(f"hysteresis={hysteresis!r}; expected a float in (0, 1]")
        if not 0 < hysteresis <= 1:
            raise ValueError(f"hysteresis={hysteresis!r}; expected a float in (0, 1]")
        self.negative_td_weight = float(hysteresis)
        if not is_real(advantage_learning):
            raise TypeError(
                f"advantage_learning={advantage_learning!r}; expected a float in [0, 1)"
            )
        if not 0 <= advantage_learning < 1:
            raise ValueError(
                f"advantage_learning={advantage_learning!r}; expected a float in [0, 1)"
            )
        self.advantage_learning = float(advantage_learning)
        # Q network, then the greedy stage: the estimator's value network is the pair.
        self._set_value_network(value_network, GreedyStateValue(self.tensor_keys))

    # -------------------------------------------------------------- forward
    def _q_values(self, tensordict: TensorDictBase, *, target: bool = False) -> torch.Tensor:
        return self._network_output(tensordict, self.tensor_keys.action_value, target=target)

    def _expected_output(self, key) -> str:
        return "per-agent Q values [*B, n_agents, A]"

    def _predicted_q(self, td, action, group_shape) -> torch.Tensor:
        q = self._q_values(td)  # [*B, n_agents, A]
        self._check_shape(
            f"Q values {self.tensor_keys.action_value!r}",
            q,
            (*group_shape, q.shape[-1]),
            "[*B, n_agents, A], matching the reward's [*B, n_agents, 1]",
        )
        action = self._taken_action(action, group_shape, (q.shape[-1],) * group_shape[-1])
        return q.gather(-1, action.unsqueeze(-1))  # [*B, n_agents, 1]

    @property
    def _double_estimator(self) -> bool:
        return self.double_dqn

    def _double_next_value(self, next_td, group_shape) -> torch.Tensor:
        q = self._q_values(next_td)
        # the argmax along a contiguous last dim (the same indices): torch's CPU argmax along a
        # strided one, as AgentMLP's output (a view of its feature-major product), is 5x slower
        next_a = (q if q.stride(-1) == 1 else q.contiguous()).argmax(-1)
        next_q = self._q_values(next_td, target=True)
        return next_q.gather(-1, next_a.unsqueeze(-1))

    def _value_target(self, td: TensorDictBase, group_shape: torch.Size) -> torch.Tensor:
        target = super()._value_target(td, group_shape)
        if not self.advantage_learning:
            return target
        with torch.no_grad():  # the taken action's gap to the greedy one, under the target net
            q = self._q_values(td, target=True)  # [*B, n_agents, A]
            action = self._categorical_action(td.get(self.tensor_keys.action), group_shape)
            gap = q.max(-1, keepdim=True).values - q.gather(-1, action.unsqueeze(-1))
        return target - self.advantage_learning * gap
