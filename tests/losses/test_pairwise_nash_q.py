"""PairwiseNashQLoss: prediction and eq.-7 target on a polymatrix stage game, flags, bad input,
and learning a repeated polymatrix game."""

from __future__ import annotations

import functools

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from marl_manip.losses import PairwiseNashQLoss
from marl_manip.modules import PairwiseQNet
from marl_manip.nash import polymatrix_to_normal_form, solve_normal_form, solve_polymatrix

OBS = ("agents", "observation")
KEYS = [("agents", "utility"), ("agents", "pairwise")]
GAMMA = 0.9


def _data(b: int, n: int, obs_dim: int, a: int, seed: int = 0, terminated: bool = False):
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "agents": TensorDict(
                {
                    "observation": torch.randn(b, n, obs_dim, generator=gen),
                    "action": torch.randint(a, (b, n), generator=gen),
                },
                [b, n],
            ),
            "next": TensorDict(
                {
                    "agents": TensorDict(
                        {
                            "observation": torch.randn(b, n, obs_dim, generator=gen),
                            "reward": torch.randn(b, n, 1, generator=gen),
                        },
                        [b, n],
                    ),
                    "done": torch.full((b, 1), terminated),
                    "terminated": torch.full((b, 1), terminated),
                },
                [b],
            ),
        },
        [b],
    )


def _loss(n: int, obs_dim: int, a: int, share_params: bool = True, rank=None, **kwargs):
    torch.manual_seed(0)
    net = PairwiseQNet(obs_dim, a, n, num_cells=16, share_params=share_params, rank=rank)
    loss = PairwiseNashQLoss(TensorDictModule(net, in_keys=[OBS], out_keys=KEYS), **kwargs)
    loss.make_value_estimator(gamma=GAMMA)
    return net, loss


# (seed 1 for rank 1: seed 0's next states include a stage game without a pure equilibrium)
@pytest.mark.parametrize(
    ("terminated", "rank", "seed"), [(False, None, 0), (True, None, 0), (False, 1, 1)]
)
def test_td_error_is_prediction_minus_reward_plus_discounted_nash_value(terminated, rank, seed):
    n, obs_dim, a, b = 3, 4, 3, 16
    net, loss = _loss(n, obs_dim, a, rank=rank, loss_function="l2")
    data = _data(b, n, obs_dim, a, seed=1 if rank else 0, terminated=terminated)
    loss(data)
    with torch.no_grad():
        # Reference through the full table and the exact N-player solver (N = 3).
        full = polymatrix_to_normal_form(*net(data["agents", "observation"]))  # [B, N, A, A, A]
        act = data["agents", "action"]
        pred = torch.stack([full[i][(slice(None), *act[i].tolist())] for i in range(b)])
        nxt = polymatrix_to_normal_form(*net(data["next", "agents", "observation"]))
        value = solve_normal_form(nxt, n_players=3).values  # welfare-best pure or FP
        target = data["next", "agents", "reward"].squeeze(-1) + GAMMA * (1 - terminated) * value
    sol = loss.nash_stage.last_solution
    assert sol.pure.all(), "the reference assumes pure equilibria (exact in both solvers)"
    want = (pred - target).pow(2).mean(-1)
    assert torch.allclose(data["td_error"], want, atol=1e-5), (data["td_error"], want)


def test_double_nash_takes_the_equilibrium_from_the_online_network():
    n, obs_dim, a, b = 4, 3, 3, 8
    _, loss = _loss(n, obs_dim, a, double_nash=True)
    data = _data(b, n, obs_dim, a)
    with torch.no_grad():  # move the target away from the online parameters
        for p in loss.target_value_network_params.values(True, True):
            if p.is_floating_point():  # not the partner-index buffer
                p.add_(0.3 * torch.randn_like(p))
    out = loss(data)
    assert out["agents", "loss"].shape == (n,) and torch.isfinite(out["loss"])
    with pytest.raises(ValueError, match="double_nash=True requires delay_value=True"):
        _loss(n, obs_dim, a, double_nash=True, delay_value=False)


def test_gradients_reach_the_network_through_the_prediction_only():
    n, obs_dim, a = 3, 4, 2
    net, loss = _loss(n, obs_dim, a)
    out = loss(_data(8, n, obs_dim, a))
    out["loss"].backward()
    params = [p for p in loss.value_network_params.values(True, True) if p.requires_grad]
    assert all(p.grad is not None for p in params) and sum(p.grad.abs().sum() for p in params) > 0
    for p in loss.target_value_network_params.values(True, True):
        assert p.grad is None, "the target must not receive gradients"


class _Tables(torch.nn.Module):
    """A PairwiseQNet seen through its tables only (no ``joint_payoff``): the generic path."""

    def __init__(self, net: PairwiseQNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, observation):
        return self.net(observation)


@pytest.mark.parametrize(("share_params", "rank"), [(True, None), (False, None), (False, 2)])
def test_selected_outputs_path_gives_the_loss_and_gradients_of_the_tables(share_params, rank):
    n, obs_dim, a = 4, 3, 3
    net, fused = _loss(n, obs_dim, a, share_params=share_params, rank=rank)
    generic = PairwiseNashQLoss(TensorDictModule(_Tables(net), in_keys=[OBS], out_keys=KEYS))
    generic.make_value_estimator(gamma=GAMMA)
    data = _data(16, n, obs_dim, a)
    out_fused, out_generic = fused(data.clone()), generic(data.clone())
    assert torch.allclose(out_fused["loss"], out_generic["loss"], atol=1e-6)
    assert torch.allclose(out_fused["q_values"], out_generic["q_values"], atol=1e-6)
    grads = [
        torch.autograd.grad(
            out["loss"],
            [p for p in loss.value_network_params.values(True, True) if p.requires_grad],
        )
        for out, loss in ((out_fused, fused), (out_generic, generic))
    ]
    for g_fused, g_generic in zip(*grads, strict=True):
        assert torch.allclose(g_fused, g_generic, atol=1e-6)
    wrong = _data(16, n + 1, obs_dim, a)
    with pytest.raises(ValueError, match=r"n_agents=4; the reward's group has 5 agents"):
        fused(wrong)


def test_diagnostics_report_the_stage_games_of_the_next_states():
    _, loss = _loss(6, 3, 5, solver=functools.partial(solve_polymatrix, max_iter=50))
    out = loss(_data(32, 6, 3, 5))
    sol = loss.nash_stage.last_solution
    assert sol.strategies.shape == (32, 6, 5) and not sol.exhaustive  # 5^6 > 4096: searched
    assert out["nash", "converged_frac"] == pytest.approx(sol.converged_frac())
    assert out["nash", "gap_max"] == pytest.approx(float(sol.nash_gap.max()))
    assert out["nash", "solve_time"] > 0


def test_wrong_network_shapes_and_actions_are_refused():
    n, obs_dim, a = 3, 4, 2
    bad_net = TensorDictModule(
        lambda obs: (torch.zeros(*obs.shape[:-1], a), torch.zeros(*obs.shape[:-1], n, a, a + 1)),
        in_keys=[OBS],
        out_keys=KEYS,
    )
    loss = PairwiseNashQLoss(bad_net, delay_value=False)
    loss.make_value_estimator(gamma=GAMMA)
    with pytest.raises(ValueError, match=r"pairwise \('agents', 'pairwise'\) has shape"):
        loss(_data(4, n, obs_dim, a))
    _, good = _loss(n, obs_dim, a)
    data = _data(4, n, obs_dim, a)
    data["agents", "action"][0, 1] = a
    with pytest.raises(ValueError, match="outside"):
        good(data)


@pytest.mark.parametrize("rank", [None, 1])
def test_learns_the_equilibrium_of_a_repeated_polymatrix_game(rank):
    # One state, terminal after each step: Q^k must fit the payoffs, and the greedy stage-game
    # equilibrium of the fitted Q must be the welfare-best pure equilibrium of the true game
    # (for rank=1 a game whose pair tables are outer products, which that network can fit).
    n, a, b = 4, 3, 32
    gen = torch.Generator().manual_seed(3)
    true_u = torch.randn(n, a, generator=gen)
    if rank is None:
        true_p = torch.randn(n, n, a, a, generator=gen)
    else:
        true_p = torch.randn(n, n, a, 1, generator=gen) * torch.randn(n, n, 1, a, generator=gen)
    true_p = true_p * ~torch.eye(n, dtype=torch.bool)[:, :, None, None]
    want = solve_polymatrix(true_u, true_p, enumerate_max=a**n)
    assert want.pure, "the test game should have a pure equilibrium"
    solver = functools.partial(solve_polymatrix, max_iter=20)
    net, loss = _loss(n, 2, a, share_params=False, rank=rank, solver=solver)  # zero obs: no id
    optim = torch.optim.Adam(loss.parameters(), lr=0.03)
    for step in range(80):
        data = _data(b, n, 2, a, seed=step, terminated=True)
        data["agents", "observation"].zero_()
        act = data["agents", "action"]
        reward = [
            true_u[k, act[:, k]]
            + sum(true_p[k, j, act[:, k], act[:, j]] for j in range(n) if j != k)
            for k in range(n)
        ]
        data["next", "agents", "reward"] = torch.stack(reward, -1).unsqueeze(-1)
        out = loss(data)
        optim.zero_grad()
        out["loss"].backward()
        optim.step()
    learned_u, learned_p = net(torch.zeros(1, n, 2))
    got = solve_polymatrix(learned_u.detach(), learned_p.detach(), enumerate_max=a**n)
    assert torch.equal(got.strategies[0].argmax(-1), want.strategies.argmax(-1))
    assert float(out["agents", "td_error"].mean()) < 0.05
