"""AgentMLP: a shared network knows which agent it computes for; separate ones need no index."""

from __future__ import annotations

import pytest
import torch

from marl_manip.modules import AgentMLP

N_AGENTS, OBS_DIM, OUT = 3, 4, 5


def _same_obs(batch: int = 6) -> torch.Tensor:
    return torch.randn(batch, 1, OBS_DIM).expand(batch, N_AGENTS, OBS_DIM)


@pytest.mark.parametrize("centralized", [False, True], ids=["local", "centralized"])
def test_shared_network_tells_agents_with_equal_observations_apart(centralized):
    torch.manual_seed(0)
    net = AgentMLP(OBS_DIM, OUT, N_AGENTS, centralized=centralized, num_cells=16)
    out = net(_same_obs())
    assert out.shape == (6, N_AGENTS, OUT), "[*B, n_agents, n_agent_outputs] expected"
    for k in range(1, N_AGENTS):
        assert not torch.allclose(out[:, 0], out[:, k]), f"agents 0 and {k} got the same output"


def test_without_the_index_a_shared_network_gives_equal_observations_equal_outputs():
    torch.manual_seed(0)
    net = AgentMLP(OBS_DIM, OUT, N_AGENTS, agent_index=False, num_cells=16)
    out = net(_same_obs())
    assert torch.allclose(out[:, 0], out[:, 1]), "agent_index=False should be a plain shared MLP"


def test_parameters_are_shared_across_agents_only_when_asked():
    shared = AgentMLP(OBS_DIM, OUT, N_AGENTS, num_cells=16)
    separate = AgentMLP(OBS_DIM, OUT, N_AGENTS, share_params=False, num_cells=16)
    n_shared = sum(p.numel() for p in shared.parameters())
    n_separate = sum(p.numel() for p in separate.parameters())
    # The shared net reads obs_dim + n_agents inputs once; separate nets read obs_dim, N times.
    per_net = (OBS_DIM * 16 + 16) + (16 * 16 + 16) + (16 * OUT + OUT)
    assert n_separate == N_AGENTS * per_net, "separate networks: one parameter set per agent"
    assert n_shared == per_net + N_AGENTS * 16, "shared network: one set, plus the index weights"


def test_a_centralized_agent_reads_the_other_agents_observations():
    torch.manual_seed(0)
    net = AgentMLP(OBS_DIM, OUT, N_AGENTS, centralized=True, num_cells=16)
    obs = torch.randn(2, N_AGENTS, OBS_DIM)
    moved = obs.clone()
    moved[:, 2] += 1.0
    assert not torch.allclose(net(obs)[:, 0], net(moved)[:, 0]), "agent 0 ignores agent 2's obs"
    local = AgentMLP(OBS_DIM, OUT, N_AGENTS, num_cells=16)
    assert torch.allclose(local(obs)[:, 0], local(moved)[:, 0]), "a local agent reads only its own"


def test_an_observation_of_the_wrong_layout_is_rejected():
    net = AgentMLP(OBS_DIM, OUT, N_AGENTS, num_cells=16)
    with pytest.raises(ValueError, match=r"\[\*B, n_agents=3, obs_dim=4\]"):
        net(torch.randn(6, 2, OBS_DIM))
