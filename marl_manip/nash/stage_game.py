"""The stage game of a joint Q, solved: equilibrium strategies and each agent's expected payoff.

- :func:`solve_stage_games`: the equilibrium strategies of ``joint_q [*B, N, A_1, ..., A_N]``
  (bimatrix solvers for ``N = 2``, :func:`~marl_manip.nash.solve_normal_form` for ``N >= 3``);
- :func:`expected_payoffs`: each agent's payoff ``[*B, N]`` under independent mixed strategies;
- :class:`NashValueOperator`: the TensorDict module around them (GT-RL, eq. 7 of the paper).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from marl_manip.keyed_module import KeyedModule

from ._validation import check_positive_int, check_tensor
from .bimatrix import solve_bimatrix
from .normal_form import solve_normal_form
from .result import BimatrixSolution, NormalFormSolution
from .tolerances import NASH_TOL


class NashValueOperator(KeyedModule):
    """Solve the stage game of joint Q-values for every sample, without gradients (GT-RL, eq. 7).

    Reads ``joint_action_value [*B, n_agents, A, ..., A]`` (``n_agents`` action dims; entry
    ``[..., k, a1, ..., aN]`` is agent ``k``'s Q-value of the joint action) and writes

    - ``nash_strategy [*B, n_agents, A]``: each agent's equilibrium strategy,
    - ``nash_value [*B, n_agents, 1]``: each agent's value ``π¹ᵀ Q^k π²`` (the bootstrap term of
      eq. 7),
    - with ``diagnostics=True``: ``gap [*B]`` (Nash gap), ``converged bool[*B]`` and
      ``pure bool[*B]``.

    Two agents go to :func:`~marl_manip.nash.solve_bimatrix`, three or more to
    :func:`~marl_manip.nash.solve_normal_form`. The strategy output needs equal action counts;
    for rectangular games call :func:`~marl_manip.nash.solve_bimatrix` directly. The input is
    detached and the call runs under ``torch.no_grad()``: gradients never flow through it.

    Args:
        n_agents: number of agents ``N`` (default 2).
        method: ``solve_bimatrix`` method (two agents).
        selection: equilibrium selection rule (``"welfare"`` by default).
        tol: relative Nash-gap tolerance, ``NASH_TOL = 1e-6``.
        diagnostics: also write the ``gap``, ``converged`` and ``pure`` keys.
        **solver_kwargs: passed on to the solver (e.g. ``labels="all"``, ``max_pivots``).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from marl_manip.nash import NashValueOperator
        >>> q = torch.zeros(4, 2, 3, 3)  # [B=4, n_agents=2, A1=3, A2=3], a team game
        >>> q[:, :, 2, 1] = 1.0
        >>> td = TensorDict({("agents", "joint_action_value"): q}, batch_size=[4])
        >>> td = NashValueOperator()(td)
        >>> td["agents", "nash_strategy"][0]
        tensor([[0., 0., 1.],
                [0., 1., 0.]])
        >>> td["agents", "nash_value"].shape, td["nash", "converged"].all()
        (torch.Size([4, 2, 1]), tensor(True))
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read and written by :class:`NashValueOperator`.

        Attributes:
            joint_action_value: input joint Q-values ``[*B, n_agents, A, ..., A]``.
                Defaults to ``("agents", "joint_action_value")``.
            nash_strategy: output strategies ``[*B, n_agents, A]``.
                Defaults to ``("agents", "nash_strategy")``.
            nash_value: output per-agent values ``[*B, n_agents, 1]``.
                Defaults to ``("agents", "nash_value")``.
            gap: output Nash gap ``[*B]``. Defaults to ``("nash", "gap")``.
            converged: output verified flag ``bool[*B]``. Defaults to ``("nash", "converged")``.
            pure: output pure-equilibrium flag ``bool[*B]``. Defaults to ``("nash", "pure")``.
        """

        joint_action_value: NestedKey = ("agents", "joint_action_value")
        nash_strategy: NestedKey = ("agents", "nash_strategy")
        nash_value: NestedKey = ("agents", "nash_value")
        gap: NestedKey = ("nash", "gap")
        converged: NestedKey = ("nash", "converged")
        pure: NestedKey = ("nash", "pure")

    default_keys = _AcceptedKeys

    def __init__(
        self,
        *,
        n_agents: int = 2,
        method: str = "auto",
        selection: str = "welfare",
        tol: float = NASH_TOL,
        diagnostics: bool = True,
        **solver_kwargs,
    ) -> None:
        super().__init__()
        self.n_agents = check_positive_int(n_agents, "n_agents")
        if self.n_agents < 2:
            raise ValueError(f"n_agents must be >= 2, got {n_agents}")
        self.method = method
        self.selection = selection
        self.tol = tol
        self.diagnostics = bool(diagnostics)
        self.solver_kwargs = dict(solver_kwargs)
        self._reset_keys()

    def _sync_keys(self) -> None:
        k = self._tensor_keys
        self.in_keys = [k.joint_action_value]
        out = [k.nash_strategy, k.nash_value]
        if self.diagnostics:
            out += [k.gap, k.converged, k.pure]
        self.out_keys = out

    @torch.no_grad()
    def solve(self, joint_q: torch.Tensor) -> BimatrixSolution | NormalFormSolution:
        """Solve the games of a plain tensor ``[*B, n_agents, A1, ..., AN]``.

        Returns a :class:`BimatrixSolution` for two agents, else a :class:`NormalFormSolution`.
        """
        joint_q = check_tensor(joint_q, "joint_q").detach()
        n = self.n_agents
        if joint_q.dim() < n + 1 or joint_q.shape[-(n + 1)] != n:
            raise ValueError(
                f"joint_q must have shape [*B, n_agents={n}, A1, ..., A{n}]; "
                f"got {tuple(joint_q.shape)}"
            )
        if n == 2:
            return solve_bimatrix(
                joint_q[..., 0, :, :],
                joint_q[..., 1, :, :],
                method=self.method,
                selection=self.selection,
                tol=self.tol,
                **self.solver_kwargs,
            )
        return solve_normal_form(
            joint_q, n_players=n, selection=self.selection, tol=self.tol, **self.solver_kwargs
        )

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self._tensor_keys
        joint_q = tensordict.get(k.joint_action_value)
        actions = joint_q.shape[joint_q.dim() - self.n_agents :]
        if len(set(actions)) != 1:
            raise ValueError(
                f"nash_strategy [*B, n_agents, A] needs equal action counts, got {tuple(actions)}; "
                "call solve_bimatrix directly for rectangular games"
            )
        strategies, sol = solve_stage_games(self, joint_q, self.n_agents)
        tensordict.set(k.nash_strategy, torch.stack(strategies, -2))
        tensordict.set(k.nash_value, sol.values.unsqueeze(-1))
        if self.diagnostics:
            tensordict.set(k.gap, sol.nash_gap)
            tensordict.set(k.converged, sol.converged)
            tensordict.set(k.pure, sol.pure)
        return tensordict


def expected_payoffs(joint_q: torch.Tensor, strategies: list[torch.Tensor]) -> torch.Tensor:
    """Each agent's expected payoff under independent mixed strategies.

    Args:
        joint_q: ``[*B, N, A_1, ..., A_N]``.
        strategies: ``N`` tensors ``[*B, A_i]``.

    Returns:
        ``[*B, N]``: ``sum_{a} Q^k(a_1..a_N) prod_i pi_i(a_i)``; for ``N = 2``,
        ``pi1ᵀ Q^k pi2``.
    """
    value = joint_q
    for pi in reversed(strategies):  # contract the last joint-action dim each time
        shape = (*pi.shape[:-1], *([1] * (value.ndim - pi.ndim)), pi.shape[-1])
        value = (value * pi.reshape(shape)).sum(-1)
    return value


def solve_stage_games(operator: NashValueOperator, joint_q: torch.Tensor, n_agents: int):
    """Equilibrium strategies of ``joint_q [*B, N, A_1..A_N]`` and the solver's result.

    Calls ``operator.solve`` (bimatrix solvers for ``N = 2``,
    :func:`marl_manip.nash.solve_normal_form` for ``N >= 3``, whose cost grows with the
    ``|A|^N`` joint actions). Returns ``(strategies, solution)`` with ``strategies`` a list of
    ``N`` tensors ``[*B, A_i]`` and ``solution`` the solver's frozen result (``nash_gap``,
    ``converged``, ``pure``).

    Raises:
        ValueError: if ``operator.n_agents`` differs from ``n_agents``.
    """
    if operator.n_agents != n_agents:
        raise ValueError(
            f"The NashValueOperator solves {operator.n_agents}-player games but the joint Q "
            f"has n_agents={n_agents}; build it with NashValueOperator(n_agents={n_agents})."
        )
    solution = operator.solve(joint_q)
    if isinstance(solution, BimatrixSolution):
        return [solution.pi1, solution.pi2], solution
    n_actions = joint_q.shape[-n_agents:]
    strategies = [solution.strategies[..., i, : n_actions[i]] for i in range(n_agents)]
    return strategies, solution
