"""Figure statistics: the interquartile mean, its bootstrap interval, Figure 3's curve."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import trim_mean

from marl_manip.trainers.plotting import iqm, iqm_ci95, plot_figure, success_curve


@pytest.mark.parametrize("n", [1, 4, 5, 10, 13])
def test_iqm_is_the_quarter_trimmed_mean_per_column(n):
    values = np.random.default_rng(n).random((n, 3))
    np.testing.assert_allclose(iqm(values), trim_mean(values, 0.25, axis=0), atol=1e-12)


def test_iqm_interval_brackets_the_estimate_is_seeded_and_per_column():
    values = np.array([0.0, 0.6, 0.9, 0.95, 1.0, 1.0, 1.0, 1.0, 0.2, 0.97])
    estimate, low, high = iqm_ci95(values)
    assert low <= estimate <= high and low < high
    assert iqm_ci95(values) == (estimate, low, high)
    assert iqm_ci95(np.ones(10)) == (1.0, 1.0, 1.0)
    # Columns are bootstrapped together (the same resampled seeds), each as it would be alone.
    both = iqm_ci95(np.stack([values, values[::-1]], axis=1))
    assert [float(x[0]) for x in both] == [estimate, low, high]
    with pytest.raises(ValueError, match="at least one value"):
        iqm_ci95(np.zeros((0, 3)))


def test_success_curve_is_the_iqm_of_the_seeds_on_their_union_of_episodes(tmp_path):
    # Four seeds; one collapses at episode 100. The IQM drops the collapsed seed and the best one.
    seeds = [
        [(0, 0.0), (50, 0.5), (100, 1.0), (150, 1.0)],
        [(0, 0.0), (50, 0.6), (100, 0.9), (150, 1.0)],
        [(0, 0.0), (60, 0.7), (100, 0.0), (160, 1.0)],
        [(0, 0.0), (50, 0.5), (100, 1.0), (150, 0.9)],
    ]
    curve = success_curve(seeds)
    assert curve["statistic"] == "iqm"
    assert curve["episode"] == [0.0, 50.0, 60.0, 100.0, 150.0]  # up to the shortest seed's last
    at_100 = curve["episode"].index(100.0)
    assert curve["center"][at_100] == pytest.approx(0.95)  # mean of 0.9 and 1.0
    assert all(
        lo <= c <= hi
        for lo, c, hi in zip(curve["low"], curve["center"], curve["high"], strict=True)
    )
    assert success_curve([[(0, 0.0)], [(0, 0.0), (50, 1.0)]]) is None
    path = plot_figure(
        {"da_rl": {"seeds": 4, "success_ratio": curve}}, "success_ratio", tmp_path / "f.png"
    )
    assert path.stat().st_size > 1000


def test_the_plots_and_log_readers_import_without_torch_or_the_envs():
    """``marl-manip plot`` and the benchmarks' readers of a run's logs need none of the training
    stack (seconds of imports)."""
    probe = (
        "import sys, marl_manip.trainers.plotting, marl_manip.trainers.run_logger; "
        "print(sorted(m for m in ('torch', 'torchrl', 'marl_manip.envs') if m in sys.modules))"
    )
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["[]"], f"imported {run.stdout.strip()}"
