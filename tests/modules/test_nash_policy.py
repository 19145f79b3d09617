"""NashPolicy (GT-RL acting) and TorchRL's QValueModule + EGreedyModule (DA-RL acting)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.data import Categorical, Composite
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule, QValueModule

from marl_manip.modules import NashPolicy
from marl_manip.nash import NashValueOperator

JOINT_KEY, ACTION_KEY, STRATEGY_KEY = (
    ("agents", "joint_action_value"),
    ("agents", "action"),
    ("agents", "nash_strategy"),
)
# [2, A, A] payoffs: a team coordination game whose best equilibrium is (1, 1) and a general-sum
# game with the unique mixed equilibrium row 0 w.p. 3/4, column 0 w.p. 1/3.
COORD = torch.tensor([[5.0, 0.0], [0.0, 10.0]]).expand(2, 2, 2)
PENNIES = torch.stack(
    [torch.tensor([[2.0, 0.0], [0.0, 1.0]]), torch.tensor([[0.0, 1.0], [3.0, 0.0]])]
)
SAMPLE_TOL = 0.03  # on frequencies from SAMPLES draws (standard error about 0.005)
SAMPLES = 8192


def _td(games: torch.Tensor) -> TensorDict:
    n = games.shape[0]
    return TensorDict({JOINT_KEY: games}, [n])


def _spec(n_actions: int = 2, n_agents: int = 2) -> Composite:
    return Composite(
        agents=Composite(action=Categorical(n_actions, shape=(n_agents,)), shape=(n_agents,))
    )


def test_argmax_plays_each_games_equilibrium_in_one_batched_call():
    games = torch.stack([COORD, COORD.flip(-1, -2), PENNIES])
    td = NashPolicy()(_td(games))
    assert td[ACTION_KEY].shape == (3, 2), "actions must be [*B, n_agents]"
    assert td[ACTION_KEY][0].tolist() == [1, 1], "coordination: welfare equilibrium (1, 1)"
    assert td[ACTION_KEY][1].tolist() == [0, 0], "flipped coordination: (0, 0)"
    # pennies: the row's most likely action is 0 (3/4), the column's is 1 (2/3)
    assert td[ACTION_KEY][2].tolist() == [0, 1], "mixed game: argmax of each strategy"
    assert torch.allclose(td[STRATEGY_KEY][2], torch.tensor([[0.75, 0.25], [1 / 3, 2 / 3]]))


def test_sample_mode_follows_the_mixed_strategies():
    torch.manual_seed(0)
    td = NashPolicy(mode="sample")(_td(PENNIES.expand(SAMPLES, 2, 2, 2)))
    freq_action0 = (td[ACTION_KEY] == 0).float().mean(0)
    assert torch.allclose(freq_action0, torch.tensor([0.75, 1 / 3]), atol=SAMPLE_TOL), (
        f"sampled action-0 frequencies {freq_action0.tolist()} != equilibrium (3/4, 1/3)"
    )


def test_sample_mode_is_deterministic_under_deterministic_exploration():
    policy = NashPolicy(mode="sample")
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = policy(_td(PENNIES.expand(64, 2, 2, 2)))
    assert (td[ACTION_KEY] == torch.tensor([0, 1])).all(), "deterministic mode must take argmax"


@pytest.mark.parametrize("eps, expect_random", [(0.0, False), (1.0, True)])
def test_egreedy_module_explores_per_agent(eps, expect_random):
    torch.manual_seed(0)
    policy = TensorDictSequential(
        NashPolicy(),
        EGreedyModule(_spec(), eps_init=eps, eps_end=eps, action_key=ACTION_KEY),
    )
    td = policy(_td(COORD.expand(512, 2, 2, 2)))
    share_greedy = (td[ACTION_KEY] == 1).float().mean().item()
    if expect_random:
        assert abs(share_greedy - 0.5) < 0.1, f"eps=1 must act uniformly, got {share_greedy}"
    else:
        assert share_greedy == 1.0, "eps=0 must keep the equilibrium actions"


def test_three_agents():
    team = torch.zeros(2, 2, 2)
    team[1, 0, 1] = 1.0
    games = team.expand(4, 3, 2, 2, 2)
    td = NashPolicy(NashValueOperator(n_agents=3))(_td(games))
    assert (td[ACTION_KEY] == torch.tensor([1, 0, 1])).all(), "3-agent team optimum not played"


def test_set_keys_remaps_inputs_and_outputs():
    policy = NashPolicy().set_keys(joint_action_value="jq", action="a", strategy="pi")
    td = policy(TensorDict({"jq": COORD.expand(2, 2, 2, 2)}, [2]))
    assert td["a"].tolist() == [[1, 1], [1, 1]], "remapped action key not written"
    assert policy.in_keys == ["jq"] and set(policy.out_keys) == {"a", "pi"}, "keys not synced"
    with pytest.raises(ValueError, match="valid"):
        policy.set_keys(q="x")


def test_per_agent_q_is_rejected():
    with pytest.raises(ValueError, match=r"\[\*B, n_agents, A_1, \.\.\., A_N\]"):
        NashPolicy()(_td(torch.randn(3, 2, 4)))


def test_unknown_mode_is_rejected():
    with pytest.raises(ValueError, match="mode"):
        NashPolicy(mode="softmax")


def test_da_rl_acting_with_torchrl_qvalue_and_egreedy_modules():
    spec = _spec(n_actions=3)
    q = torch.tensor([[[0.0, 2.0, 1.0], [3.0, 0.0, 1.0]]]).expand(16, 2, 3)  # [*B, n, A]
    policy = TensorDictSequential(
        QValueModule(
            action_space=None,
            spec=spec,
            action_value_key=("agents", "action_value"),
            out_keys=[ACTION_KEY, ("agents", "action_value"), ("agents", "chosen_action_value")],
        ),
        EGreedyModule(spec, eps_init=0.0, eps_end=0.0, action_key=ACTION_KEY),
    )
    td = policy(TensorDict({("agents", "action_value"): q}, [16]))
    assert (td[ACTION_KEY] == torch.tensor([1, 0])).all(), "DA-RL must act greedily per agent"
    assert td["agents", "chosen_action_value"].shape == (16, 2, 1), "chosen value [*B, n, 1]"
