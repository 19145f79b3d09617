"""PolyakUpdate moves the target parameters as TorchRL's SoftUpdate does, to the bit, also after
the loss's parameters were replaced, and refuses targets in a graph as TorchRL does."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate

from marl_manip.losses import IndependentQLoss, NashQLoss, PolyakUpdate
from marl_manip.modules import AgentMLP, JointQNet

OBS_DIM, A, N_AGENTS = 5, 3, 2
OBS = ("agents", "observation")


def _loss(kind: str) -> IndependentQLoss | NashQLoss:
    torch.manual_seed(0)
    if kind == "independent":
        net = AgentMLP(OBS_DIM, A, N_AGENTS, share_params=False, num_cells=16)
        q = TensorDictModule(net, in_keys=[OBS], out_keys=[("agents", "action_value")])
        return IndependentQLoss(q)
    net = JointQNet(OBS_DIM, A, N_AGENTS, num_cells=16)
    q = TensorDictModule(net, in_keys=[OBS], out_keys=[("agents", "joint_action_value")])
    return NashQLoss(q)


def _move_online(loss, step: int) -> None:
    g = torch.Generator().manual_seed(step)
    with torch.no_grad():
        for p in loss.parameters():
            p.add_(torch.randn(p.shape, generator=g))


def _targets(loss) -> list[torch.Tensor]:
    return [t.clone() for t in loss.target_value_network_params.values(True, True)]


@pytest.mark.parametrize("kind", ["independent", "nash"])
@pytest.mark.parametrize("tau", [0.01, 0.3])
def test_the_targets_are_torchrls_soft_update_bit_for_bit(kind, tau):
    ours, theirs = _loss(kind), _loss(kind)
    updaters = PolyakUpdate(ours, tau=tau), SoftUpdate(theirs, tau=tau)
    before = _targets(ours)
    for step in range(5):
        for loss, updater in zip((ours, theirs), updaters, strict=True):
            _move_online(loss, step)
            updater.step()
    after, reference = _targets(ours), _targets(theirs)
    moved = [not torch.equal(a, b) for a, b in zip(after, before, strict=True)]
    assert sum(moved) >= 2, "the target parameters did not move"  # weights and biases
    assert all(torch.equal(a, b) for a, b in zip(after, reference, strict=True)), (
        "PolyakUpdate's targets differ from TorchRL's SoftUpdate's"
    )


def test_a_loss_with_replaced_parameters_is_still_updated():
    loss = _loss("independent")
    updater = PolyakUpdate(loss, tau=0.5)
    loss.to(torch.float64)  # new tensors for the online and the target parameters
    _move_online(loss, 0)
    online = [p.detach().clone() for p in loss.value_network_params.values(True, True)]
    before = _targets(loss)
    updater.step()
    for target, old, new in zip(_targets(loss), before, online, strict=True):
        assert target.dtype == torch.float64
        if new.is_floating_point() and not torch.equal(old, new):  # not a fixed buffer
            torch.testing.assert_close(target, 0.5 * (old + new))


def test_a_target_in_a_graph_is_refused():
    loss = _loss("independent")
    updater = PolyakUpdate(loss, tau=0.5)
    weight = ("module", "0", "module", "layers", "0", "weight")
    loss.target_value_network_params[weight].requires_grad_(True)
    with pytest.raises(RuntimeError, match="part of a graph"):
        updater.step()
