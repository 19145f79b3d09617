"""NashQLoss learns the Nash values of small general-sum stochastic games.

Choice of games (see ``matrix_game_env.py``):

- default run: :func:`two_state_game`, a general-sum stochastic game with random transitions
  whose stationary equilibrium is unique (defection dominant in state 0, a unique mixed
  equilibrium in state 1), so its Nash values are known by hand; exact Nash value iteration
  with :func:`~marl_manip.nash.solve_bimatrix` cross-checks them.
- slow: Hu & Wellman's grid game 1 (3x3 grid, 72 joint positions, 4 actions each, γ = 0.99),
  whose initial-state Nash values are ``100 γ³`` for both agents (both reach their goals in four
  moves without colliding, the best either can get). Its other states have several stationary
  equilibria with different values, so only the start state is compared.

The learners see i.i.d. (state, joint action) samples: the env starts every episode in a uniformly
drawn non-terminal state and both agents act uniformly at random; the Q is a table
(:class:`TabularJointQ`), trained with SGD whose step decays linearly to 0.
"""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule

from marl_manip.losses import NashQLoss

from .matrix_game_env import (
    N_AGENTS,
    TabularJointQ,
    grid_game,
    nash_value_iteration,
    two_state_game,
    two_state_nash_values,
    uniform_random_policy,
)

VALUE_TOL = 0.05  # absolute; the two-state game's values are about 1.3
STRATEGY_TOL = 0.05
GRID_VALUE_TOL = 0.5  # absolute, on values of 97
# SGD step per (state, joint action) cell: with a mean loss each cell sees 1 / n_cells of the
# batch, so the step is this share of n_cells.
LR_PER_CELL = 0.25


def _learn(env, gamma: float, n_updates: int, seed: int = 0):
    torch.manual_seed(seed)
    table = TabularJointQ(env.n_states, env.n_actions)
    qnet = TensorDictModule(table, in_keys=["state"], out_keys=[("agents", "joint_action_value")])
    loss = NashQLoss(qnet, delay_value=False)
    loss.make_value_estimator(gamma=gamma)
    n_cells = int((~env.terminal).sum()) * env.n_actions**2
    optim = torch.optim.SGD(loss.parameters(), lr=LR_PER_CELL * n_cells)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lambda i: 1.0 - i / n_updates)
    policy = uniform_random_policy(env, torch.Generator().manual_seed(seed))
    for _ in range(n_updates):
        out = loss(env.rollout(1, policy).reshape(-1))
        optim.zero_grad()
        out["loss"].backward()
        optim.step()
        sched.step()
    strategies, solution = loss.nash_stage.solve(table.table.detach(), N_AGENTS)
    return strategies, solution


def test_hand_values_of_the_two_state_game_match_nash_value_iteration():
    gamma = 0.9
    _, values = nash_value_iteration(two_state_game(), gamma, n_iter=200)
    expected = two_state_nash_values(gamma)
    assert torch.allclose(values[:2], expected, atol=1e-9), (
        f"value iteration {values[:2].tolist()} != hand values {expected.tolist()}"
    )


def test_nash_q_learns_the_two_state_game():
    gamma = 0.9
    env = two_state_game(initial_state=None, num_envs=256, seed=0)
    strategies, solution = _learn(env, gamma, n_updates=400)
    expected = two_state_nash_values(gamma).float()
    assert torch.allclose(solution.values[:2], expected, atol=VALUE_TOL), (
        f"learned Nash values {solution.values[:2].tolist()} != {expected.tolist()}"
    )
    pi1, pi2 = strategies
    assert torch.allclose(pi1[0], torch.tensor([0.0, 1.0])), "state 0: agent 1 must defect"
    assert torch.allclose(pi2[0], torch.tensor([0.0, 1.0])), "state 0: agent 2 must defect"
    # pennies' mixed equilibrium: row plays 0 w.p. 3/4, column w.p. 1/3
    assert abs(pi1[1, 0] - 0.75) < STRATEGY_TOL, f"state 1: agent 1 plays {pi1[1].tolist()}"
    assert abs(pi2[1, 0] - 1.0 / 3.0) < STRATEGY_TOL, f"state 1: agent 2 plays {pi2[1].tolist()}"


@pytest.mark.slow
def test_nash_q_learns_grid_game_1_start_values():
    gamma = 0.99
    env, start = grid_game(3, 3, initial_state=None, num_envs=4096, seed=0)
    _, reference = nash_value_iteration(env, gamma, n_iter=100)
    expected = torch.full((N_AGENTS,), 100.0 * gamma**3)
    assert torch.allclose(reference[start].float(), expected, atol=1e-3), (
        f"value iteration gives {reference[start].tolist()} at the start, not 100 gamma^3"
    )
    _, solution = _learn(env, gamma, n_updates=300)
    assert torch.allclose(solution.values[start], expected, atol=GRID_VALUE_TOL), (
        f"learned start values {solution.values[start].tolist()} != {expected.tolist()}"
    )
