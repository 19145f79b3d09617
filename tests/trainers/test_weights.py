"""``init_from``: a run starts from another run's network and target weights, and nothing else."""

from __future__ import annotations

import re

import pytest
import torch
from tensordict import TensorDict

from marl_manip.envs import CooperativeCarryEnv
from marl_manip.trainers.algorithms import build_algorithm
from marl_manip.trainers.checkpoint import load_checkpoint
from marl_manip.trainers.config import ConfigError, load_config
from marl_manip.trainers.evaluate import evaluate_checkpoint
from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import train
from marl_manip.trainers.weights import init_weights, network_weights

from .conftest import TINY


@pytest.fixture
def source(tiny_trained_run):
    """A finished tiny DA-RL run (its online and target weights differ: soft updates)."""
    return tiny_trained_run


def _built(overrides: list[str]):
    cfg = load_config([*TINY, *overrides])
    env = CooperativeCarryEnv(num_envs=1, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    return cfg, env, alg


def test_init_weights_copies_online_and_target_weights_only(source):
    state = load_checkpoint(source["checkpoint"])
    cfg, env, alg = _built(["algo.gamma=0.5", "algo.eps_start=0.9"])
    copied = init_weights(alg.loss, state, cfg, origin=source["checkpoint"])
    own = alg.loss.state_dict()
    saved = state["loss"]
    assert any(k.startswith("target_") for k in copied) and any(
        k.startswith("value_network_params") for k in copied
    )
    for key in copied:
        assert torch.equal(own[key], saved[key]), key
    # online and target really are different tensors in the source, so both were copied
    first_layer = next(k for k in copied if k.startswith("value_") and k.endswith("0.weight"))
    assert not torch.equal(saved[first_layer], saved[f"target_{first_layer}"])
    # the new run's settings and exploration state stay its own
    assert float(own["_value_estimator.gamma"]) == 0.5
    assert float(alg.exploration.eps) == pytest.approx(0.9)
    # the acting policy shares the loaded parameters: it computes the source policy's Q values
    _, _, trained = _built([])
    trained.loss.load_state_dict(saved)
    obs = torch.randn(5, env.n_agents, env.observation_spec["agents", "observation"].shape[-1])
    q_new = alg.policy[0](TensorDict({("agents", "observation"): obs}, [5]))
    q_src = trained.policy[0](TensorDict({("agents", "observation"): obs}, [5]))
    assert torch.equal(q_new["agents", "action_value"], q_src["agents", "action_value"])
    env.close()


def test_a_network_of_other_widths_fails_in_one_line_naming_the_setting(source):
    cfg, env, alg = _built(["algo.hidden=[16]"])
    with pytest.raises(ConfigError) as err:
        init_weights(alg.loss, load_checkpoint(source["checkpoint"]), cfg, source["checkpoint"])
    message = str(err.value)
    assert "\n" not in message and "does not fit this run's networks" in message
    # DA-RL: one network per robot, so the shapes start with the robot axis (2)
    assert re.search(
        r"e\.g\. value_network_params\.\S+ is \[2, 32\] there, \[2, 16\] here", message
    )
    assert "algo.hidden=[32, 32] -> [16]" in message
    env.close()


def test_another_algorithm_fails_naming_it(source):
    cfg, env, alg = _built(["algo=gt_rl"])
    with pytest.raises(ConfigError, match="algo.name='da_rl' -> 'gt_rl'"):
        init_weights(alg.loss, load_checkpoint(source["checkpoint"]), cfg, source["checkpoint"])
    assert network_weights(alg.loss.state_dict())  # gt_rl has weights of its own, under other keys
    env.close()


def test_a_network_with_layer_norm_refuses_weights_trained_without_it(source):
    """Same shapes, another function: a checkpoint whose config predates ``algo.layer_norm`` (the
    key removed) ran without it, as one that says false did."""
    state = load_checkpoint(source["checkpoint"])
    cfg, env, alg = _built(["algo.layer_norm=true"])
    for saved in (
        state["config"],
        {
            **state["config"],
            "algo": {k: v for k, v in state["config"]["algo"].items() if k != "layer_norm"},
        },
    ):
        with pytest.raises(ConfigError, match=r"algo\.layer_norm=False, this run has .*=True"):
            init_weights(alg.loss, {**state, "config": saved}, cfg, source["checkpoint"])
    env.close()


def test_training_with_init_from_starts_from_the_source_policy(source, tmp_path):
    """The new run's first greedy evaluation (before any update, on the eval env's first episodes)
    is the source checkpoint's greedy return on those episodes; a fresh run's first one is not."""
    cfg = load_config([*TINY, f"run_dir={tmp_path / 'tuned'}", f"init_from={source['checkpoint']}"])
    expected = evaluate_checkpoint(
        source["checkpoint"], episodes=cfg.eval_episodes, seed=cfg.seed + 99_991
    )["system_return"]
    summary = train(cfg)
    first = read_csv(tmp_path / "tuned" / "eval.csv")[0]
    assert first["episode"] == 0 and summary["init_from"] == source["checkpoint"]
    assert first["system_return"] == pytest.approx(expected, rel=1e-6)
    fresh = read_csv(f"{source['run_dir']}/eval.csv")[0]
    assert fresh["system_return"] != pytest.approx(expected, rel=1e-6)
    # counters start at 0 (copied ones would make this budget already spent: no updates)
    assert summary["updates"] > 0 and summary["episodes"] >= 12
