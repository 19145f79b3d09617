"""wandb runs a dashboard can sort: named, grouped, tagged, one history row per step, resumed under
the same id, and the host's ``WANDB_MODE`` left as the user set it. Each test reads the offline
run's ``.wandb`` file back (:mod:`tests.trainers.wandb_records`)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from marl_manip.trainers.config import ConfigError, load_config
from marl_manip.trainers.run_logger import RunLogger
from marl_manip.trainers.sweep import load_sweep, sweep_runs
from marl_manip.trainers.train import train

from .conftest import TINY
from .wandb_records import read_offline_run

FRAMES_PER_BATCH = 40  # TINY's collector.frames_per_batch
RUN_TAGS = ["algo=da_rl", "reward=rs1", "env=planar2", "n_agents=2", "dynamics=kinematic"]


# The module's offline wandb runs, one after another in one test process.
pytestmark = pytest.mark.xdist_group("wandb")


def _offline_runs(run_dir: Path) -> list[Path]:
    return sorted(Path(run_dir).glob("wandb/offline-run-*"))


def _row_step(row: dict) -> int:
    """The frame count of a history row (every prefix in it carries the same ``<prefix>/step``)."""
    (step,) = {v for k, v in row.items() if k.endswith("/step")}
    return step


def test_a_run_is_named_grouped_tagged_logged_once_per_step_and_resumed(
    tiny_overrides, monkeypatch
):
    monkeypatch.delenv("WANDB_MODE", raising=False)  # the config's offline default
    monkeypatch.delenv("WANDB_SILENT", raising=False)
    overrides = ["logger=wandb", "logger.video=true"]
    first = train(load_config(tiny_overrides(*overrides, "episodes=6")))
    assert "WANDB_MODE" not in os.environ and "WANDB_SILENT" not in os.environ, (
        "the run wrote wandb's settings into os.environ"
    )
    (run_dir,) = _offline_runs(first["run_dir"])
    run = read_offline_run(run_dir)
    assert run.name == f"da_rl_rs1_planar2_s0_{run.run_id}" and len(run.run_id) == 8, run.name
    assert (run.group, run.job_type) == ("planar2", "da_rl")
    assert run.tags == RUN_TAGS

    # One row per logging step: the evaluation at frame 0, then one per batch, in which the
    # evaluation and the video of the same frame count join the batch's metrics.
    batches = first["frames"] // FRAMES_PER_BATCH
    assert [row["_step"] for row in run.history] == list(range(batches + 1)), (
        f"{len(run.history)} history rows for {batches} batches"
    )
    assert [_row_step(row) for row in run.history] == [
        FRAMES_PER_BATCH * b for b in range(batches + 1)
    ]
    last = run.history[-1]
    assert {"charts/epsilon", "eval/success_ratio", "eval/video"} <= set(last), sorted(last)
    assert last["eval/video"]["_type"] == "video-file", last["eval/video"]
    assert "eval/video" not in {k for row in run.history[:-1] for k in row}

    second = train(load_config(tiny_overrides(*overrides, "episodes=12", "resume=true")))
    resumed = read_offline_run(next(d for d in _offline_runs(second["run_dir"]) if d != run_dir))
    assert (resumed.run_id, resumed.name, resumed.group) == (run.run_id, run.name, run.group), (
        "the resumed run is another wandb run"
    )
    assert _row_step(resumed.history[0]) == first["frames"] + FRAMES_PER_BATCH


def test_group_tags_and_init_arguments_come_from_the_config(tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)
    cfg = load_config(
        [
            *TINY,
            "logger=wandb",
            "logger.wandb_group=my_study",
            "logger.wandb_tags=[baseline]",
            "+logger.wandb_kwargs.notes=first try",
        ]
    )
    logger = RunLogger(cfg, tmp_path, n_agents=2)
    logger.log_scalars({"charts/epsilon": 1.0}, step=40)
    logger.log_eval({"episode": 4, "frames": 40, "success_ratio": 0.5, "system_return": -1.0})
    logger.log_scalars({"charts/epsilon": 0.9}, step=80)
    logger.close()
    (run_dir,) = _offline_runs(tmp_path)
    run = read_offline_run(run_dir)
    assert (run.group, run.tags, run.notes) == ("my_study", [*RUN_TAGS, "baseline"], "first try")
    assert [(_row_step(r), "eval/success_ratio" in r) for r in run.history] == [
        (40, True),
        (80, False),
    ], run.history


def test_the_wandb_mode_the_user_set_wins(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "disabled")
    cfg = load_config([*TINY, "logger=wandb", "logger.wandb_mode=offline"])
    logger = RunLogger(cfg, tmp_path, n_agents=2)
    logger.log_scalars({"charts/epsilon": 1.0}, step=40)
    logger.close()
    assert os.environ["WANDB_MODE"] == "disabled"
    assert not list(tmp_path.glob("wandb/*run-*")), "WANDB_MODE=disabled still wrote a run"


def test_a_sweeps_runs_share_the_sweeps_group():
    for name, expected in (([], "default"), (["name=ablation_a"], "ablation_a")):
        runs = sweep_runs(load_sweep("default", name))
        groups = {load_config(run.train_overrides([])).logger.wandb_group for run in runs[:2]}
        assert groups == {expected}, groups


def test_wandb_init_arguments_the_run_sets_are_refused():
    with pytest.raises(ConfigError, match=r"logger.wandb_kwargs=\{'id': 'x'\} is invalid"):
        load_config(["+logger.wandb_kwargs.id=x"])
