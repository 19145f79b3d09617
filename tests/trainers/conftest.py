"""A tiny training job: two planar arms, short episodes, small networks (seconds per run)."""

from __future__ import annotations

import pytest

TINY = [
    "env=planar2",
    "env.num_envs=4",
    "env.horizon=20",
    "collector.frames_per_batch=40",
    "collector.init_random_frames=40",
    "algo.batch_size=32",
    "algo.utd=2",
    "algo.hidden=[32,32]",
    "episodes=12",
    "eval_every_episodes=6",
    "eval_episodes=4",
    "checkpoint_every_episodes=6",
    "logger=csv",
    "logger.video=false",
    "progress=false",
]


@pytest.fixture
def tiny_overrides(tmp_path):
    def make(*extra: str) -> list[str]:
        return [*TINY, f"run_dir={tmp_path / 'run'}", *extra]

    return make


@pytest.fixture(scope="session")
def tiny_trained_run(tmp_path_factory) -> dict:
    """The summary of one finished tiny DA-RL run (its checkpoint, run directory), shared."""
    from marl_manip.trainers.config import load_config
    from marl_manip.trainers.train import train

    return train(load_config([*TINY, f"run_dir={tmp_path_factory.mktemp('trained') / 'run'}"]))
