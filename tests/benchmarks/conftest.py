"""A tiny finished GT-RL pairwise run (4 Sawyers) whose checkpoint the benchmark tests read."""

from __future__ import annotations

import pytest

from ..trainers.conftest import TINY


@pytest.fixture(scope="session")
def tiny_pairwise_run(tmp_path_factory):
    """The directory of the run, named as ``benchmarks/scaling.py`` names its cells' runs."""
    from marl_manip.trainers.config import load_config
    from marl_manip.trainers.train import train

    run = tmp_path_factory.mktemp("runs") / "gt_rl_pairwise_n4_s0_e8"
    tiny = [o for o in TINY if not o.startswith(("env=", "episodes=", "eval_every"))]
    train(
        load_config([*tiny, "algo=gt_rl", "env=sawyer4_kinematic", "episodes=8", f"run_dir={run}"])
    )
    return run
