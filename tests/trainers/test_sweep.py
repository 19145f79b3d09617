"""Sweeps: the grid, config validation, one run directory per run, finished runs skipped."""

from __future__ import annotations

import pytest

from marl_manip.trainers.config import ConfigError
from marl_manip.trainers.plotting import aggregate_curves, find_runs
from marl_manip.trainers.sweep import SweepConfig, load_sweep, run_sweep, sweep_runs

from .conftest import TINY


def test_paper_sweep_is_the_papers_grid():
    cfg = load_sweep("paper")
    runs = sweep_runs(cfg)
    grid = {(r.algo, r.reward) for r in runs}
    assert grid == {
        ("da_rl", "rs1"),
        ("da_rl", "rs2"),
        ("gt_rl", "rs1"),
        ("gt_rl", "rs2"),
        ("central_dqn", "rs1"),
        ("vdn", "rs1"),
        ("qmix", "rs1"),
    }
    assert len(runs) == 7 * 10 and "episodes=8000" in cfg.overrides
    assert len({r.run_dir for r in runs}) == len(runs), "two runs share a directory"


def test_paper_dynamic_sweep_is_the_papers_grid_in_physics():
    from marl_manip.trainers.config import load_config
    from marl_manip.trainers.sweep import check_sweep

    cfg = load_sweep("paper_dynamic")
    runs = sweep_runs(cfg)
    assert {(r.algo, r.reward) for r in runs} == {
        (a, r) for a in ("da_rl", "gt_rl") for r in ("rs1", "rs2")
    }
    assert sorted({r.seed for r in runs}) == [0, 1, 2, 3, 4] and len(runs) == 4 * 5
    check_sweep(cfg)  # every run's config composes
    train = load_config(runs[0].train_overrides(cfg.overrides))
    assert (train.env.name, train.env.dynamics, train.env.observation) == (
        "sawyer2_dynamic",
        "dynamic",
        "servo",
    )
    assert train.episodes == 8000 and train.resume


def test_unknown_sweep_key_fails_naming_it():
    with pytest.raises(
        ConfigError, match="unknown config key 'seedz' \\(did you mean 'seeds'\\?\\)"
    ):
        load_sweep("default", ["seedz=[1]"])


def test_unknown_sweep_config_lists_the_available_ones():
    with pytest.raises(FileNotFoundError, match="paper"):
        load_sweep("nope")


def test_sweep_runs_each_combination_once_and_skips_finished(tmp_path):
    cfg = SweepConfig(
        algos=["da_rl"],
        rewards=["rs1", "rs2"],
        seeds=[0],
        overrides=[*TINY, "episodes=6"],
        runs_dir=str(tmp_path),
    )
    results = run_sweep(cfg)
    assert [r["returncode"] for r in results] == [0, 0], results
    assert all((run.run_dir / "summary.json").is_file() for run in sweep_runs(cfg))
    assert run_sweep(cfg) == [], "finished runs were started again"
    curves = aggregate_curves(find_runs(tmp_path))
    assert set(curves) == {"da_rl/rs1", "da_rl/rs2"} and all(
        c["seeds"] == 1 for c in curves.values()
    )
