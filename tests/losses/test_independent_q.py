"""IndependentQLoss: targets by hand, TorchRL conventions, key remapping and bad input."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data.postprocs import MultiStep
from torchrl.objectives import SoftUpdate, ValueEstimators

from marl_manip.losses import IndependentQLoss

from .matrix_game_env import COORDINATION, TabularQ, repeated_matrix_game, uniform_random_policy

B, N_AGENTS, N_STATES, A = 6, 2, 3, 4
GAMMA = 0.9
ATOL = 1e-5
# TorchRL 0.15's vectorised TD(lambda) raises an IndexError at lmbda == 0 exactly, so "TD(0)"
# is approached with a lambda whose contribution is below ATOL.
LMBDA_NEAR_ZERO = 1e-6


def _batch(seed: int = 0, *, group_done: bool = False, terminated=None) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    s = torch.randint(N_STATES, (B,), generator=g)
    s_next = torch.randint(N_STATES, (B,), generator=g)
    one_hot = torch.nn.functional.one_hot
    if terminated is None:
        terminated = torch.rand(B, 1, generator=g) < 0.3
    next_td = TensorDict(
        {
            "state": one_hot(s_next, N_STATES).float(),
            "agents": TensorDict(
                {"reward": torch.randn(B, N_AGENTS, 1, generator=g)}, [B, N_AGENTS]
            ),
        },
        [B],
    )
    if group_done:
        next_td.set(("agents", "done"), terminated.unsqueeze(-2).expand(B, N_AGENTS, 1))
        next_td.set(("agents", "terminated"), terminated.unsqueeze(-2).expand(B, N_AGENTS, 1))
    else:
        next_td.set("done", terminated.clone())
        next_td.set("terminated", terminated.clone())
    return TensorDict(
        {
            "state": one_hot(s, N_STATES).float(),
            "agents": TensorDict(
                {"action": torch.randint(A, (B, N_AGENTS), generator=g)}, [B, N_AGENTS]
            ),
            "next": next_td,
        },
        [B],
    )


def _loss(seed: int = 0, **kwargs) -> IndependentQLoss:
    torch.manual_seed(seed)
    table = TabularQ(N_STATES, A, N_AGENTS)
    torch.nn.init.normal_(table.table)
    net = TensorDictModule(table, in_keys=["state"], out_keys=[("agents", "action_value")])
    loss = IndependentQLoss(net, **kwargs)
    loss.make_value_estimator(gamma=GAMMA)
    return loss


def _tables(loss: IndependentQLoss):
    online = loss.value_network_params["module", "0", "module", "table"]
    target = loss.target_value_network_params["module", "0", "module", "table"]
    return online, target


def _hand_target(data, target_table, online_table=None):
    s_next = data["next", "state"].argmax(-1)
    q_next = target_table[s_next]  # [B, n, A]
    if online_table is None:
        v_next = q_next.max(-1).values
    else:
        a_star = online_table[s_next].argmax(-1, keepdim=True)
        v_next = q_next.gather(-1, a_star).squeeze(-1)
    not_term = (~data["next", "terminated"]).float()  # [B, 1] -> broadcast over agents
    return data["next", "agents", "reward"].squeeze(-1) + GAMMA * not_term * v_next


def _pred(data, online_table):
    q = online_table[data["state"].argmax(-1)]  # [B, n, A]
    return q.gather(-1, data["agents", "action"].unsqueeze(-1)).squeeze(-1)


def test_output_layout_and_priority():
    loss, data = _loss(), _batch()
    out = loss(data)
    assert out["loss"].shape == (), "loss must be a scalar"
    assert out["agents", "loss"].shape == (N_AGENTS,), "per-agent loss terms missing"
    assert torch.allclose(out["loss"], out["agents", "loss"].sum()), "loss != sum of agents"
    assert data["td_error"].shape == (B,), "priority must be written as [*B]"


def _apart(loss: IndependentQLoss):
    """Moves the target table away from the online one; returns copies of both."""
    with torch.no_grad():
        online, target = _tables(loss)
        target.add_(torch.randn_like(target))  # target != online
        return online.clone(), target.clone()


def test_loss_matches_hand_computed_td0_target():
    loss, data = _loss(), _batch()
    online_v, target_v = _apart(loss)
    out = loss(data)
    err = _pred(data, online_v) - _hand_target(data, target_v)  # [B, n]
    assert torch.allclose(out["agents", "loss"], err.pow(2).mean(0), atol=ATOL), (
        "per-agent l2 loss differs from the hand-computed TD(0) target"
    )
    assert torch.allclose(data["td_error"], err.pow(2).mean(-1), atol=ATOL), "priority wrong"


@pytest.mark.parametrize("beta", [0.25, 1.0])
def test_hysteresis_weighs_negative_td_errors_by_beta(beta):
    loss, data = _loss(hysteresis=beta), _batch()
    online_v, target_v = _apart(loss)
    out = loss(data)
    err = _pred(data, online_v) - _hand_target(data, target_v)  # [B, n]; > 0: a disappointment
    assert (err > 0).any() and (err < 0).any(), "the batch needs TD errors of both signs"
    weights = torch.where(err > 0, beta, 1.0)
    assert torch.allclose(out["agents", "loss"], (weights * err.pow(2)).mean(0), atol=ATOL)
    assert torch.allclose(data["td_error"], err.pow(2).mean(-1), atol=ATOL), "priority weighted"


@pytest.mark.parametrize("beta,error", [(0.0, ValueError), (1.5, ValueError), (True, TypeError)])
def test_hysteresis_outside_the_unit_interval_is_refused(beta, error):
    with pytest.raises(error, match=rf"hysteresis={beta!r}; expected a float in \(0, 1\]"):
        _loss(hysteresis=beta)


@pytest.mark.parametrize("alpha", [0.0, 0.9])
def test_advantage_learning_lowers_the_target_by_alpha_times_the_action_gap(alpha):
    loss, data = _loss(advantage_learning=alpha), _batch()
    online_v, target_v = _apart(loss)
    out = loss(data)
    q_s = target_v[data["state"].argmax(-1)]  # [B, n, A], the target network at s
    taken = q_s.gather(-1, data["agents", "action"].unsqueeze(-1)).squeeze(-1)
    gap = q_s.max(-1).values - taken  # [B, n], >= 0
    assert alpha == 0 or (gap > 0).any(), "the batch needs non-greedy actions"
    err = _pred(data, online_v) - (_hand_target(data, target_v) - alpha * gap)
    assert torch.allclose(out["agents", "loss"], err.pow(2).mean(0), atol=ATOL)


@pytest.mark.parametrize("alpha,error", [(1.0, ValueError), (-0.1, ValueError), (True, TypeError)])
def test_advantage_learning_outside_zero_one_is_refused(alpha, error):
    with pytest.raises(error, match=rf"advantage_learning={alpha!r}; expected a float in \[0, 1\)"):
        _loss(advantage_learning=alpha)


def test_double_dqn_takes_the_online_argmax_and_the_target_value():
    loss, data = _loss(double_dqn=True), _batch()
    with torch.no_grad():
        online, target = _tables(loss)
        target.copy_(torch.randn_like(target))
        online_v, target_v = online.clone(), target.clone()
    out = loss(data)
    err = _pred(data, online_v) - _hand_target(data, target_v, online_v)
    assert torch.allclose(out["agents", "loss"], err.pow(2).mean(0), atol=ATOL), (
        "double DQN target differs from Q_target(s', argmax_a Q_online(s', a))"
    )


def test_root_and_group_done_give_the_same_loss():
    term = torch.tensor([[True], [False], [True], [False], [False], [True]])
    root = _loss()(_batch(group_done=False, terminated=term))
    group = _loss()(_batch(group_done=True, terminated=term))
    assert torch.allclose(root["loss"], group["loss"]), "root done expanded differently"


def test_terminated_stops_bootstrapping():
    loss = _loss()
    data = _batch(terminated=torch.ones(B, 1, dtype=torch.bool))
    loss(data)
    online, _ = _tables(loss)
    err = _pred(data, online.detach()) - data["next", "agents", "reward"].squeeze(-1)
    assert torch.allclose(data["td_error"], err.pow(2).mean(-1), atol=ATOL), (
        "terminated transitions must use the reward alone as target"
    )


def test_no_gradient_reaches_the_target_network():
    loss = _loss()
    updater = SoftUpdate(loss, tau=0.5)
    loss(_batch())["loss"].backward()
    online, target = _tables(loss)
    assert online.grad is not None and online.grad.abs().sum() > 0, "online net got no gradient"
    assert target.grad is None and not target.requires_grad, "gradient reached the target"
    torch.optim.SGD(loss.parameters(), lr=0.1).step()
    before = target.clone()
    updater.step()
    assert not torch.equal(before, target), "SoftUpdate did not move the target parameters"
    assert torch.allclose(target, 0.5 * (before + online.detach())), "target update is not soft"


def test_set_keys_remaps_every_data_key():
    reference = _loss()(_batch())["loss"]
    data = _batch()
    data.rename_key_(("agents", "action"), ("agents", "act"))
    data.rename_key_(("next", "agents", "reward"), ("next", "agents", "r"))
    data.rename_key_(("next", "done"), ("next", "finished"))
    data.rename_key_(("next", "terminated"), ("next", "ended"))
    loss = _loss()
    loss.set_keys(
        action=("agents", "act"),
        reward=("agents", "r"),
        done=("agents", "finished"),
        terminated=("agents", "ended"),
        priority="prio",
    )
    out = loss(data)
    assert torch.allclose(out["loss"], reference), "remapped keys changed the loss"
    assert "prio" in data.keys(), "priority not written at the remapped key"


def test_set_keys_remaps_the_network_keys():
    reference = _loss()(_batch())["loss"]
    torch.manual_seed(0)
    table = TabularQ(N_STATES, A, N_AGENTS)
    torch.nn.init.normal_(table.table)
    loss = IndependentQLoss(TensorDictModule(table, in_keys=["state"], out_keys=[("agents", "q")]))
    loss.set_keys(action_value=("agents", "q"), value=("agents", "v"))
    loss.make_value_estimator(gamma=GAMMA)
    assert ("agents", "v") in loss.value_network.out_keys, "greedy stage not rewired"
    assert torch.allclose(loss(_batch())["loss"], reference), "remapped Q keys changed the loss"


def test_set_keys_rejects_unknown_names():
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        _loss().set_keys(rewards=("agents", "reward"))


def test_q_without_agent_dim_is_rejected():
    net = TensorDictModule(
        torch.nn.Linear(N_STATES, A), in_keys=["state"], out_keys=[("agents", "action_value")]
    )
    loss = IndependentQLoss(net)
    with pytest.raises((ValueError, RuntimeError), match=r"\[\*B, n_agents, A\]|shape"):
        loss(_batch())


def test_done_of_another_group_size_is_rejected():
    data = _batch()
    data["next"].set("done", torch.zeros(B, 3, 1, dtype=torch.bool))  # 3 agents, not 2
    with pytest.raises(ValueError, match=r"cannot be expanded to the per-agent reward shape"):
        _loss()(data)


def test_missing_done_is_reported():
    data = _batch()
    del data["next", "done"], data["next", "terminated"]
    with pytest.raises(KeyError, match="done/terminated flag"):
        _loss()(data)


def test_float_actions_are_rejected():
    data = _batch()
    data.set(("agents", "action"), data["agents", "action"].float())
    with pytest.raises(TypeError, match="integer"):
        _loss()(data)


def test_out_of_range_actions_are_rejected():
    data = _batch()
    data["agents", "action"][0, 1] = -1
    with pytest.raises(ValueError, match="outside"):
        _loss()(data)


def test_td_lambda_near_zero_equals_td0():
    data = torch.stack([_batch(seed) for seed in range(3)], dim=1)  # [B, T=3]
    td0 = _loss()(data.clone())["loss"]
    loss = _loss()
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=GAMMA, lmbda=LMBDA_NEAR_ZERO)
    assert torch.allclose(loss(data.clone())["loss"], td0, atol=ATOL), "TD(lambda->0) != TD(0)"


def test_td_lambda_one_equals_td1():
    data = torch.stack([_batch(seed) for seed in range(3)], dim=1)  # [B, T=3]
    loss = _loss()
    loss.make_value_estimator(ValueEstimators.TD1, gamma=GAMMA)
    td1 = loss(data.clone())["loss"]
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=GAMMA, lmbda=1.0)
    td_lambda = loss(data.clone())["loss"]
    assert torch.allclose(td_lambda, td1, atol=ATOL), "TD(lambda=1) != TD(1)"
    assert not torch.allclose(td1, _loss()(data.clone())["loss"]), "TD(1) must differ from TD(0)"


def test_n_step_count_discounts_with_gamma_to_the_n():
    data = _batch(terminated=torch.zeros(B, 1, dtype=torch.bool))
    loss = _loss()
    with torch.no_grad():
        online, target = _tables(loss)
        online_v, target_v = online.clone(), target.clone()
    data.set("steps_to_next_obs", torch.full((B, 1), 3))  # root, as MultiStep writes it
    out = loss(data)
    s_next = data["next", "state"].argmax(-1)
    y = data["next", "agents", "reward"].squeeze(-1) + GAMMA**3 * target_v[s_next].max(-1).values
    err = _pred(data, online_v) - y
    assert torch.allclose(out["agents", "loss"], err.pow(2).mean(0), atol=ATOL), (
        "steps_to_next_obs=3 must discount the bootstrap by gamma**3"
    )


def test_torchrl_multistep_data_bootstraps_n_steps_ahead():
    env = repeated_matrix_game(COORDINATION, horizon=4, num_envs=3, seed=0)
    data = env.rollout(4, uniform_random_policy(env, torch.Generator().manual_seed(0)))
    multistep = MultiStep(gamma=GAMMA, n_steps=2)
    multistep.reward_keys = (("agents", "reward"),)
    data = multistep(data).reshape(-1)
    torch.manual_seed(0)
    table = TabularQ(env.n_states, env.n_actions, N_AGENTS)
    torch.nn.init.normal_(table.table)
    loss = IndependentQLoss(
        TensorDictModule(table, in_keys=["state"], out_keys=[("agents", "action_value")])
    )
    loss.make_value_estimator(gamma=GAMMA)
    loss(data)
    q = table.table.detach()
    steps = data["steps_to_next_obs"].float().unsqueeze(-1)  # [B, 1]
    not_term = (~data["next", "terminated"]).float()
    y = (
        data["next", "agents", "reward"].squeeze(-1)
        + GAMMA**steps * not_term * q[data["next", "state"].argmax(-1)].max(-1).values
    )
    pred = q[data["state"].argmax(-1)].gather(-1, data["agents", "action"].unsqueeze(-1))
    assert torch.allclose(data["td_error"], (pred.squeeze(-1) - y).pow(2).mean(-1), atol=ATOL), (
        "MultiStep's n-step reward and steps_to_next_obs are not used as r_n + gamma^n V(s_n)"
    )
    assert (data["steps_to_next_obs"] == 2).any(), "the rollout should hold 2-step transitions"


@pytest.mark.parametrize("kwargs", [{"loss_function": "l3"}, {"reduction": "avg"}])
def test_bad_options_are_rejected(kwargs):
    with pytest.raises(ValueError, match="expected one of"):
        _loss(**kwargs)


def test_double_dqn_needs_a_target_network():
    with pytest.raises(ValueError, match="delay_value"):
        _loss(double_dqn=True, delay_value=False)


def test_reduction_none_keeps_the_batch():
    out = _loss(reduction="none", loss_function="smooth_l1")(_batch())
    assert out["loss"].shape == (B, N_AGENTS), "reduction='none' must return [*B, n_agents]"
