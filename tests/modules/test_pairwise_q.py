"""PairwiseQNet (factored GT-RL Q) and PairwiseNashPolicy (acting on its stage game)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

from marl_manip.modules import AgentMLP, PairwiseNashPolicy, PairwiseQNet, pairwise_output_count
from marl_manip.nash import solve_polymatrix
from marl_manip.nash.polymatrix_game import polymatrix_joint_payoff

UTILITY, PAIRWISE, ACTION, STRATEGY = (
    ("agents", "utility"),
    ("agents", "pairwise"),
    ("agents", "action"),
    ("agents", "nash_strategy"),
)


def test_head_size_grows_quadratically_not_exponentially():
    assert pairwise_output_count(15, 6) == 15 + 5 * 225
    net = PairwiseQNet(4, 15, 6, num_cells=8, depth=1)
    assert net.mlp(torch.zeros(1, 6, 4)).shape[-1] == 1140
    assert pairwise_output_count(15, 6, rank=2) == 15 + 5 * 2 * 2 * 15  # two factors per rank
    low = PairwiseQNet(4, 15, 6, num_cells=8, depth=1, rank=2)
    assert low.mlp(torch.zeros(1, 6, 4)).shape[-1] == 315


@pytest.mark.parametrize("share_params", [False, True])
def test_low_rank_tables_are_the_products_of_their_factors(share_params):
    # rank=R: pair table f^kj = l^T m from agent k's outputs (partners in increasing order,
    # factors l then m, R rows of A each), so its rank is at most R; utilities as the full head.
    torch.manual_seed(0)
    n, a, rank = 4, 5, 2
    net = PairwiseQNet(5, a, n, num_cells=16, share_params=share_params, rank=rank).double()
    obs = torch.randn(3, n, 5, dtype=torch.float64)
    utility, pairwise = net(obs)
    assert utility.shape == (3, n, a) and pairwise.shape == (3, n, n, a, a)
    raw = net.mlp(obs)
    assert torch.allclose(utility, raw[..., :a], atol=1e-12)
    factors = raw[..., a:].unflatten(-1, (n - 1, 2, rank, a))
    for k in range(n):
        assert (pairwise[..., k, k, :, :] == 0).all(), f"self-pair of agent {k}"
        for slot, j in enumerate(j for j in range(n) if j != k):
            left, right = factors[:, k, slot, 0], factors[:, k, slot, 1]  # [3, R, A]
            want = torch.einsum("bra,brc->bac", left, right)
            assert torch.allclose(pairwise[:, k, j], want, atol=1e-12), (k, j)
    assert (torch.linalg.matrix_rank(pairwise[:, 0, 1]) == rank).all()


@pytest.mark.parametrize("share_params", [False, True])
def test_pair_tables_sit_at_their_partner_and_the_diagonal_is_zero(share_params):
    torch.manual_seed(0)
    n, a = 4, 3
    net = PairwiseQNet(5, a, n, num_cells=16, share_params=share_params)
    obs = torch.randn(2, 7, n, 5)
    utility, pairwise = net(obs)
    assert utility.shape == (2, 7, n, a) and pairwise.shape == (2, 7, n, n, a, a)
    raw = net.mlp(obs)  # shared params compute the two output blocks as separate products
    assert torch.allclose(utility, raw[..., :a], atol=1e-6)
    blocks = raw[..., a:].unflatten(-1, (n - 1, a, a))
    for k in range(n):
        assert (pairwise[..., k, k, :, :] == 0).all(), f"self-pair of agent {k}"
        partners = [j for j in range(n) if j != k]
        for slot, j in enumerate(partners):
            block = blocks[..., k, slot, :, :]
            assert torch.allclose(pairwise[..., k, j, :, :], block, atol=1e-6), (k, j)


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"share_params": False},
        {"centralized": True},
        {"depth": 1, "num_cells": 12},
        {"rank": 1},
        {"rank": 3, "share_params": False},
    ],
)
def test_joint_payoff_equals_the_tables_at_the_joint_action(options):
    # Values and gradients of the selected-outputs path equal those of the full tables.
    torch.manual_seed(0)
    n, a = 5, 4
    net = PairwiseQNet(6, a, n, **{"num_cells": 16, **options}).double()
    obs = torch.randn(2, 3, n, 6, dtype=torch.float64)
    action = torch.randint(a, (2, 3, n))
    want = polymatrix_joint_payoff(*net(obs), action)
    got = net.joint_payoff(obs, action)
    assert got.shape == (2, 3, n)
    assert torch.allclose(got, want, atol=1e-12), (got - want).abs().max()
    weights = torch.randn(2, 3, n, dtype=torch.float64)  # a loss that weighs every output
    params = list(net.parameters())
    for g_got, g_want in zip(
        torch.autograd.grad((got * weights).sum(), params),
        torch.autograd.grad((want * weights).sum(), params),
        strict=True,
    ):
        assert torch.allclose(g_got, g_want, atol=1e-12)


@pytest.mark.parametrize("share_params", [True, False])
def test_hidden_and_head_reproduce_the_network(share_params):
    torch.manual_seed(0)
    mlp = AgentMLP(4, 7, n_agents=3, num_cells=[8, 5], share_params=share_params)
    obs = torch.randn(6, 3, 4)
    hidden, weight, bias = mlp.hidden_and_head(obs)
    assert hidden.shape == (6, 3, 5)
    if share_params:
        assert weight.shape == (7, 5) and bias.shape == (7,)
        out = hidden @ weight.T + bias
    else:  # agent k's own output layer on its own hidden row
        assert weight.shape == (3, 7, 5) and bias.shape == (3, 7)
        out = torch.stack([hidden[:, k] @ weight[k].T + bias[k] for k in range(3)], 1)
    assert torch.allclose(out, mlp(obs), atol=1e-6)


def test_per_robot_networks_are_independent():
    # One network per robot: robot k's utility and pair tables depend on robot k's parameters
    # only, and the shapes and table layout are those of the shared network.
    torch.manual_seed(0)
    n, a = 4, 3
    separate = PairwiseQNet(5, a, n, num_cells=16, share_params=False)
    shared = PairwiseQNet(5, a, n, num_cells=16)
    obs = torch.randn(7, n, 5)
    (u, p), (u_shared, p_shared) = separate(obs), shared(obs)
    assert u.shape == u_shared.shape == (7, n, a)
    assert p.shape == p_shared.shape == (7, n, n, a, a)
    assert (p.diagonal(dim1=-4, dim2=-3) == 0).all(), "self-pairs are zero"
    stacked = [q for q in separate.parameters() if q.shape[:1] == (n,)]
    assert stacked and len(stacked) == len(list(separate.parameters())), "[n_agents, ...] each"
    for k in range(n):
        utility, pairwise = separate(obs)
        grads = torch.autograd.grad(
            utility[:, k].sum() + pairwise[:, k].sum(), stacked, allow_unused=True
        )
        for grad in grads:
            others = [j for j in range(n) if j != k]
            assert grad[k].abs().sum() > 0, f"robot {k}'s Q does not reach its own parameters"
            assert (grad[others] == 0).all(), f"robot {k}'s Q reaches another robot's parameters"


def test_gradients_reach_every_pair_output():
    net = PairwiseQNet(3, 2, 3, num_cells=8)
    utility, pairwise = net(torch.randn(4, 3, 3))
    (utility.sum() + pairwise.sum()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_agents": 1}, "n_agents"),
        ({"n_actions": 0}, "n_actions"),
        ({"n_agents": 2.0}, "n_agents"),
        ({"rank": 0}, "rank=0"),
        ({"rank": 1.5}, "rank=1.5"),
        ({"rank": True}, "rank=True"),
    ],
)
def test_bad_sizes_are_refused(kwargs, match):
    args = {"obs_dim": 3, "n_actions": 2, "n_agents": 3, **kwargs}
    with pytest.raises(ValueError, match=match):
        PairwiseQNet(**args)


@pytest.mark.parametrize("share_params", [True, False])
def test_wrong_observation_shape_is_refused(share_params):
    net = PairwiseQNet(3, 2, 3, share_params=share_params)
    action = torch.zeros(4, 3, dtype=torch.int64)
    for obs, match in [(torch.zeros(4, 2, 3), r"n_agents=3"), (torch.zeros(4, 3, 5), "obs_dim=3")]:
        with pytest.raises(ValueError, match=match):
            net(obs)
        with pytest.raises(ValueError, match=match):
            net.joint_payoff(obs, action)


def _games():
    """[2] games of 3 agents, 2 actions: a coordination game and Jordan's matching pennies."""
    utility = torch.zeros(2, 3, 2)
    pairwise = torch.zeros(2, 3, 3, 2, 2)
    pairwise[0] = torch.diag(torch.tensor([1.0, 2.0]))  # all play 1
    match = torch.tensor([[1.0, -1.0], [-1.0, 1.0]])
    pairwise[1, 0, 1], pairwise[1, 1, 2], pairwise[1, 2, 0] = match, match, -match
    return utility, pairwise


def test_policy_plays_the_equilibrium_of_each_stage_game():
    utility, pairwise = _games()
    td = TensorDict({UTILITY: utility, PAIRWISE: pairwise}, [2])
    PairwiseNashPolicy()(td)
    sol = solve_polymatrix(utility, pairwise)
    assert td[ACTION].dtype == torch.int64 and td[ACTION].shape == (2, 3)
    assert td[ACTION][0].tolist() == [1, 1, 1]
    assert torch.equal(td[STRATEGY], sol.strategies)


def test_sample_mode_draws_from_mixed_strategies_only_while_exploring():
    utility, pairwise = _games()
    n = 4096
    td = TensorDict(
        {UTILITY: utility[1].expand(n, 3, 2), PAIRWISE: pairwise[1].expand(n, 3, 3, 2, 2)}, [n]
    )
    policy = PairwiseNashPolicy(mode="sample")
    with set_exploration_type(ExplorationType.RANDOM):
        freq = policy(td.clone())[ACTION].float().mean(0)
    assert torch.allclose(freq, torch.full((3,), 0.5), atol=0.04), freq
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert (policy(td.clone())[ACTION] == 0).all(), "argmax of (1/2, 1/2) is the first action"


def test_policy_composes_after_the_network_with_custom_keys():
    net = TensorDictModule(PairwiseQNet(4, 3, 5, num_cells=8), in_keys=["obs"], out_keys=["u", "p"])
    policy = TensorDictSequential(net, PairwiseNashPolicy().set_keys(utility="u", pairwise="p"))
    td = policy(TensorDict({"obs": torch.randn(6, 5, 4)}, [6]))
    assert td[ACTION].shape == (6, 5) and td[STRATEGY].shape == (6, 5, 3)
    with pytest.raises(ValueError, match="not a key"):
        PairwiseNashPolicy().set_keys(joint_action_value="q")
    with pytest.raises(ValueError, match="mode"):
        PairwiseNashPolicy(mode="greedy")
