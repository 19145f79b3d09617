"""NashQLoss: eq. (7) targets by hand, no gradient through the operator, keys and bad input."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data.postprocs import MultiStep
from torchrl.objectives import ValueEstimators

from marl_manip.losses import NashQLoss
from marl_manip.modules import JointQNet
from marl_manip.nash import NashValueOperator

from .matrix_game_env import (
    CLIMBING,
    COORDINATION,
    PENNIES,
    PENNIES_VALUES,
    TabularJointQ,
    repeated_matrix_game,
    uniform_random_policy,
)

B, N_AGENTS, A = 6, 2, 2
GAMMA = 0.9
ATOL = 1e-5
# State 0 plays the coordination game, state 1 the pennies game (unique mixed equilibrium),
# state 2 the climbing game's top-left 2x2 block.
GAMES = torch.stack([COORDINATION, PENNIES, CLIMBING[:, :2, :2]])
GAME_VALUES = torch.tensor([[10.0, 10.0], list(PENNIES_VALUES), [11.0, 11.0]])
N_STATES = GAMES.shape[0]


def _batch(seed: int = 0, *, terminated=None, n_agents: int = N_AGENTS) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    s = torch.randint(N_STATES, (B,), generator=g)
    s_next = torch.randint(N_STATES, (B,), generator=g)
    if terminated is None:
        terminated = torch.rand(B, 1, generator=g) < 0.3
    one_hot = torch.nn.functional.one_hot
    return TensorDict(
        {
            "state": one_hot(s, N_STATES).float(),
            "agents": TensorDict(
                {"action": torch.randint(A, (B, n_agents), generator=g)}, [B, n_agents]
            ),
            "next": {
                "state": one_hot(s_next, N_STATES).float(),
                "agents": TensorDict(
                    {"reward": torch.randn(B, n_agents, 1, generator=g)}, [B, n_agents]
                ),
                "done": terminated.clone(),
                "terminated": terminated.clone(),
            },
        },
        [B],
    )


def _loss(**kwargs) -> NashQLoss:
    table = TabularJointQ(N_STATES, A, N_AGENTS)
    with torch.no_grad():
        table.table.copy_(GAMES)
    net = TensorDictModule(table, in_keys=["state"], out_keys=[("agents", "joint_action_value")])
    loss = NashQLoss(net, **kwargs)
    loss.make_value_estimator(gamma=GAMMA)
    return loss


def _tables(loss: NashQLoss):
    online = loss.value_network_params["module", "0", "module", "table"]
    target = loss.target_value_network_params["module", "0", "module", "table"]
    return online, target


def _pred(data, table):
    q = table[data["state"].argmax(-1)]  # [B, n, A, A]
    a1, a2 = data["agents", "action"].unbind(-1)
    return q[torch.arange(B), :, a1, a2]  # [B, n]


def _target(data, next_values):
    not_term = (~data["next", "terminated"]).float()
    return data["next", "agents", "reward"].squeeze(-1) + GAMMA * not_term * next_values


def test_target_bootstraps_on_the_nash_value_of_the_target_q():
    loss, data = _loss(), _batch()
    with torch.no_grad():
        online, _ = _tables(loss)
        online.add_(0.5)  # online != target; the target still holds GAMES
        online_v = online.clone()
    out = loss(data)
    next_values = GAME_VALUES[data["next", "state"].argmax(-1)]  # [B, n]
    err = _pred(data, online_v) - _target(data, next_values)
    assert torch.allclose(out["agents", "loss"], err.pow(2).mean(0), atol=ATOL), (
        "Nash-Q target differs from r + gamma (1 - terminated) pi1' Q_target pi2"
    )
    assert torch.allclose(data["td_error"], err.pow(2).mean(-1), atol=ATOL), "priority wrong"


def test_diagnostics_report_the_solver():
    loss = _loss()
    data = _batch()
    out = loss(data)
    mixed = data["next", "state"].argmax(-1) == 1  # pennies: the only mixed game
    assert torch.isclose(out["nash", "pure_frac"], 1 - mixed.float().mean()), "pure_frac wrong"
    assert out["nash", "converged_frac"] == 1.0, "the stage games should all be solved"
    assert 0.0 <= out["nash", "gap_mean"] <= out["nash", "gap_max"] < 1e-5, "gap out of range"
    assert out["nash", "solve_time"] > 0.0, "solve time not measured"


def test_double_nash_takes_the_online_equilibrium_and_target_values():
    loss, data = _loss(double_nash=True), _batch(terminated=torch.zeros(B, 1, dtype=torch.bool))
    with torch.no_grad():
        online, target = _tables(loss)
        # online coordination game prefers (1, 1); the target keeps (0, 0) as the best.
        online[0] = torch.tensor([[0.0, 0.0], [0.0, 20.0]])
        online_v, target_v = online.clone(), target.clone()
    out = loss(data)
    s_next = data["next", "state"].argmax(-1)
    next_values = GAME_VALUES[s_next].clone()
    next_values[s_next == 0] = 5.0  # the target's Q at the online equilibrium (1, 1)
    err = _pred(data, online_v) - _target(data, next_values)
    assert torch.allclose(out["agents", "loss"], err.pow(2).mean(0), atol=ATOL), (
        "double Nash must value the online equilibrium with the target Q"
    )
    assert torch.equal(target_v, target), "the target parameters changed"


@pytest.mark.parametrize("delay_value", [True, False])
def test_gradients_reach_only_the_predicted_q(delay_value):
    loss = _loss(delay_value=delay_value)
    data = _batch(terminated=torch.zeros(B, 1, dtype=torch.bool))
    loss(data)["loss"].backward()
    online, target = _tables(loss)
    assert target.grad is None and not target.requires_grad, "gradient reached the target net"
    # d/dQ(s, a) of mean_b (Q(s_b, a_b) - y_b)^2 with y held fixed: the semi-gradient
    expected = torch.zeros_like(online)
    next_values = GAME_VALUES[data["next", "state"].argmax(-1)]
    err = _pred(data, online.detach()) - _target(data, next_values)
    s = data["state"].argmax(-1)
    a1, a2 = data["agents", "action"].unbind(-1)
    for b in range(B):
        expected[s[b], :, a1[b], a2[b]] += 2 * err[b] / B
    assert torch.allclose(online.grad, expected, atol=ATOL), (
        "gradient must flow only through Q(s, a), not through the Nash value of Q(s')"
    )


def test_set_keys_remaps_data_and_network_keys():
    reference = _loss()(_batch())["loss"]
    table = TabularJointQ(N_STATES, A, N_AGENTS)
    with torch.no_grad():
        table.table.copy_(GAMES)
    net = TensorDictModule(table, in_keys=["state"], out_keys=[("team", "jq")])
    loss = NashQLoss(net)
    loss.set_keys(
        joint_action_value=("team", "jq"),
        value=("team", "v"),
        action=("team", "a"),
        reward=("team", "r"),
        done=("team", "done"),
        terminated=("team", "terminated"),
    )
    loss.make_value_estimator(gamma=GAMMA)
    data = _batch()
    data.rename_key_("agents", "team")
    data.rename_key_(("next", "agents"), ("next", "team"))
    data.rename_key_(("team", "action"), ("team", "a"))
    data.rename_key_(("next", "team", "reward"), ("next", "team", "r"))
    assert torch.allclose(loss(data)["loss"], reference), "remapped keys changed the loss"


class _PerAgentQ(torch.nn.Module):
    """A per-agent Q ``[*B, n_agents, A]``: the wrong input for NashQLoss."""

    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(N_STATES, N_AGENTS * A)

    def forward(self, state):
        return self.lin(state).unflatten(-1, (N_AGENTS, A))


def test_per_agent_q_is_rejected_with_a_clear_message():
    net = TensorDictModule(
        _PerAgentQ(), in_keys=["state"], out_keys=[("agents", "joint_action_value")]
    )
    with pytest.raises(ValueError, match="joint Q"):
        NashQLoss(net)(_batch())


def test_joint_heads_above_the_limit_are_refused():
    with pytest.raises(ValueError, match="max_joint_actions"):
        _loss(max_joint_actions=3)(_batch())
    with pytest.raises(ValueError, match="50625 joint actions"):
        JointQNet(obs_dim=4, n_actions=15, n_agents=4)


def test_out_of_range_actions_are_rejected():
    data = _batch()
    data["agents", "action"][0, 0] = A
    with pytest.raises(ValueError, match="outside"):
        _loss()(data)


def test_three_agents_use_the_normal_form_solver():
    n = 3
    team = torch.zeros(A, A, A)
    team[1, 1, 1] = 4.0  # all play 1: 4 for everyone
    team[0, 0, 0] = 1.0
    table = torch.nn.Parameter(team.expand(N_STATES, n, A, A, A).clone())

    class Table3(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.table = table

        def forward(self, state):
            return torch.einsum("...s,skabc->...kabc", state, self.table)

    net = TensorDictModule(Table3(), in_keys=["state"], out_keys=[("agents", "joint_action_value")])
    loss = NashQLoss(net, operator=NashValueOperator(n_agents=n))
    loss.make_value_estimator(gamma=GAMMA)
    data = _batch(n_agents=n, terminated=torch.zeros(B, 1, dtype=torch.bool))
    out = loss(data)
    a = data["agents", "action"]
    pred = team[a[:, 0], a[:, 1], a[:, 2]].unsqueeze(-1).expand(B, n)
    err = pred - _target(data, torch.full((B, n), 4.0))
    assert torch.allclose(out["agents", "loss"], err.pow(2).mean(0), atol=ATOL), (
        "3-agent Nash-Q target must bootstrap on the welfare equilibrium value 4"
    )
    assert out["nash", "pure_frac"] == 1.0, "the 3-player team game has pure equilibria"


def test_operator_for_the_wrong_number_of_agents_is_refused():
    loss = _loss(operator=NashValueOperator(n_agents=3))
    with pytest.raises(ValueError, match="n_agents=2"):
        loss(_batch())


# ---------------------------------------------------------------- TD(1), TD(lambda), n-step targets
def _trajectory() -> TensorDict:
    """``[B, T=3]`` of the three games; env 0 is truncated (done, not terminated) at t=1."""
    data = torch.stack([_batch(seed) for seed in range(3)], dim=1)
    data["next", "done"][0, 1] = True
    data["next", "terminated"][0, 1] = False
    return data


def _lambda_return(data: TensorDict, lmbda: float) -> torch.Tensor:
    """Hand-computed TD(lambda) target ``[B, T, n]`` on the Nash values of the target Q:
    ``G_t = r_t + gamma (1 - term_t) [(1 - lambda) V(s_{t+1}) + lambda G_{t+1}]``, with
    ``G_{t+1} := V(s_{t+1})`` where the episode ended (done) or the trajectory does."""
    r = data["next", "agents", "reward"].squeeze(-1)  # [B, T, n]
    v = GAME_VALUES[data["next", "state"].argmax(-1)]  # [B, T, n]
    not_term = (~data["next", "terminated"]).float()  # [B, T, 1]
    done = data["next", "done"]  # [B, T, 1]
    g = torch.zeros_like(r)
    for t in reversed(range(r.shape[1])):
        if t == r.shape[1] - 1:
            boot = v[:, t]
        else:
            boot = torch.where(done[:, t], v[:, t], (1 - lmbda) * v[:, t] + lmbda * g[:, t + 1])
        g[:, t] = r[:, t] + GAMMA * not_term[:, t] * boot
    return g


def _trajectory_pred(data: TensorDict, table: torch.Tensor) -> torch.Tensor:
    q = table[data["state"].argmax(-1)]  # [B, T, n, A, A]
    a1, a2 = data["agents", "action"].unbind(-1)  # [B, T]
    b, t = torch.meshgrid(torch.arange(q.shape[0]), torch.arange(q.shape[1]), indexing="ij")
    return q[b, t, :, a1, a2]  # [B, T, n]


@pytest.mark.parametrize(
    "estimator, lmbda",
    [(ValueEstimators.TD1, 1.0), (ValueEstimators.TDLambda, 0.5), (ValueEstimators.TDLambda, 1.0)],
    ids=["td1", "td_lambda_0.5", "td_lambda_1"],
)
def test_multi_step_targets_match_hand_computed_returns(estimator, lmbda):
    loss, data = _loss(), _trajectory()
    kwargs = {"lmbda": lmbda} if estimator == ValueEstimators.TDLambda else {}
    loss.make_value_estimator(estimator, gamma=GAMMA, **kwargs)
    with torch.no_grad():
        online, _ = _tables(loss)
        online.add_(0.5)  # online != target; the targets bootstrap on the target's GAMES
        online_v = online.clone()
    out = loss(data)
    err = _trajectory_pred(data, online_v) - _lambda_return(data, lmbda)
    assert torch.allclose(out["agents", "loss"], err.pow(2).mean((0, 1)), atol=ATOL), (
        f"{estimator} (lambda={lmbda}) target differs from the hand-computed return"
    )
    # The check can tell the estimators apart: TD(0)'s target gives another loss.
    first = data[:, 0]
    td0 = _pred(first, online_v) - _target(first, GAME_VALUES[first["next", "state"].argmax(-1)])
    assert not torch.allclose(err[:, 0], td0)


def test_n_step_count_discounts_the_nash_value_by_gamma_to_the_n():
    data = _batch(terminated=torch.zeros(B, 1, dtype=torch.bool))
    data.set("steps_to_next_obs", torch.full((B, 1), 3))  # root, as MultiStep writes it
    loss = _loss()
    with torch.no_grad():
        online, _ = _tables(loss)
        online.add_(0.5)
        online_v = online.clone()
    out = loss(data)
    v_next = GAME_VALUES[data["next", "state"].argmax(-1)]
    y = data["next", "agents", "reward"].squeeze(-1) + GAMMA**3 * v_next
    err = _pred(data, online_v) - y
    assert torch.allclose(out["agents", "loss"], err.pow(2).mean(0), atol=ATOL), (
        "steps_to_next_obs=3 must discount the Nash bootstrap by gamma**3"
    )


def test_torchrl_multistep_data_bootstraps_on_the_nash_value_n_steps_ahead():
    env = repeated_matrix_game(COORDINATION, horizon=4, num_envs=3, seed=0)
    data = env.rollout(4, uniform_random_policy(env, torch.Generator().manual_seed(0)))
    multistep = MultiStep(gamma=GAMMA, n_steps=2)
    multistep.reward_keys = (("agents", "reward"),)
    data = multistep(data).reshape(-1)
    table = TabularJointQ(env.n_states, env.n_actions, N_AGENTS)
    with torch.no_grad():
        table.table.copy_(
            torch.randn(table.table.shape, generator=torch.Generator().manual_seed(1))
        )
    net = TensorDictModule(table, in_keys=["state"], out_keys=[("agents", "joint_action_value")])
    loss = NashQLoss(net)
    loss.make_value_estimator(gamma=GAMMA)
    loss(data)
    q = table.table.detach()
    # The Nash values of the target table at the n-step next states, from the solver itself
    # (the bootstrap is what is checked here; its values are checked against known games above).
    op = NashValueOperator()
    v_next = op.solve(q[data["next", "state"].argmax(-1)]).values  # [B', n]
    steps = data["steps_to_next_obs"].float().reshape(-1, 1)
    not_term = (~data["next", "terminated"]).float().reshape(-1, 1)
    y = data["next", "agents", "reward"].squeeze(-1) + GAMMA**steps * not_term * v_next
    a1, a2 = data["agents", "action"].unbind(-1)
    pred = q[data["state"].argmax(-1)][torch.arange(len(a1)), :, a1, a2]
    assert torch.allclose(data["td_error"], (pred - y).pow(2).mean(-1), atol=ATOL)
    assert (data["steps_to_next_obs"] == 2).any(), "the rollout should hold 2-step transitions"
