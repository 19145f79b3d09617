"""Nash-Q loss on a joint-action Q network: GT-RL, section 2.2 and eq. (7) of the paper."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey

from marl_manip.losses.nash_target import NashStage, NashTargetLoss
from marl_manip.modules.joint_q import MAX_JOINT_ACTIONS, joint_action_count
from marl_manip.nash import NashValueOperator, expected_payoffs, solve_stage_games


class NashStateValue(NashStage):
    """Writes the stage-game Nash value of a joint Q: ``V^k(s) = pi(s)ᵀ Q^k(s) pi(s)``.

    Reads ``tensor_keys.joint_action_value`` ``[*B, N, A_1..A_N]`` and writes
    ``tensor_keys.value`` ``[*B, N, 1]``, without gradients. The last solution and the seconds
    spent solving are kept on the module (``last_solution``, ``solve_time``) for the loss's
    diagnostics. Keys are read from the owning loss's ``tensor_keys`` at call time. Without an
    ``operator``, a ``NashValueOperator(n_agents=N)`` is built on the first call.
    """

    def __init__(self, operator: NashValueOperator | None, tensor_keys) -> None:
        super().__init__(tensor_keys)
        self.operator = operator

    @property
    def in_keys(self):
        return [self._keys.joint_action_value]

    def solve(self, joint_q: torch.Tensor, n_agents: int):
        """Timed :func:`solve_stage_games`; keeps the solution for diagnostics."""
        if self.operator is None:  # built on first use, once n_agents is known
            self.operator = NashValueOperator(n_agents=n_agents, diagnostics=False)
        strategies, solution = self._timed_solve(
            solve_stage_games, self.operator, joint_q, n_agents
        )
        self.last_solution = solution
        return strategies, solution

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        joint_q = tensordict.get(self._keys.joint_action_value)
        with torch.no_grad():
            # joint_q is [*B, N, A_1..A_N] with [*B] the batch of the tensordict
            strategies, _ = self.solve(joint_q, joint_q.ndim - tensordict.batch_dims - 1)
            value = expected_payoffs(joint_q, strategies)
        tensordict.set(self._keys.value, value.unsqueeze(-1))
        return tensordict


class NashQLoss(NashTargetLoss):
    r"""Nash-Q learning on joint-action Q values (GT-RL, eq. 7 of the paper).

    Each agent ``k`` has a joint-action Q ``Q^k(s, a^1, a^2)`` (network output
    ``[*B, n_agents, A1, A2]``, e.g. :class:`~marl_manip.modules.JointQNet`). The prediction
    is ``Q^k`` at the joint action taken; the TD(0) target is

    .. math:: r^k + \gamma (1 - \text{terminated})\, \pi^1(s')^\top Q^k_{target}(s')\, \pi^2(s')

    where :math:`(\pi^1, \pi^2)` is the equilibrium that
    :class:`~marl_manip.nash.NashValueOperator` selects in the stage game of
    :math:`Q_{target}(s')` (or, with ``double_nash=True``, of the online :math:`Q(s')`, the values
    still from the target network, as double DQN does). The equilibrium is computed without
    gradients; gradients reach only the predicted Q.

    The estimator's value network is ``TensorDictSequential(value_network, NashStateValue)``:
    TD(0) (default), TD(1) and TD(λ) work through :meth:`make_value_estimator`; n-step returns
    come from TorchRL's :class:`~torchrl.data.postprocs.MultiStep` (``"steps_to_next_obs"``, see
    :class:`~marl_manip.losses.IndependentQLoss`).

    For ``N >= 3`` agents the stage game is solved by :func:`~marl_manip.nash.solve_normal_form`.
    Cost: the joint-Q head has ``|A|^N`` outputs per agent and each solve scales with it (a
    fictitious-play fallback for mixed equilibria); heads with more than ``max_joint_actions``
    joint actions (default :data:`~marl_manip.modules.joint_q.MAX_JOINT_ACTIONS` = 4096) are
    refused with a ValueError.

    Args:
        value_network (TensorDictModule): reads observations, writes
            ``tensor_keys.joint_action_value`` ``[*B, n_agents, A1, A2]``.

    Keyword Args:
        operator (NashValueOperator, optional): stage-game solver (its method, selection rule
            and tolerances apply). Defaults to ``NashValueOperator()``.
        loss_function (str): ``"l2"`` (default), ``"l1"`` or ``"smooth_l1"``.
        delay_value (bool): keep target parameters (``target_value_network_params``). Defaults
            to ``True``.
        double_nash (bool): equilibrium from the online network, values from the target.
            Requires ``delay_value=True``. Defaults to ``False``.
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"``, over the batch per agent;
            ``"loss"`` sums the agents' terms.
        use_prioritized_weights (bool or "auto"): defaults to ``"auto"``.
        max_joint_actions (int): largest accepted joint-action count per agent.

    Output: ``"loss"``, ``("agents", "loss")`` and ``("agents", "td_error")`` ``[n_agents]``,
    ``"q_values"``, and the solver's diagnostics on the next states: ``("nash", "pure_frac")``,
    ``("nash", "converged_frac")``, ``("nash", "gap_mean")``, ``("nash", "gap_max")`` and
    ``("nash", "solve_time")`` (seconds spent solving in this call). The priority
    ``tensor_keys.priority`` ``[*B]`` is written into the input.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from marl_manip.losses import NashQLoss
        >>> from marl_manip.modules import JointQNet
        >>> B, n_agents, obs_dim, A = 8, 2, 5, 3
        >>> qnet = TensorDictModule(
        ...     JointQNet(obs_dim, A, n_agents, num_cells=16),
        ...     in_keys=[("agents", "observation")], out_keys=[("agents", "joint_action_value")])
        >>> loss = NashQLoss(qnet)
        >>> loss.make_value_estimator(gamma=0.9)  # doctest: +ELLIPSIS
        NashQLoss(...)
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
        >>> 0.0 <= out["nash", "pure_frac"].item() <= 1.0
        True
    """

    @dataclass
    class _AcceptedKeys(NashTargetLoss._AcceptedKeys):
        """The keys of :class:`NashTargetLoss._AcceptedKeys`, and:

        Attributes:
            joint_action_value (NestedKey): joint Q ``[*B, n_agents, A1, A2]`` written by the
                value network. Defaults to ``("agents", "joint_action_value")``.
        """

        joint_action_value: NestedKey = ("agents", "joint_action_value")

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def __init__(
        self,
        value_network: TensorDictModule,
        *,
        operator: NashValueOperator | None = None,
        loss_function: str = "l2",
        delay_value: bool = True,
        double_nash: bool = False,
        reduction: str = "mean",
        use_prioritized_weights: str | bool = "auto",
        max_joint_actions: int = MAX_JOINT_ACTIONS,
    ) -> None:
        super().__init__(
            value_network,
            functools.partial(NashStateValue, operator),
            double_nash=double_nash,
            loss_function=loss_function,
            reduction=reduction,
            delay_value=delay_value,
            use_prioritized_weights=use_prioritized_weights,
        )
        self.max_joint_actions = max_joint_actions

    # -------------------------------------------------------------- forward
    def _joint_q(self, tensordict: TensorDictBase, *, target: bool = False) -> torch.Tensor:
        return self._network_output(tensordict, self.tensor_keys.joint_action_value, target=target)

    def _expected_output(self, key) -> str:
        return "joint-action Q values [*B, n_agents, A_1, ..., A_N] (one table per agent)"

    def _check_joint_q(self, q: torch.Tensor, group_shape: torch.Size) -> None:
        n_lead = len(group_shape)  # [*B, n_agents]
        n_agents = group_shape[-1]
        key = self.tensor_keys.joint_action_value
        if q.ndim != n_lead + n_agents or tuple(q.shape[:n_lead]) != tuple(group_shape):
            raise ValueError(
                f"The joint Q {key!r} has shape {tuple(q.shape)}; expected "
                f"[*B, n_agents, A_1, ..., A_N] = [{', '.join(map(str, group_shape))}, "
                f"{', '.join(f'A_{i + 1}' for i in range(n_agents))}] (one action dim per agent)."
            )
        joint_action_count(q.shape[n_lead:], self.max_joint_actions)

    def _predicted_q(self, td, action, group_shape) -> torch.Tensor:
        net = self._joint_payoff_network(group_shape)
        if net is not None:
            # The network computes Q at the taken joint action itself (JointQNet: one
            # output per agent instead of its whole table), with the values and gradients of
            # the path below.
            action = self._taken_action(action, group_shape, net.n_actions)
            observation = td.get(self._q_network(target=False).in_keys[0])
            return net.joint_payoff(observation, action).unsqueeze(-1)  # [*B, N, 1]
        q = self._joint_q(td)  # [*B, N, A_1..A_N]
        self._check_joint_q(q, group_shape)
        n_actions = q.shape[len(group_shape) :]
        action = self._taken_action(action, group_shape, n_actions)
        # flat joint-action index sum_i a_i * prod_{j>i} A_j, the same for every agent k
        strides = torch.tensor(
            [math.prod(n_actions[i + 1 :]) for i in range(len(n_actions))], device=action.device
        )
        joint_index = (action * strides).sum(-1)  # [*B]
        flat_q = q.flatten(len(group_shape))  # [*B, N, prod A]
        index = joint_index[..., None, None].expand(*group_shape, 1)
        return flat_q.gather(-1, index)  # [*B, N, 1]

    def _double_next_value(self, next_td, group_shape) -> torch.Tensor:
        online_q = self._joint_q(next_td)
        strategies, _ = self.nash_stage.solve(online_q, group_shape[-1])
        target_q = self._joint_q(next_td, target=True)
        return expected_payoffs(target_q, strategies).unsqueeze(-1)


__all__ = ["NashQLoss", "NashStateValue"]
