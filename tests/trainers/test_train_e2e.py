"""End-to-end training runs of every algorithm with the sync and multiprocess collectors."""

from __future__ import annotations

import json

import pytest
import torch

from marl_manip.trainers.checkpoint import load_checkpoint
from marl_manip.trainers.config import ALGOS, load_config
from marl_manip.trainers.plotting import plot_runs
from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import BatchInfo, train

from .conftest import TINY


def _check_run(summary: dict, cfg) -> None:
    run = summary["run_dir"]
    episodes = read_csv(f"{run}/episodes.csv")
    assert summary["episodes"] >= cfg.episodes and not summary["interrupted"]
    assert [r["episode"] for r in episodes] == list(range(1, summary["episodes"] + 1))
    assert all(1 <= r["length"] <= cfg.env.horizon for r in episodes)
    assert summary["updates"] > 0, "no gradient update happened"
    evals = read_csv(f"{run}/eval.csv")
    assert evals[0]["episode"] == 0 and evals[-1]["episode"] == summary["episodes"]
    assert all(0.0 <= r["success_ratio"] <= 1.0 for r in evals)
    state = load_checkpoint(summary["checkpoint"])
    assert state["counters"]["episodes"] == summary["episodes"]
    assert state["counters"]["frames"] == summary["frames"]
    assert "replay" in state
    assert json.loads(open(f"{run}/summary.json").read())["episodes"] == summary["episodes"]
    _check_best(summary, evals)


def _check_best(summary: dict, evals: list[dict]) -> None:
    """best.pt is the policy of the first evaluation at the run's best success ratio."""
    best_ratio = max(r["success_ratio"] for r in evals)
    first_best = next(r for r in evals if r["success_ratio"] == best_ratio)
    best = load_checkpoint(summary["best_checkpoint"])
    assert best["eval"]["episode"] == first_best["episode"] == summary["best_episode"]
    assert best["eval"]["success_ratio"] == best_ratio == summary["best_success"]
    assert best["counters"]["episodes"] == first_best["episode"]
    assert "replay" not in best and "optimizer" not in best


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algo_trains_with_the_sync_collector(algo, tiny_run):
    _check_run(tiny_run(algo), load_config([*TINY, f"algo={algo}"]))


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algo_trains_with_the_multiprocess_collector(algo, tiny_overrides):
    """Each algorithm's policy acts in a worker process and takes its weights from the trainer;
    the default algorithm's run has two workers, the others one each (a worker process is
    seconds of imports; what a second worker adds is the algorithm's no more than DA-RL's)."""
    workers = 2 if algo == "da_rl" else 1
    cfg = load_config(
        tiny_overrides(f"algo={algo}", "collector=multiprocess", f"collector.num_workers={workers}")
    )
    summary = train(cfg)
    _check_run(summary, cfg)


def test_training_changes_the_weights_and_the_target_follows(tiny_overrides):
    cfg = load_config(tiny_overrides("algo.target_update=hard", "algo.target_update_interval=1"))
    summary = train(cfg)
    state = load_checkpoint(summary["checkpoint"])["loss"]
    online = {k: v for k, v in state.items() if k.startswith("value_network_params")}
    target = {
        k.replace("target_", "", 1): v
        for k, v in state.items()
        if k.startswith("target_value_network_params")
    }
    assert online and set(online) == set(target)
    # With a hard copy after every update, the target equals the online network at the end.
    assert all(torch.equal(online[k], target[k]) for k in online)


def test_plot_writes_images_from_a_real_run(tiny_trained_run, tmp_path):
    paths = plot_runs(tiny_trained_run["run_dir"], tmp_path / "plots")
    for path in paths.values():
        assert path.stat().st_size > 5_000, f"{path} is (nearly) empty"


@pytest.mark.xdist_group("ray")
def test_da_rl_trains_with_the_ray_collector(tiny_overrides):
    cfg = load_config(tiny_overrides("collector=ray", "collector.num_workers=2"))
    summary = train(cfg)
    _check_run(summary, cfg)


def test_same_seed_same_numbers(tiny_trained_run, tmp_path):
    """The shared run (seed 0) was trained earlier in this process: what ran in between does not
    change the numbers either."""

    def run(seed: int) -> list[dict]:
        summary = train(load_config([*TINY, f"run_dir={tmp_path / str(seed)}", f"seed={seed}"]))
        return read_csv(f"{summary['run_dir']}/episodes.csv")

    first = read_csv(f"{tiny_trained_run['run_dir']}/episodes.csv")
    assert run(0) == first, "same seed and config gave different episodes"
    assert run(6) != first, "the seed had no effect"


def test_replay_holds_transitions_not_the_acting_q_values(tiny_run):
    stored = set(load_checkpoint(tiny_run("gt_rl")["checkpoint"])["replay"]["_storage"]["_storage"])
    assert {"agents.action", "agents.observation", "next.agents.reward", "next.done"} <= stored
    assert not stored & {"agents.joint_action_value", "agents.nash_strategy"}, sorted(stored)


def test_on_batch_sees_every_batch_after_its_updates(tiny_overrides):
    seen = []

    def on_batch(info: BatchInfo) -> None:
        seen.append((info.counters, len(info.replay), info.epsilon, info.learning_rate))
        info.counters["frames"] = -1  # a copy: the run's own counters stay as they are

    overrides = ("algo.lr_end=0.0001", "algo.eps_anneal_frames=200", "algo.lr_anneal_frames=200")
    cfg = load_config(tiny_overrides(*overrides))
    summary = train(cfg, on_batch=on_batch)
    assert [c["batches"] for c, *_ in seen] == list(range(1, len(seen) + 1))
    last, replay_size, epsilon, lr = seen[-1]
    assert last["episodes"] == summary["episodes"] and last["updates"] == summary["updates"]
    assert replay_size == summary["frames"] == len(seen) * cfg.collector.frames_per_batch
    # each call comes after its batch's updates (utd per batch once the buffer fills a minibatch)
    assert [c["updates"] for c, *_ in seen] == [cfg.algo.utd * b for b in range(1, len(seen) + 1)]
    assert (epsilon, lr) == (pytest.approx(cfg.algo.eps_end), pytest.approx(1e-4)), (epsilon, lr)
    assert seen[0][2] < cfg.algo.eps_start, "epsilon is the one after the batch's anneal step"
