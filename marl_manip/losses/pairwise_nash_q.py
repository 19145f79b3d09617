"""Nash-Q loss on a pairwise (polymatrix) Q: GT-RL's eq. (7) for many agents."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey

from marl_manip.losses.nash_target import NashStage, NashTargetLoss
from marl_manip.nash import PolymatrixSolution, solve_polymatrix
from marl_manip.nash.polymatrix_game import polymatrix_joint_payoff, polymatrix_payoff_vectors

__all__ = ["PairwiseNashQLoss", "PolymatrixStateValue"]

Solver = Callable[[torch.Tensor, torch.Tensor], PolymatrixSolution]


class PolymatrixStateValue(NashStage):
    """Writes the polymatrix stage-game Nash value ``V^k(s)`` of a pairwise Q, without gradients.

    Reads ``tensor_keys.utility [*B, N, A]`` and ``tensor_keys.pairwise [*B, N, N, A, A]`` and
    writes ``tensor_keys.value [*B, N, 1]``: each agent's expected payoff under the equilibrium
    ``solver`` returns (its ``values``, verified by
    :func:`~marl_manip.nash.polymatrix_game.polymatrix_gap`). The last solution and the seconds
    spent solving are kept on the module (``last_solution``, ``solve_time``) for diagnostics.
    """

    def __init__(self, solver: Solver, tensor_keys) -> None:
        super().__init__(tensor_keys)
        self.solver = solver

    @property
    def in_keys(self):
        return [self._keys.utility, self._keys.pairwise]

    @torch.no_grad()
    def solve(self, utility: torch.Tensor, pairwise: torch.Tensor) -> PolymatrixSolution:
        """Timed ``solver`` call; keeps the solution for diagnostics."""
        solution = self._timed_solve(self.solver, utility.detach(), pairwise.detach())
        self.last_solution = solution
        return solution

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        utility = tensordict.get(self._keys.utility)
        solution = self.solve(utility, tensordict.get(self._keys.pairwise))
        tensordict.set(self._keys.value, solution.values.to(utility.dtype).unsqueeze(-1))
        return tensordict


class PairwiseNashQLoss(NashTargetLoss):
    r"""Nash-Q learning on a pairwise Q (GT-RL, eq. 7 of the paper, with a polymatrix stage game).

    Agent ``k``'s joint-action value is
    :math:`Q^k(s, a) = u^k(s, a_k) + \sum_{j \ne k} f^{kj}(s, a_k, a_j)` (network outputs
    ``utility [*B, n_agents, A]`` and ``pairwise [*B, n_agents, n_agents, A, A]``, e.g.
    :class:`~marl_manip.modules.PairwiseQNet`). The prediction is :math:`Q^k(s, a)` at the joint
    action taken; the TD(0) target is

    .. math:: r^k + \gamma (1 - \text{terminated}) \sum_{a} Q^k_{target}(s', a) \prod_i \pi^i(a_i)

    with :math:`\pi` the equilibrium of the polymatrix stage game of :math:`Q_{target}(s')` that
    ``solver`` selects (or, with ``double_nash=True``, of the online :math:`Q(s')`, the values from
    the target network). The expectation is exact and costs ``O(N^2 A^2)`` per agent. The
    equilibrium is computed without gradients. TD(0), TD(1) and TD(λ) work through
    :meth:`make_value_estimator`, n-step returns through TorchRL's ``MultiStep``, as in
    :class:`~marl_manip.losses.NashQLoss`.

    Args:
        value_network (TensorDictModule): reads observations, writes ``tensor_keys.utility`` and
            ``tensor_keys.pairwise``.

    Keyword Args:
        solver: ``(utility, pairwise) -> PolymatrixSolution``; defaults to
            :func:`~marl_manip.nash.solve_polymatrix` (``functools.partial`` for its options).
        loss_function (str): ``"l2"`` (default), ``"l1"`` or ``"smooth_l1"``.
        delay_value (bool): keep target parameters. Defaults to ``True``.
        double_nash (bool): equilibrium from the online network, values from the target.
            Requires ``delay_value=True``. Defaults to ``False``.
        reduction (str): ``"mean"`` (default), ``"sum"`` or ``"none"``, over the batch per agent.
        use_prioritized_weights (bool or "auto"): defaults to ``"auto"``.

    Output: ``"loss"``, ``("agents", "loss")`` and ``("agents", "td_error")`` ``[n_agents]``,
    ``"q_values"``, and the solver's diagnostics on the next states under ``"nash"``
    (``pure_frac``, ``converged_frac``, ``gap_mean``, ``gap_max``, ``solve_time``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from marl_manip.losses import PairwiseNashQLoss
        >>> from marl_manip.modules import PairwiseQNet
        >>> B, n_agents, obs_dim, A = 8, 4, 5, 3
        >>> qnet = TensorDictModule(
        ...     PairwiseQNet(obs_dim, A, n_agents, num_cells=16),
        ...     in_keys=[("agents", "observation")],
        ...     out_keys=[("agents", "utility"), ("agents", "pairwise")])
        >>> loss = PairwiseNashQLoss(qnet)
        >>> loss.make_value_estimator(gamma=0.9)  # doctest: +ELLIPSIS
        PairwiseNashQLoss(...)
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
        (torch.Size([]), torch.Size([4]), torch.Size([8]))
        >>> out["nash", "converged_frac"].item() <= 1.0
        True
    """

    @dataclass
    class _AcceptedKeys(NashTargetLoss._AcceptedKeys):
        """The keys of :class:`NashTargetLoss._AcceptedKeys`, and:

        Attributes:
            utility (NestedKey): utilities ``[*B, n_agents, A]`` written by the value network.
                Defaults to ``("agents", "utility")``.
            pairwise (NestedKey): pair tables ``[*B, n_agents, n_agents, A, A]`` written by the
                value network. Defaults to ``("agents", "pairwise")``.
        """

        utility: NestedKey = ("agents", "utility")
        pairwise: NestedKey = ("agents", "pairwise")

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def __init__(
        self,
        value_network: TensorDictModule,
        *,
        solver: Solver = solve_polymatrix,
        loss_function: str = "l2",
        delay_value: bool = True,
        double_nash: bool = False,
        reduction: str = "mean",
        use_prioritized_weights: str | bool = "auto",
    ) -> None:
        super().__init__(
            value_network,
            functools.partial(PolymatrixStateValue, solver),
            double_nash=double_nash,
            loss_function=loss_function,
            reduction=reduction,
            delay_value=delay_value,
            use_prioritized_weights=use_prioritized_weights,
        )

    # -------------------------------------------------------------- forward
    def _payoffs(
        self, tensordict: TensorDictBase, *, target: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(utility [*B, N, A], pairwise [*B, N, N, A, A])`` of the online or target network."""
        utility = self._network_output(tensordict, self.tensor_keys.utility, target=target)
        network = self._q_network(target=target)
        return utility, self._written_output(network, tensordict, self.tensor_keys.pairwise)

    def _expected_output(self, key) -> str:
        if key == self.tensor_keys.pairwise:
            return "pairwise payoff tables [*B, n_agents, n_agents, A, A]"
        return "per-agent utilities [*B, n_agents, A]"

    def _check_payoffs(self, utility, pairwise, group_shape) -> None:
        n = group_shape[-1]
        a = utility.shape[-1]
        self._check_shape(
            f"utility {self.tensor_keys.utility!r}",
            utility,
            (*group_shape, a),
            "[*B, n_agents, A], matching the reward's [*B, n_agents, 1]",
        )
        self._check_shape(
            f"pairwise {self.tensor_keys.pairwise!r}",
            pairwise,
            (*group_shape, n, a, a),
            "[*B, n_agents, n_agents, A, A]",
        )

    def _predicted_q(self, td, action, group_shape) -> torch.Tensor:
        net = self._joint_payoff_network(group_shape)
        if net is not None:
            # The network computes Q at the taken joint action itself (PairwiseQNet: only the
            # selected outputs), with the values and gradients of the path below.
            action = self._taken_action(action, group_shape, (net.n_actions,) * net.n_agents)
            observation = td.get(self._q_network(target=False).in_keys[0])
            return net.joint_payoff(observation, action).unsqueeze(-1)  # [*B, N, 1]
        utility, pairwise = self._payoffs(td)
        self._check_payoffs(utility, pairwise, group_shape)
        action = self._taken_action(action, group_shape, (utility.shape[-1],) * group_shape[-1])
        return polymatrix_joint_payoff(utility, pairwise, action).unsqueeze(-1)  # [*B, N, 1]

    def _double_next_value(self, next_td, group_shape) -> torch.Tensor:
        online_u, online_p = self._payoffs(next_td)
        strategies = self.nash_stage.solve(online_u, online_p).strategies.to(online_u.dtype)
        target_u, target_p = self._payoffs(next_td, target=True)
        vectors = polymatrix_payoff_vectors(target_u, target_p, strategies)
        return (vectors * strategies).sum(-1, keepdim=True)
