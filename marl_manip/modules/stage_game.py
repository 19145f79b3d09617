"""Stage games of a joint Q: equilibrium strategies and each agent's expected payoff."""

from __future__ import annotations

import torch

from marl_manip.nash import BimatrixSolution, NashValueOperator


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
    with torch.no_grad():
        solution = operator.solve(joint_q)
    if isinstance(solution, BimatrixSolution):
        return [solution.pi1, solution.pi2], solution
    n_actions = joint_q.shape[-n_agents:]
    strategies = [solution.strategies[..., i, : n_actions[i]] for i in range(n_agents)]
    return strategies, solution
