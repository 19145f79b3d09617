"""The group Q losses' networks: the target copy follows the target parameters, the Nash-Q
prediction at the taken joint action equals the whole table's, old state dicts are refused
with the way out, and a network that writes another key is named in a clear error."""

from __future__ import annotations

import re

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate

from marl_manip.losses import IndependentQLoss, NashQLoss, PairwiseNashQLoss
from marl_manip.modules import AgentMLP, JointQNet, PairwiseQNet
from marl_manip.modules.agent_mlp import convert_legacy_state_dict

B, N_AGENTS, OBS_DIM, A = 8, 2, 5, 3
OBS = ("agents", "observation")


def _batch(seed: int = 0) -> TensorDict:
    """``B`` random transitions of ``N_AGENTS`` agents (root done/terminated flags)."""
    g = torch.Generator().manual_seed(seed)

    def group(**entries) -> TensorDict:
        return TensorDict(entries, [B, N_AGENTS])

    def observation() -> torch.Tensor:
        return torch.randn(B, N_AGENTS, OBS_DIM, generator=g)

    now = group(observation=observation(), action=torch.randint(A, (B, N_AGENTS), generator=g))
    reward = torch.randn(B, N_AGENTS, 1, generator=g)
    flags = {"done": torch.zeros(B, 1, dtype=torch.bool)}
    flags["terminated"] = torch.rand(B, 1, generator=g) < 0.3
    after = TensorDict({"agents": group(observation=observation(), reward=reward), **flags}, [B])
    return TensorDict({"agents": now, "next": after}, [B])


def _independent(share_params: bool = False, **kwargs) -> IndependentQLoss:
    torch.manual_seed(0)
    net = AgentMLP(OBS_DIM, A, N_AGENTS, share_params=share_params, num_cells=16)
    q = TensorDictModule(net, in_keys=[OBS], out_keys=[("agents", "action_value")])
    loss = IndependentQLoss(q, **kwargs)
    loss.make_value_estimator(gamma=0.9)
    return loss


def _swapped_target_q(loss, data: TensorDict) -> torch.Tensor:
    """The target Q as TorchRL computes it: the target parameters swapped into the network."""
    td = data.get("next").clone(False)
    with loss.target_value_network_params.to_module(loss.value_network):
        loss.value_network.module[0](td)
    return td.get(("agents", "action_value"))


def _copy_target_q(loss, data: TensorDict) -> torch.Tensor:
    """The target Q as the loss computes it: its copy of the network on the target tensors."""
    return loss._q_network(target=True)(data.get("next").clone(False))["agents", "action_value"]


def _perturbed(loss) -> None:
    """Moves the online parameters, so that a soft update changes the target ones."""
    with torch.no_grad():
        for p in loss.parameters():
            p.add_(torch.randn_like(p))


def test_the_target_copy_follows_soft_updates_and_loaded_state():
    loss = _independent()
    data = _batch()
    updater = SoftUpdate(loss, tau=0.3)
    _perturbed(loss)
    updater.step()
    copy = loss._q_network(target=True)
    assert copy is not loss._q_network(target=False)
    reference = _swapped_target_q(loss, data)
    torch.testing.assert_close(
        copy(data.get("next").clone(False))["agents", "action_value"], reference
    )
    other = _independent()
    _perturbed(other)
    SoftUpdate(other, tau=1.0).step()  # its target = its (perturbed) online parameters
    loss.load_state_dict(other.state_dict())
    torch.testing.assert_close(_copy_target_q(loss, data), _swapped_target_q(other, data))


def test_a_dtype_move_rebinds_the_target_copy():
    loss = _independent(double_dqn=True)
    SoftUpdate(loss, tau=0.5)
    loss(_batch())  # binds the copy
    loss.to(torch.float64)
    data = _batch().apply(lambda x: x.double() if x.is_floating_point() else x)
    out = loss(data)
    assert out["loss"].dtype == torch.float64 and torch.isfinite(out["loss"])
    assert _copy_target_q(loss, data).dtype == torch.float64


@pytest.mark.parametrize("share_params", [True, False], ids=["shared", "per_agent"])
def test_the_loss_is_the_target_swapped_into_the_network(share_params):
    """The loss computes the TD target on the target parameters as TorchRL's swap would."""
    loss = _independent(share_params=share_params)
    SoftUpdate(loss, tau=0.3)
    _perturbed(loss)  # online and target now differ
    data = _batch()
    next_value = _swapped_target_q(loss, data).max(-1, keepdim=True).values
    reward, terminated = data["next", "agents", "reward"], data["next", "terminated"]
    target = reward + 0.9 * (~terminated).unsqueeze(-1) * next_value
    pred = loss._q_network(target=False)(data.clone(False))["agents", "action_value"]
    pred = pred.gather(-1, data["agents", "action"].unsqueeze(-1))
    expected = (pred - target).pow(2).mean(0).sum()
    torch.testing.assert_close(loss(data)["loss"], expected)


@pytest.mark.parametrize("share_params", [True, False], ids=["shared", "per_agent"])
def test_nash_q_predicts_from_the_taken_action_as_from_the_whole_table(share_params):
    torch.manual_seed(0)
    net = JointQNet(OBS_DIM, A, N_AGENTS, num_cells=16, share_params=share_params)
    q = TensorDictModule(net, in_keys=[OBS], out_keys=[("agents", "joint_action_value")])
    loss = NashQLoss(q)
    data = _batch()
    pred = loss._predicted_q(data.clone(False), data["agents", "action"], data["agents"].shape)
    (pred * torch.arange(1.0, N_AGENTS + 1).unsqueeze(-1)).sum().backward()
    grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    table = net(data["agents", "observation"]).flatten(-N_AGENTS)  # [B, N, A * A]
    a = data["agents", "action"]
    flat = (a[:, 0] * A + a[:, 1])[:, None, None].expand(B, N_AGENTS, 1)
    expected = table.gather(-1, flat)
    torch.testing.assert_close(pred, expected)
    (expected * torch.arange(1.0, N_AGENTS + 1).unsqueeze(-1)).sum().backward()
    for p, g in zip(net.parameters(), grads, strict=True):
        torch.testing.assert_close(p.grad, g)


def _legacy(state_dict: dict) -> dict:
    """``state_dict`` with its AgentMLP keys in the MultiAgentMLP-based layout."""
    return {
        re.sub(r"layers\.(\d+)\.", lambda m: f"mlp.params.{2 * int(m[1])}.", k): v
        for k, v in state_dict.items()
    }


def test_a_loss_refuses_a_legacy_state_dict_and_loads_it_converted():
    source, loss = _independent(), _independent()
    _perturbed(source)
    legacy = _legacy(source.state_dict())
    assert any(".mlp.params.4.bias" in k for k in legacy), "the test's legacy layout is wrong"
    with pytest.raises(RuntimeError, match=r"MultiAgentMLP layout.*convert_legacy_state_dict"):
        loss.load_state_dict(legacy)
    loss.load_state_dict(convert_legacy_state_dict(legacy))
    data = _batch()
    torch.testing.assert_close(loss(data.clone())["loss"], source(data.clone())["loss"])


def test_a_network_writing_another_key_is_named():
    torch.manual_seed(0)
    net = AgentMLP(OBS_DIM, A, N_AGENTS, num_cells=16)
    q = TensorDictModule(net, in_keys=[OBS], out_keys=[("agents", "q")])
    loss = IndependentQLoss(q)
    loss.make_value_estimator(gamma=0.9)
    with pytest.raises(KeyError) as err:
        loss(_batch())
    message = str(err.value)
    for part in ("('agents', 'action_value')", "per-agent Q values [*B, n_agents, A]", "'q')"):
        assert part in message, f"{part!r} missing from: {message}"


@pytest.mark.parametrize("double_nash", [False, True])
def test_nash_q_given_a_per_agent_network_says_what_it_expected(double_nash):
    torch.manual_seed(0)
    net = AgentMLP(OBS_DIM, A, N_AGENTS, num_cells=16)
    q = TensorDictModule(net, in_keys=[OBS], out_keys=[("agents", "action_value")])
    loss = NashQLoss(q, double_nash=double_nash)
    loss.make_value_estimator(gamma=0.9)
    with pytest.raises(KeyError) as err:
        loss(_batch())
    message = str(err.value)
    for part in (
        "NashQLoss",
        "('agents', 'joint_action_value')",
        "[*B, n_agents, A_1, ..., A_N]",
        "('agents', 'action_value')",
    ):
        assert part in message, f"{part!r} missing from: {message}"


def test_pairwise_nash_q_names_a_missing_pair_table():
    torch.manual_seed(0)
    net = PairwiseQNet(OBS_DIM, A, N_AGENTS, num_cells=16)
    q = TensorDictModule(net, in_keys=[OBS], out_keys=[("agents", "utility"), ("agents", "pq")])
    loss = PairwiseNashQLoss(q)
    loss.make_value_estimator(gamma=0.9)
    with pytest.raises(KeyError, match=r"pairwise payoff tables \[\*B, n_agents, n_agents, A, A\]"):
        loss(_batch())
