"""AgentMLP: a shared network knows which agent it computes for; separate ones need no index; the
function, gradients and initialisation of TorchRL's MultiAgentMLP; old state dicts converted."""

from __future__ import annotations

import pytest
import torch
from torchrl.modules import MultiAgentMLP

from marl_manip.modules import AgentMLP
from marl_manip.modules.agent_mlp import convert_legacy_state_dict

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


def _torchrl_twin(net: AgentMLP, share_params: bool, cells: list[int]) -> MultiAgentMLP:
    """TorchRL's MultiAgentMLP on ``net``'s inputs (index and centralization are AgentMLP's)."""
    return MultiAgentMLP(
        n_agent_inputs=net.layers[0].weight.shape[-1],
        n_agent_outputs=OUT,
        n_agents=N_AGENTS,
        centralized=False,
        share_params=share_params,
        depth=len(cells),
        num_cells=cells,
        activation_class=torch.nn.Tanh,
    )


@pytest.mark.parametrize("centralized", [False, True], ids=["local", "centralized"])
@pytest.mark.parametrize("share_params", [True, False], ids=["shared", "per_agent"])
def test_the_function_and_gradients_of_torchrl_multiagent_mlp(share_params, centralized):
    cells = [16, 8]
    net = AgentMLP(
        OBS_DIM,
        OUT,
        N_AGENTS,
        share_params=share_params,
        centralized=centralized,
        num_cells=cells,
        activation_class=torch.nn.Tanh,
    )
    torch.manual_seed(1)  # other weights than net's own: the copy below must carry them
    twin = _torchrl_twin(net, share_params, cells)
    net.load_state_dict(
        convert_legacy_state_dict({f"mlp.{k}": v for k, v in twin.state_dict().items()})
    )
    obs = torch.randn(3, 5, N_AGENTS, OBS_DIM, requires_grad=True)  # [*B] = [3, 5]
    obs_twin = obs.detach().clone().requires_grad_()
    out, out_twin = net(obs), twin(net._inputs(obs_twin))
    assert out.shape == (3, 5, N_AGENTS, OUT)
    torch.testing.assert_close(out, out_twin, msg="the outputs differ from MultiAgentMLP's")
    weights = torch.randn_like(out)
    (out * weights).sum().backward()
    (out_twin * weights).sum().backward()
    torch.testing.assert_close(obs.grad, obs_twin.grad, msg="input gradients differ")
    for i, layer in enumerate(net.layers):
        for name in ("weight", "bias"):
            theirs = twin.params[str(2 * i), name].grad
            torch.testing.assert_close(getattr(layer, name).grad, theirs, msg=f"{i}.{name}")


class _ModuleReLU(torch.nn.ReLU):
    """A ReLU that AgentMLP calls as a module (it runs only ``nn.ReLU`` itself in place)."""


@pytest.mark.parametrize("share_params", [True, False], ids=["shared", "per_agent"])
def test_the_in_place_relu_gives_the_module_relus_values_and_gradients(share_params):
    """The default ReLU runs in place on each product: the outputs and every gradient are those
    of the ReLU module called on a new tensor, to the bit."""
    nets = []
    for activation in (torch.nn.ReLU, _ModuleReLU):
        torch.manual_seed(3)
        options = {"share_params": share_params, "num_cells": [16, 8]}
        nets.append(AgentMLP(OBS_DIM, OUT, N_AGENTS, activation_class=activation, **options))
    obs = torch.randn(4, N_AGENTS, OBS_DIM)
    weights = torch.randn(4, N_AGENTS, OUT)
    outs = [net(obs) for net in nets]
    assert torch.equal(*outs), "the in-place ReLU changed the outputs"
    for out in outs:
        (out * weights).sum().backward()
    for (name, ours), (_, theirs) in zip(*(n.named_parameters() for n in nets), strict=True):
        assert torch.equal(ours.grad, theirs.grad), f"the in-place ReLU changed {name}'s gradient"


@pytest.mark.parametrize("share_params", [True, False], ids=["shared", "per_agent"])
def test_a_seed_gives_the_weights_multiagent_mlp_draws(share_params):
    cells = [16, 8]
    torch.manual_seed(7)
    net = AgentMLP(OBS_DIM, OUT, N_AGENTS, share_params=share_params, num_cells=cells)
    torch.manual_seed(7)
    twin = _torchrl_twin(net, share_params, cells)
    for i, layer in enumerate(net.layers):
        assert torch.equal(layer.weight, twin.params[str(2 * i), "weight"]), f"layer {i} weight"
        assert torch.equal(layer.bias, twin.params[str(2 * i), "bias"]), f"layer {i} bias"


def test_a_network_without_batch_dims_and_hidden_and_head_agree():
    net = AgentMLP(OBS_DIM, OUT, N_AGENTS, share_params=False, num_cells=16)
    obs = torch.randn(N_AGENTS, OBS_DIM)  # no [*B]
    hidden, weight, bias = net.hidden_and_head(obs)
    assert hidden.shape == (N_AGENTS, 16) and weight.shape == (N_AGENTS, OUT, 16)
    expected = torch.einsum("nh,noh->no", hidden, weight) + bias
    torch.testing.assert_close(net(obs), expected)


def test_legacy_state_dicts_are_converted_or_refused_with_the_way_out():
    net = AgentMLP(OBS_DIM, OUT, N_AGENTS, share_params=False, num_cells=16)
    twin = _torchrl_twin(net, False, [16, 16])
    legacy = {f"mlp.{k}": v for k, v in twin.state_dict().items()}  # the previous AgentMLP's
    with pytest.raises(RuntimeError, match=r"MultiAgentMLP layout.*convert_legacy_state_dict"):
        net.load_state_dict(legacy)
    converted = convert_legacy_state_dict(legacy)
    assert sorted(converted) == sorted(net.state_dict()), "the converted keys are not AgentMLP's"
    assert convert_legacy_state_dict(converted) == converted, "a current state_dict changed"
    net.load_state_dict(converted)
    assert torch.equal(net.layers[2].bias, twin.params["4", "bias"])
    wrapped = {"loss.value_network_params.module.0.module.mlp.params.2.weight": torch.zeros(1)}
    assert list(convert_legacy_state_dict(wrapped)) == [
        "loss.value_network_params.module.0.module.layers.1.weight"
    ], "a nested AgentMLP's prefix is lost"


def _reference_forward(net: AgentMLP, obs: torch.Tensor) -> torch.Tensor:
    """``net``'s function written per agent with torch's own layers: each hidden layer's features
    through ``F.layer_norm`` (no affine), then a ReLU."""
    outs = []
    for k in range(N_AGENTS):
        h = obs[:, k]
        if net.agent_index:
            h = torch.cat([h, net.one_hot[k].expand(obs.shape[0], -1)], -1)
        for i, layer in enumerate(net.layers):
            w, b = layer.weight, layer.bias
            h = torch.nn.functional.linear(h, *((w, b) if net.share_params else (w[k], b[k])))
            if i < len(net.layers) - 1:
                h = torch.relu(torch.nn.functional.layer_norm(h, h.shape[-1:]))
        outs.append(h)
    return torch.stack(outs, 1)


@pytest.mark.parametrize("share_params", [True, False], ids=["shared", "per_agent"])
def test_layer_norm_is_torchs_layer_norm_before_each_hidden_relu(share_params):
    torch.manual_seed(5)
    options = {"share_params": share_params, "num_cells": [16, 8]}
    net = AgentMLP(OBS_DIM, OUT, N_AGENTS, layer_norm=True, **options)
    plain = AgentMLP(OBS_DIM, OUT, N_AGENTS, **options)
    plain.load_state_dict(net.state_dict())  # no new parameters: the same layout loads
    obs = torch.randn(7, N_AGENTS, OBS_DIM)
    weights = torch.randn(7, N_AGENTS, OUT)
    ours, theirs = net(obs), _reference_forward(net, obs)
    torch.testing.assert_close(ours, theirs)
    assert not torch.allclose(ours, plain(obs)), "layer_norm=True computed the plain network"
    grads = []
    for out in (ours, theirs):
        net.zero_grad()
        (out * weights).sum().backward()
        grads.append([p.grad.clone() for p in net.parameters()])
    for (name, _), g_ours, g_theirs in zip(net.named_parameters(), *grads, strict=True):
        torch.testing.assert_close(g_ours, g_theirs, msg=f"{name}'s gradient")


def test_layer_norm_with_another_activation_is_refused():
    with pytest.raises(ValueError, match=r"layer_norm=True .*activation_class=.*Tanh"):
        AgentMLP(OBS_DIM, OUT, N_AGENTS, layer_norm=True, activation_class=torch.nn.Tanh)


@pytest.mark.parametrize("share_params", [True, False], ids=["shared", "per_agent"])
def test_layer_norm_hidden_and_head_give_the_forward(share_params):
    net = AgentMLP(OBS_DIM, OUT, N_AGENTS, share_params=share_params, num_cells=16, layer_norm=True)
    obs = torch.randn(3, N_AGENTS, OBS_DIM)
    hidden, weight, bias = net.hidden_and_head(obs)
    head = (
        (hidden @ weight.T + bias)
        if share_params
        else (torch.einsum("bnh,noh->bno", hidden, weight) + bias)
    )
    torch.testing.assert_close(net(obs), head)
