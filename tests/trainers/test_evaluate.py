"""Evaluating a checkpoint in another env: ``env.*``/``reward.*`` overrides of its saved config."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from marl_manip.cli import main
from marl_manip.trainers.config import ConfigError
from marl_manip.trainers.evaluate import evaluate_checkpoint, load_trained


def test_env_override_reaches_the_evaluated_env(tiny_trained_run):
    ckpt = tiny_trained_run["checkpoint"]
    kinematic = evaluate_checkpoint(ckpt, episodes=4, seed=3)
    dynamic = evaluate_checkpoint(ckpt, episodes=4, seed=3, overrides=["env.dynamics=dynamic"])
    assert (kinematic["dynamics"], dynamic["dynamics"]) == ("kinematic", "dynamic")
    assert dynamic["overrides"] == ["env.dynamics=dynamic"]
    # the same policy and episodes, another world: the returns differ
    assert dynamic["system_return"] != pytest.approx(kinematic["system_return"], rel=1e-6)
    cfg, _ = load_trained(ckpt, ["env.horizon=7", "reward.kappa=0.3"])
    assert (cfg.env.horizon, cfg.reward.kappa, cfg.algo.hidden) == (7, 0.3, [32, 32])


@pytest.mark.parametrize(
    "override,needle",
    [
        ("algo.hidden=[8]", "cannot override 'algo.hidden=[8]' when evaluating a checkpoint"),
        ("env.dynamcs=dynamic", "unknown config key 'env.dynamcs' (did you mean 'env.dynamics'?)"),
        ("env.dynamics=fluid", "unknown dynamics 'fluid'; expected one of"),
        ("env.target=random", "does not fit this run's networks"),  # the observation grows
    ],
)
def test_bad_overrides_fail_in_one_line(tiny_trained_run, override, needle):
    with pytest.raises(ConfigError) as err:
        load_trained(tiny_trained_run["checkpoint"], [override])
    assert needle in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_cli_eval_takes_a_run_directory_and_env_overrides(tiny_trained_run, capsys):
    code = main(["eval", tiny_trained_run["run_dir"], "episodes=2", "env.dynamics=dynamic"])
    result = json.loads(capsys.readouterr().out)
    assert code == 0 and result["dynamics"] == "dynamic" and result["episodes"] == 2
    assert result["checkpoint"].endswith("checkpoint.pt")


def test_exported_policy_acts_as_the_checkpoint_without_the_replay(tiny_trained_run, tmp_path):
    from marl_manip.trainers.checkpoint import load_checkpoint
    from marl_manip.trainers.config import load_config
    from marl_manip.trainers.evaluate import export_policy
    from marl_manip.trainers.weights import network_weights

    from .conftest import TINY

    out = export_policy(tiny_trained_run["run_dir"], tmp_path / "shared.pt")
    exported, full = load_checkpoint(out), load_checkpoint(tiny_trained_run["checkpoint"])
    assert {"replay", "optimizer", "rng", "collection"}.isdisjoint(exported)
    assert exported["loss"].keys() == network_weights(full["loss"]).keys()
    assert out.stat().st_size < Path(tiny_trained_run["checkpoint"]).stat().st_size / 2
    a = evaluate_checkpoint(out, episodes=4, seed=5)
    b = evaluate_checkpoint(tiny_trained_run["checkpoint"], episodes=4, seed=5)
    assert (a["success_ratio"], a["system_return"]) == (b["success_ratio"], b["system_return"])
    cfg = load_config([*TINY, f"run_dir={tmp_path / 'tuned'}", f"init_from={out}", "episodes=1"])
    from marl_manip.trainers.train import train

    assert train(cfg)["init_from"] == str(out)
    with pytest.raises(ValueError, match="would overwrite the checkpoint"):
        export_policy(tiny_trained_run["checkpoint"], tiny_trained_run["checkpoint"])
