"""algo.acting_network and algo.eval_network: the collecting and the greedy policy act on the
online network, or on their own copy of the target."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.trainers.algorithms import build_algorithm
from marl_manip.trainers.config import ConfigError, load_config


def _built(algo: str, acting: str):
    cfg = load_config(
        [f"algo={algo}", "env=planar2", "algo.hidden=[16]", f"algo.acting_network={acting}"]
    )
    env = CooperativeCarryEnv(num_envs=8, seed=0, **cfg.carry_kwargs())
    return build_algorithm(cfg, env), env


def _greedy_q(alg, env, td):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        return alg.policy(td.clone())


@pytest.mark.parametrize("algo", ["da_rl", "gt_rl"])
def test_the_policy_acts_on_the_target_after_each_sync(algo):
    alg, env = _built(algo, "target")
    td = env.reset()
    online = alg.loss.value_network.module[0]
    assert alg.acting_q is not None and alg.policy[0] is alg.acting_q is not online
    # Online and target apart: the policy follows the target, and only after a sync.
    with torch.no_grad():
        for p in TensorDict.from_module(online).values(True, True):
            p.add_(torch.randn_like(p))
        for p in alg.loss.target_value_network_params.values(True, True):
            if p.is_floating_point():
                p.mul_(-1.5)
    before = TensorDict.from_module(alg.acting_q).clone()
    alg.sync_acting_network()
    after = TensorDict.from_module(alg.acting_q)
    target = alg.loss.target_value_network_params["module", "0"]
    assert (after == target.data).all() and not (after == before).all()
    key = alg.acting_q.out_keys[0]
    with torch.no_grad():
        acted = alg.acting_q(td.clone()).get(key)
        expected = alg.loss._q_network(target=True)(td.clone()).get(key)
        of_online = online(td.clone()).get(key)
    assert torch.equal(acted, expected) and not torch.equal(acted, of_online)
    # The optimiser's parameters are the loss's: the policy's copy is not trained.
    acting_ids = {id(p) for p in alg.acting_q.parameters()}
    assert not acting_ids & {id(p) for p in alg.loss.parameters()}
    env.close()


def test_the_online_default_shares_the_loss_network():
    alg, env = _built("da_rl", "online")
    assert alg.acting_q is None and alg.policy[0] is alg.loss.value_network.module[0]
    alg.sync_acting_network()  # a no-op
    env.close()


@pytest.mark.parametrize(
    "overrides", [["algo.acting_network=average"], ["algo=vdn", "algo.acting_network=target"]]
)
def test_bad_acting_network_is_refused_naming_the_key(overrides):
    with pytest.raises(ConfigError, match="algo.acting_network"):
        load_config(overrides)


@pytest.mark.parametrize("algo", ["da_rl", "gt_rl"])
def test_eval_network_target_evaluates_the_target_while_collection_acts_online(algo):
    cfg = load_config(
        [f"algo={algo}", "env=planar2", "algo.hidden=[16]", "algo.eval_network=target"]
    )
    env = CooperativeCarryEnv(num_envs=8, seed=0, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    online = alg.loss.value_network.module[0]
    assert alg.policy[0] is online and alg.greedy_policy[0] is alg.acting_q is not online
    assert not any(isinstance(m, EGreedyModule) for m in alg.greedy_policy.module)
    with torch.no_grad():
        for p in alg.loss.target_value_network_params.values(True, True):
            if p.is_floating_point():
                p.mul_(-1.5)
    alg.sync_acting_network()
    td = env.reset()
    key = alg.acting_q.out_keys[0]
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        greedy = alg.greedy_policy(td.clone())
        collecting = alg.policy(td.clone())
        of_target = alg.loss._q_network(target=True)(td.clone()).get(key)
    assert torch.equal(greedy.get(key), of_target)
    assert not torch.equal(collecting.get(key), of_target)
    assert torch.equal(collecting.get(key), online(td.clone()).get(key))
    env.close()


def test_the_online_default_evaluates_the_collecting_networks():
    alg, env = _built("da_rl", "online")
    assert alg.greedy_policy[0] is alg.policy[0] and alg.greedy_policy[1] is alg.policy[1]
    assert not any(isinstance(m, EGreedyModule) for m in alg.greedy_policy.module)
    env.close()


def test_bad_eval_network_is_refused_naming_the_key():
    with pytest.raises(ConfigError, match="algo.eval_network"):
        load_config(["algo=qmix", "algo.eval_network=target"])
