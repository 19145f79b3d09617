"""The paper's figures from run directories: Figure 2 (learning curve) and Figure 3 (success ratio).

Runs are grouped by ``(algo, reward)`` (from each run's ``config.json``); each curve is the mean
across seeds with a 95% Student-t interval, against training episodes.

- Figure 2: the sum of the agents' mean rewards per episode (``mean_system_reward``), smoothed per
  seed by a trailing window.
- Figure 3: the greedy evaluation success ratio (``eval.csv``).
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

__all__ = ["find_runs", "aggregate_curves", "plot_curves", "plot_runs", "mean_ci95"]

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


def mean_ci95(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and 95% t-interval over axis 0 of ``values [seeds, points]`` (one seed: no width)."""
    n = values.shape[0]
    mean = values.mean(0)
    if n < 2:
        return mean, mean.copy(), mean.copy()
    t = _T975[n - 2] if n - 1 <= len(_T975) else 1.96
    half = t * values.std(0, ddof=1) / np.sqrt(n)
    return mean, mean - half, mean + half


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
        eval_horizon = min((rows[-1]["episode"] for rows in evals if rows), default=0)
        if all(evals) and eval_horizon > 0:
            grid = np.unique(np.concatenate([[r["episode"] for r in rows] for rows in evals]))
            grid = grid[grid <= eval_horizon]
            ys = np.stack(
                [
                    np.interp(
                        grid, [r["episode"] for r in rows], [r["success_ratio"] for r in rows]
                    )
                    for rows in evals
                ]
            )
            entry["success_ratio"] = _curve(grid, ys)
        curves[label] = entry
    return curves


def _curve(grid: np.ndarray, ys: np.ndarray) -> dict[str, list[float]]:
    mean, low, high = mean_ci95(ys)
    return {
        "episode": grid.tolist(),
        "mean": mean.tolist(),
        "low": low.tolist(),
        "high": high.tolist(),
    }


def plot_curves(curves: dict[str, dict], out_dir: str | Path, prefix: str = "") -> dict[str, Path]:
    """Write ``{prefix}figure2_learning_curve.png`` and ``{prefix}figure3_success_ratio.png`` from
    :func:`aggregate_curves` output; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for key, name, ylabel in (
        ("system_reward", "figure2_learning_curve.png", "sum of agents' mean reward"),
        ("success_ratio", "figure3_success_ratio.png", "success ratio (greedy eval)"),
    ):
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
        for label, entry in curves.items():
            if key not in entry:
                continue
            c = entry[key]
            low, high = np.array(c["low"]), np.array(c["high"])
            if key == "success_ratio":  # a ratio's interval stays inside [0, 1]
                low, high = low.clip(0, 1), high.clip(0, 1)
            (line,) = ax.plot(c["episode"], c["mean"], label=f"{label} ({entry['seeds']} seeds)")
            ax.fill_between(c["episode"], low, high, color=line.get_color(), alpha=0.15)
        ax.set_xlabel("episode")
        ax.set_ylabel(ylabel)
        if key == "success_ratio":
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        paths[key] = out / f"{prefix}{name}"
        fig.savefig(paths[key])
        plt.close(fig)
    return paths


def plot_runs(runs_dir: str | Path, out_dir: str | Path | None = None) -> dict[str, Path]:
    """Figures 2 and 3 of every run under ``runs_dir`` (finished or not), written into ``out_dir``
    (default ``runs_dir``); returns their paths."""
    runs = find_runs(runs_dir)
    if not runs:
        raise FileNotFoundError(
            f"no finished or running runs (config.json + episodes.csv) under {str(runs_dir)!r}"
        )
    return plot_curves(aggregate_curves(runs), out_dir or runs_dir)
