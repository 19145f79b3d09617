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
def tiny_run(tmp_path_factory):
    """``tiny_run(algo)``: the summary of the finished tiny run of ``algo`` (its checkpoint, run
    directory), trained once per test process and shared: a test that changes the run copies it."""
    from marl_manip.trainers.config import load_config
    from marl_manip.trainers.train import train

    summaries: dict[str, dict] = {}

    def run(algo: str) -> dict:
        if algo not in summaries:
            run_dir = tmp_path_factory.mktemp(f"trained_{algo}") / "run"
            summaries[algo] = train(load_config([*TINY, f"algo={algo}", f"run_dir={run_dir}"]))
        return summaries[algo]

    return run


@pytest.fixture(scope="session")
def tiny_trained_run(tiny_run) -> dict:
    """The summary of the finished tiny DA-RL run, shared."""
    return tiny_run("da_rl")
