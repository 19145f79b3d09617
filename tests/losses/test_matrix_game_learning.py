"""Both losses learn the known values of repeated matrix games played in a real TorchRL env.

Setup: the stage game is played ``HORIZON = 3`` times (states t = 0, 1, 2, then terminal),
``GAMMA = 0.9``; behaviour is uniformly random for both agents (full exploration, off-policy
learning); the Q networks are :class:`~marl_manip.modules.JointQNet` /
:class:`~torchrl.modules.MultiAgentMLP` with ``depth=0`` and independent parameters per agent
(linear in the one-hot step, i.e. tabular), trained with SGD.

Known outcomes:

- NashQLoss: with welfare selection, the Nash value at t = 0 is ``v* (1 + γ + γ²)`` with ``v*``
  the welfare-best pure equilibrium of the stage game: 10 (coordination), 11 (climbing; the
  other pure equilibrium pays 7), 1 (prisoner's dilemma, defect/defect).
- IndependentQLoss: against a uniformly random partner, agent k's fixed point is
  ``Q^k(t, a) = mean_b r^k(a, b) + γ max_a' Q^k(t + 1, a')``. Its greedy joint action is the
  pure equilibrium (0, 0) in the coordination game, the miscoordinated (2, 2) (payoff 5, not
  11) in the climbing game, and defect/defect in the prisoner's dilemma.
"""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.modules import MultiAgentMLP

from marl_manip.losses import IndependentQLoss, NashQLoss
from marl_manip.modules import JointQNet

from .matrix_game_env import (
    CLIMBING,
    COORDINATION,
    N_AGENTS,
    PRISONERS_DILEMMA,
    repeated_matrix_game,
    uniform_random_policy,
)

HORIZON, GAMMA = 3, 0.9
NUM_ENVS, N_UPDATES = 32, 300
# IQL's target is random given the agent's own action (the partner's action is not in its Q),
# so its estimate needs many more samples per update than the joint-action Q.
NUM_ENVS_IQL, N_UPDATES_IQL = 1024, 300
# IQL's estimate keeps sampling noise of the order of the payoff spread: its tolerance is this
# share of (payoff range) x (1 + γ + γ²): 0.14 for the coordination game, 0.56 for climbing.
IQL_VALUE_RTOL = 0.005
# SGD step on a linear head: each output sees the share 1/(its action count) of the batch, so
# the step is LR_PER_ACTION times the number of actions the head enumerates (A^2 joint, A own).
LR_PER_ACTION = 0.5
VALUE_TOL = 0.05  # absolute, on values up to 29.8

GAMES = {
    "coordination": (COORDINATION, 10.0, (0, 0)),
    "climbing": (CLIMBING, 11.0, (2, 2)),
    "prisoners_dilemma": (PRISONERS_DILEMMA, 1.0, (1, 1)),
}
OBS_KEY, ACTION_VALUE_KEY, JOINT_KEY = (
    ("agents", "observation"),
    ("agents", "action_value"),
    ("agents", "joint_action_value"),
)


def _train(loss, env, lr: float, n_updates: int, seed: int = 0) -> None:
    """Off-policy SGD updates (step decayed linearly to 0) on fresh uniformly random rollouts."""
    torch.manual_seed(seed)
    policy = uniform_random_policy(env, torch.Generator().manual_seed(seed))
    optim = torch.optim.SGD(loss.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lambda i: 1.0 - i / n_updates)
    for _ in range(n_updates):
        data = env.rollout(HORIZON, policy, break_when_any_done=False).reshape(-1)
        out = loss(data)
        optim.zero_grad()
        out["loss"].backward()
        optim.step()
        sched.step()


def _discounted_sum(value: float, steps: int) -> float:
    return value * sum(GAMMA**i for i in range(steps))


@pytest.mark.parametrize("game", list(GAMES))
def test_nash_q_learns_the_welfare_equilibrium_value(game):
    bimatrix, stage_value, _ = GAMES[game]
    env = repeated_matrix_game(bimatrix, HORIZON, num_envs=NUM_ENVS, seed=0)
    torch.manual_seed(0)
    net = JointQNet(env.obs_dim, env.n_actions, N_AGENTS, share_params=False, depth=0)
    qnet = TensorDictModule(net, in_keys=[OBS_KEY], out_keys=[JOINT_KEY])
    loss = NashQLoss(qnet, delay_value=False)
    loss.make_value_estimator(gamma=GAMMA)
    _train(loss, env, lr=LR_PER_ACTION * env.n_actions**2, n_updates=N_UPDATES)

    start = qnet(env.reset())
    strategies, solution = loss.nash_stage.solve(start[JOINT_KEY][:1], N_AGENTS)
    expected = _discounted_sum(stage_value, HORIZON)
    assert torch.allclose(solution.values, torch.full((1, 2), expected), atol=VALUE_TOL), (
        f"{game}: learned Nash values {solution.values.tolist()} != {expected:.3f}"
    )


def _iql_fixed_point(bimatrix: torch.Tensor) -> torch.Tensor:
    """``Q^k(t=0, a)`` ``[2, A]`` of independent Q-learning against a uniform partner."""
    mean_payoff = torch.stack([bimatrix[0].mean(1), bimatrix[1].mean(0)])  # [2, A]
    best = mean_payoff.max(-1, keepdim=True).values
    return mean_payoff + GAMMA * _discounted_sum(1.0, HORIZON - 1) * best


@pytest.mark.parametrize("game", list(GAMES))
def test_independent_q_learns_its_known_outcome(game):
    bimatrix, _, greedy_joint_action = GAMES[game]
    env = repeated_matrix_game(bimatrix, HORIZON, num_envs=NUM_ENVS_IQL, seed=0)
    torch.manual_seed(0)
    net = MultiAgentMLP(
        env.obs_dim, env.n_actions, N_AGENTS, centralized=False, share_params=False, depth=0
    )
    qnet = TensorDictModule(net, in_keys=[OBS_KEY], out_keys=[ACTION_VALUE_KEY])
    loss = IndependentQLoss(qnet, delay_value=False)
    loss.make_value_estimator(gamma=GAMMA)
    _train(loss, env, lr=LR_PER_ACTION * env.n_actions, n_updates=N_UPDATES_IQL)

    q = qnet(env.reset())[ACTION_VALUE_KEY][0]  # [2, A] at t = 0
    expected = _iql_fixed_point(bimatrix)
    tol = IQL_VALUE_RTOL * float(bimatrix.max() - bimatrix.min()) * _discounted_sum(1.0, HORIZON)
    assert torch.allclose(q, expected, atol=tol), (
        f"{game}: learned IQL values {q.tolist()} != fixed point {expected.tolist()}"
    )
    assert tuple(q.argmax(-1).tolist()) == greedy_joint_action, (
        f"{game}: IQL's greedy joint action {q.argmax(-1).tolist()} != {greedy_joint_action}"
    )
