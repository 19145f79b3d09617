"""The paper's figures from run directories: Figure 2 (learning curve) and Figure 3 (success ratio).

Runs are grouped by ``(algo, reward)`` (from each run's ``config.json``), against training
episodes:

- Figure 2: the sum of the agents' mean rewards per episode (``mean_system_reward``), smoothed per
  seed by a trailing window; the mean across seeds with a 95% Student-t interval.
- Figure 3: the greedy evaluation success ratio (``eval.csv``); the interquartile mean (IQM) across
  seeds with a 95% percentile-bootstrap interval (Agarwal et al., NeurIPS 2021: one task, so the
  stratified bootstrap is the plain one over seeds), which a single seed's collapse does not drag
  the way it drags a mean.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from marl_manip.trainers.run_logger import read_csv  # noqa: E402

__all__ = [
    "find_runs",
    "aggregate_curves",
    "success_curve",
    "plot_curves",
    "plot_figure",
    "plot_runs",
    "mean_ci95",
    "iqm",
    "iqm_ci95",
]

# Two-sided 97.5% quantiles of Student's t for 1..30 degrees of freedom (normal beyond).
_T975 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)
SMOOTHING_EPISODES = 50
BOOTSTRAP_RESAMPLES = 2000


def mean_ci95(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and 95% t-interval over axis 0 of ``values [seeds, points]`` (one seed: no width)."""
    n = values.shape[0]
    mean = values.mean(0)
    if n < 2:
        return mean, mean.copy(), mean.copy()
    t = _T975[n - 2] if n - 1 <= len(_T975) else 1.96
    half = t * values.std(0, ddof=1) / np.sqrt(n)
    return mean, mean - half, mean + half


def iqm(values: np.ndarray) -> np.ndarray:
    """Interquartile mean over axis 0 of ``values [seeds, ...]``: the mean of what is left after
    cutting ``floor(seeds / 4)`` values from each end (scipy's ``trim_mean(values, 0.25)``, as
    rliable computes it)."""
    values = np.sort(np.asarray(values, dtype=float), axis=0)
    cut = values.shape[0] // 4
    return values[cut : values.shape[0] - cut].mean(0)


def iqm_ci95(
    values: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IQM and its 95% percentile-bootstrap interval over axis 0 of ``values [seeds, ...]``
    (``resamples`` resamplings of the seeds, from a generator seeded with ``seed``)."""
    values = np.asarray(values, dtype=float)
    if values.shape[0] == 0:
        raise ValueError("iqm_ci95 needs at least one value along axis 0, got none")
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, values.shape[0], size=(resamples, values.shape[0]))
    stats = iqm(np.moveaxis(values[picks], 1, 0))  # [resamples, ...]
    low, high = np.percentile(stats, [2.5, 97.5], axis=0)
    return iqm(values), low, high


def find_runs(runs_dir: str | Path) -> list[Path]:
    """Run directories under ``runs_dir`` (itself included) that hold ``config.json`` and
    ``episodes.csv``."""
    root = Path(runs_dir)
    if not root.exists():
        raise FileNotFoundError(f"no runs directory {str(root)!r}")
    return sorted(
        p.parent for p in root.rglob("config.json") if (p.parent / "episodes.csv").is_file()
    )


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    if len(y) == 0:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def aggregate_curves(runs: list[Path], points: int = 200) -> dict[str, dict]:
    """Per ``"algo/reward"``: seeds, and for each figure the episode grid with mean/low/high."""
    groups: dict[str, list[Path]] = defaultdict(list)
    for run in runs:
        cfg = json.loads((run / "config.json").read_text())
        groups[f"{cfg['algo']['name']}/{cfg['reward']['name']}"].append(run)
    curves = {}
    for label, members in sorted(groups.items()):
        episodes = [read_csv(r / "episodes.csv") for r in members]
        evals = [read_csv(r / "eval.csv") for r in members]
        entry = {"seeds": len(members)}
        horizon = min((rows[-1]["episode"] for rows in episodes if rows), default=0)
        if horizon > 0:
            grid = np.linspace(1, horizon, min(points, int(horizon)))
            ys = np.stack(
                [
                    np.interp(
                        grid,
                        [r["episode"] for r in rows],
                        _smooth(
                            np.array([r["mean_system_reward"] for r in rows]), SMOOTHING_EPISODES
                        ),
                    )
                    for rows in episodes
                ]
            )
            entry["system_reward"] = _curve(grid, ys)
        if all(evals):
            curve = success_curve(
                [[(r["episode"], r["success_ratio"]) for r in rows] for rows in evals]
            )
            if curve is not None:
                entry["success_ratio"] = curve
        curves[label] = entry
    return curves


def success_curve(evaluations: list[list[tuple[float, float]]]) -> dict | None:
    """Figure 3's curve of several seeds' ``(episode, success ratio)`` evaluations: each seed's
    interpolated onto the union of their episodes up to the shortest seed's last, then the IQM and
    its 95% bootstrap interval at each; ``None`` where a seed has no evaluation past episode 0."""
    horizon = min((rows[-1][0] for rows in evaluations if rows), default=0)
    if not all(evaluations) or horizon <= 0:
        return None
    grid = np.unique(np.concatenate([[episode for episode, _ in rows] for rows in evaluations]))
    grid = grid[grid <= horizon]
    ys = np.stack([np.interp(grid, *zip(*rows, strict=True)) for rows in evaluations])
    return _curve(grid, ys, "iqm")


def _curve(grid: np.ndarray, ys: np.ndarray, statistic: str = "mean") -> dict:
    """``ys [seeds, points]`` at ``grid``: the ``statistic`` ("mean", with a t-interval, or "iqm",
    with a bootstrap one) and its 95% interval."""
    center, low, high = (mean_ci95 if statistic == "mean" else iqm_ci95)(ys)
    return {
        "statistic": statistic,
        "episode": grid.tolist(),
        "center": center.tolist(),
        "low": low.tolist(),
        "high": high.tolist(),
    }


FIGURES = {  # curve key -> (file name, y label)
    "system_reward": ("figure2_learning_curve.png", "sum of agents' mean reward"),
    "success_ratio": ("figure3_success_ratio.png", "success ratio (greedy eval)"),
}


def plot_figure(curves: dict[str, dict], key: str, path: str | Path, title: str = "") -> Path:
    """One figure of ``curves`` (:func:`aggregate_curves` output, or any ``{label: {"seeds": n,
    key: curve}}``): each label's ``key`` curve with its interval band, written to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for label, entry in curves.items():
        if key not in entry:
            continue
        c = entry[key]
        low, high = np.array(c["low"]), np.array(c["high"])
        if key == "success_ratio":  # a ratio's interval stays inside [0, 1]
            low, high = low.clip(0, 1), high.clip(0, 1)
        (line,) = ax.plot(
            c["episode"], c["center"], label=f"{label} ({c['statistic']} of {entry['seeds']} seeds)"
        )
        ax.fill_between(c["episode"], low, high, color=line.get_color(), alpha=0.15)
    ax.set_xlabel("episode")
    ax.set_ylabel(FIGURES[key][1])
    if key == "success_ratio":
        ax.set_ylim(-0.02, 1.02)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_curves(curves: dict[str, dict], out_dir: str | Path, prefix: str = "") -> dict[str, Path]:
    """Write ``{prefix}figure2_learning_curve.png`` and ``{prefix}figure3_success_ratio.png`` from
    :func:`aggregate_curves` output; returns their paths."""
    return {
        key: plot_figure(curves, key, Path(out_dir) / f"{prefix}{name}")
        for key, (name, _) in FIGURES.items()
    }


def plot_runs(runs_dir: str | Path, out_dir: str | Path | None = None) -> dict[str, Path]:
    """Figures 2 and 3 of every run under ``runs_dir`` (finished or not), written into ``out_dir``
    (default ``runs_dir``); returns their paths."""
    runs = find_runs(runs_dir)
    if not runs:
        raise FileNotFoundError(
            f"no finished or running runs (config.json + episodes.csv) under {str(runs_dir)!r}"
        )
    return plot_curves(aggregate_curves(runs), out_dir or runs_dir)
