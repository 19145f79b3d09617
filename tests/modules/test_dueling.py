"""DuelingHead and the trainer's dueling per-robot Q (algo.dueling)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.modules import AgentMLP, DuelingHead
from marl_manip.trainers.algorithms import build_algorithm, make_optimizer
from marl_manip.trainers.config import ConfigError, load_config


def test_q_is_the_value_plus_the_mean_centred_advantages():
    torch.manual_seed(0)
    out = torch.randn(5, 2, 1 + 7)
    q = DuelingHead()(out)
    value, adv = out[..., 0], out[..., 1:]
    assert q.shape == (5, 2, 7)
    torch.testing.assert_close(q.mean(-1), value)  # the advantages average to zero
    torch.testing.assert_close(q - value.unsqueeze(-1), adv - adv.mean(-1, keepdim=True))


def test_a_shifted_state_value_moves_every_action_alike_and_keeps_the_ranking():
    torch.manual_seed(1)
    out = torch.randn(64, 3, 1 + 15)
    shifted = out.clone()
    shifted[..., 0] += torch.randn(64, 3)
    head = DuelingHead()
    q, q_shifted = head(out), head(shifted)
    torch.testing.assert_close(q_shifted - q, (shifted - out)[..., :1].expand_as(q))
    assert torch.equal(q.argmax(-1), q_shifted.argmax(-1))


def test_both_streams_get_gradients_through_a_per_agent_network():
    torch.manual_seed(2)
    net = nn.Sequential(
        AgentMLP(6, 1 + 4, n_agents=2, num_cells=8, share_params=False), DuelingHead()
    )
    q = net(torch.randn(16, 2, 6))
    assert q.shape == (16, 2, 4)
    q[..., 0].sum().backward()  # one action's value: the value row and the advantage rows learn
    head_grad = net[0].layers[-1].weight.grad  # [n_agents, 1 + A, hidden]
    assert head_grad[:, 0].abs().sum() > 0 and head_grad[:, 1:].abs().sum() > 0


def test_too_few_outputs_are_refused_naming_the_shape():
    with pytest.raises(ValueError, match=r"\[\*B, 1 \+ A\] with A >= 1.*\(3, 1\)"):
        DuelingHead()(torch.zeros(3, 1))


def test_the_trainer_builds_a_dueling_da_rl_that_updates():
    cfg = load_config(["env=planar2", "algo.hidden=[16]", "algo.dueling=true"])
    env = CooperativeCarryEnv(num_envs=8, seed=0, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    assert isinstance(alg.loss.value_network.module[0].module[1], DuelingHead)
    data = env.rollout(6, alg.policy, break_when_any_done=False).reshape(-1)
    assert data["agents", "action_value"].shape == (48, env.n_agents, env.num_actions)
    optimizer = make_optimizer(alg.loss, cfg)
    before = [p.detach().clone() for p in alg.loss.parameters()]
    out = alg.loss(data)
    assert torch.isfinite(out["loss"])
    out["loss"].backward()
    optimizer.step()
    assert any(not torch.equal(a, b) for a, b in zip(before, alg.loss.parameters(), strict=True))
    env.close()


def test_dueling_is_refused_where_the_q_network_is_not_per_robot():
    with pytest.raises(ConfigError, match="algo.dueling"):
        load_config(["algo=gt_rl", "algo.dueling=true"])
