"""Where a run's numbers go: TorchRL loggers (wandb offline by default, CSV, TensorBoard) for
dashboards, and two plain CSV files in the run directory that are the source of the paper's figures:

- ``episodes.csv``: one row per finished training episode (``episode, frames, system_return,
  mean_system_reward, success, length, return_agent0, ...``); ``mean_system_reward`` is the sum of
  the agents' mean rewards over the episode, the y-axis of Figure 2.
- ``eval.csv``: one row per greedy evaluation (``episode, frames, success_ratio, system_return``),
  the y-axis of Figure 3.

On resume both files are cut back to the checkpoint's episode count, so an interrupted run never
counts an episode twice.

Metric names follow one prefixed vocabulary: ``charts/``, ``losses/``, ``eval/``, ``nash/``.
"""

from __future__ import annotations

import csv
import dataclasses
import os
from pathlib import Path

from marl_manip.trainers.config import TrainConfig

__all__ = ["RunLogger", "EPISODE_FIELDS", "EVAL_FIELDS", "first_episode_reaching", "read_csv"]

EPISODE_FIELDS = ("episode", "frames", "system_return", "mean_system_reward", "success", "length")
EVAL_FIELDS = ("episode", "frames", "success_ratio", "system_return")


def _flatten(tree: dict, prefix: str = "") -> dict[str, int | float | str | bool]:
    """``{"algo": {"lr": 1e-3}} -> {"algo.lr": 1e-3}``; lists and ``None`` as strings (TensorBoard's
    hparams take scalars only)."""
    flat = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{name}."))
        else:
            flat[name] = value if isinstance(value, int | float | str | bool) else str(value)
    return flat


def read_csv(path: str | Path) -> list[dict[str, float]]:
    """Rows of a run CSV as floats (missing file: no rows)."""
    path = Path(path)
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def first_episode_reaching(evals: list[dict[str, float]], threshold: float) -> int | None:
    """The first evaluation's episode whose success ratio is ``>= threshold`` (else ``None``)."""
    return next((int(r["episode"]) for r in evals if r["success_ratio"] >= threshold), None)


def lowest_after_reaching(evals: list[dict[str, float]], threshold: float) -> float | None:
    """The lowest success ratio from the first evaluation at ``>= threshold`` on (how well a run
    holds what it reached); ``None`` if no evaluation reaches it."""
    first = first_episode_reaching(evals, threshold)
    if first is None:
        return None
    return min(r["success_ratio"] for r in evals if r["episode"] >= first)


class RunLogger:
    """Fan-out logger of one run.

    Args:
        cfg: the run's config (logged as hyperparameters).
        run_dir: the run directory.
        n_agents: number of agents (per-agent return columns).
        resume_episode: when resuming, the checkpoint's episode count (rows beyond it are dropped).
    """

    def __init__(
        self, cfg: TrainConfig, run_dir: Path, n_agents: int, resume_episode: int | None = None
    ):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.episode_fields = (*EPISODE_FIELDS, *(f"return_agent{k}" for k in range(n_agents)))
        self._episodes = self._open("episodes.csv", self.episode_fields, resume_episode)
        self._evals = self._open("eval.csv", EVAL_FIELDS, resume_episode)
        self.backends = [self._make_backend(name, cfg) for name in cfg.logger.backends]
        hparams = _flatten(dataclasses.asdict(cfg))
        for backend in self.backends:
            backend.log_hparams(hparams)

    # ------------------------------------------------------------------ files
    def _open(self, name: str, fields: tuple[str, ...], resume_episode: int | None):
        path = self.run_dir / name
        rows = []
        if resume_episode is not None and path.is_file():
            with path.open(newline="") as f:
                rows = [r for r in csv.DictReader(f) if float(r["episode"]) <= resume_episode]
        tmp = path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, path)
        handle = path.open("a", newline="")
        return handle, csv.DictWriter(handle, fieldnames=fields)

    def _make_backend(self, name: str, cfg: TrainConfig):
        exp_name = self.run_dir.name
        if name == "wandb":
            from torchrl.record.loggers.wandb import WandbLogger

            os.environ["WANDB_MODE"] = cfg.logger.wandb_mode
            os.environ.setdefault("WANDB_SILENT", "true")
            return WandbLogger(
                exp_name=exp_name,
                offline=cfg.logger.wandb_mode != "online",
                save_dir=str(self.run_dir),
                project=cfg.logger.project,
            )
        if name == "csv":
            from torchrl.record.loggers.csv import CSVLogger

            return CSVLogger(exp_name=exp_name, log_dir=str(self.run_dir / "torchrl_csv"))
        from torchrl.record.loggers.tensorboard import TensorboardLogger

        return TensorboardLogger(exp_name=exp_name, log_dir=str(self.run_dir / "tensorboard"))

    # ------------------------------------------------------------------ logging
    def log_scalars(self, metrics: dict[str, float], step: int) -> None:
        for backend in self.backends:
            for name, value in metrics.items():
                backend.log_scalar(name, float(value), step=step)

    def log_episodes(self, rows: list[dict]) -> None:
        handle, writer = self._episodes
        writer.writerows(rows)
        handle.flush()

    def log_eval(self, row: dict) -> None:
        handle, writer = self._evals
        writer.writerow(row)
        handle.flush()
        self.log_scalars(
            {
                "eval/success_ratio": row["success_ratio"],
                "eval/system_return": row["system_return"],
                "eval/episode": row["episode"],
            },
            step=int(row["frames"]),
        )

    def log_video(self, path: Path, step: int) -> None:
        """Attach an mp4 written by :func:`~marl_manip.envs.record_rollout` to wandb (file, no
        re-encode)."""
        for backend in self.backends:
            if type(backend).__name__ == "WandbLogger":
                import wandb

                backend.experiment.log(
                    {"eval/video": wandb.Video(str(path), format="mp4")}, step=step
                )

    def close(self) -> None:
        for handle, _ in (self._episodes, self._evals):
            handle.close()
        for backend in self.backends:
            if type(backend).__name__ == "WandbLogger":
                backend.experiment.finish()
