"""Where a run's numbers go: TorchRL loggers (wandb offline by default, CSV, TensorBoard) for
dashboards, and two plain CSV files in the run directory that are the source of the paper's figures:

- ``episodes.csv``: one row per finished training episode (``episode, frames, system_return,
  mean_system_reward, success, length, return_agent0, ...``); ``mean_system_reward`` is the sum of
  the agents' mean rewards over the episode, the y-axis of Figure 2.
- ``eval.csv``: one row per greedy evaluation (``episode, frames, success_ratio, system_return``),
  the y-axis of Figure 3.

On resume both files are cut back to the checkpoint's episode count, so an interrupted run never
counts an episode twice.

Metric names follow one prefixed vocabulary: ``charts/``, ``losses/``, ``eval/``, ``nash/``. The
metrics of one step (the training batch's, the evaluation at the same frame count, the final video)
go to every backend together, as one wandb history row, each prefix plotted against its own
``<prefix>/step`` (frames).

A wandb run is named ``{algo}_{reward}_{env}_s{seed}_{id}`` (``id`` the wandb run id, eight
characters: two seeds or two algorithms never look alike, and a resumed run keeps its name),
grouped by ``logger.wandb_group`` (default: the env's name; a sweep passes its own name), job type
the algo, and tagged ``algo=...``, ``reward=...``, ``env=...``, ``n_agents=...``,
``dynamics=...`` plus ``logger.wandb_tags``. The run id goes into the checkpoint
(:attr:`RunLogger.wandb_run_id`), and a resumed run continues it (``resume="allow"``). Nothing is
written to ``os.environ``: the mode and settings are ``wandb.init`` arguments, and a
``WANDB_MODE`` or ``WANDB_SILENT`` the user set wins.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import secrets
import string
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # read with the logs alone (plots, benchmarks), without the env stack
    from marl_manip.trainers.config import TrainConfig

__all__ = [
    "RunLogger",
    "EPISODE_FIELDS",
    "EVAL_FIELDS",
    "first_episode_reaching",
    "read_csv",
    "wandb_run_name",
    "wandb_tags",
]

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


def wandb_run_name(cfg: TrainConfig, run_id: str) -> str:
    """``{algo}_{reward}_{env}_s{seed}_{run_id}``, e.g.
    ``gt_rl_rs2_sawyer2_kinematic_s3_k2x9q0ab``."""
    return f"{cfg.algo.name}_{cfg.reward.name}_{cfg.env.name}_s{cfg.seed}_{run_id}"


def wandb_tags(cfg: TrainConfig, n_agents: int) -> list[str]:
    """The run's tags: what it trains and on what, then ``logger.wandb_tags``."""
    return [
        f"algo={cfg.algo.name}",
        f"reward={cfg.reward.name}",
        f"env={cfg.env.name}",
        f"n_agents={n_agents}",
        f"dynamics={cfg.env.dynamics}",
        *cfg.logger.wandb_tags,
    ]


def _new_wandb_id() -> str:
    """Eight characters of ``[a-z0-9]`` (wandb's id alphabet), from :mod:`secrets`: no draw from
    the seeded ``random``, numpy or torch streams."""
    return "".join(secrets.choice(string.ascii_lowercase + string.digits) for _ in range(8))


class RunLogger:
    """Fan-out logger of one run.

    Args:
        cfg: the run's config (logged as hyperparameters).
        run_dir: the run directory.
        n_agents: number of agents (per-agent return columns, the ``n_agents=`` tag).
        resume_episode: when resuming, the checkpoint's episode count (rows beyond it are dropped).
        wandb_run_id: when resuming, the checkpoint's :attr:`wandb_run_id`: the wandb run continues
            under that id (and name). ``None``: a new run.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        run_dir: Path,
        n_agents: int,
        resume_episode: int | None = None,
        wandb_run_id: str | None = None,
    ):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.episode_fields = (*EPISODE_FIELDS, *(f"return_agent{k}" for k in range(n_agents)))
        self._episodes = self._open("episodes.csv", self.episode_fields, resume_episode)
        self._evals = self._open("eval.csv", EVAL_FIELDS, resume_episode)
        self._wandb = None
        self.backends = []
        for name in cfg.logger.backends:
            if name == "wandb":
                self._wandb = self._make_wandb(cfg, n_agents, wandb_run_id or _new_wandb_id())
                self.backends.append(self._wandb)
            else:
                self.backends.append(self._make_backend(name))
        hparams = _flatten(dataclasses.asdict(cfg))
        for backend in self.backends:
            backend.log_hparams(hparams)
        # The step being gathered: its frame count, its scalars (every backend), its media (wandb).
        self._step: int | None = None
        self._scalars: dict[str, float] = {}
        self._media: dict[str, Any] = {}

    @property
    def wandb_run_id(self) -> str | None:
        """The wandb run's id, for the checkpoint (``None`` without the wandb backend)."""
        return None if self._wandb is None else self._wandb.experiment.id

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

    def _make_wandb(self, cfg: TrainConfig, n_agents: int, run_id: str):
        import wandb
        from torchrl.record.loggers.wandb import WandbLogger

        log = cfg.logger
        init = {"job_type": cfg.algo.name, **log.wandb_kwargs}
        # Read here, not left to wandb, which reads its environment once per process.
        init["mode"] = os.environ.get("WANDB_MODE") or log.wandb_mode
        settings = dict(init.pop("settings", None) or {})
        if "WANDB_SILENT" not in os.environ:
            settings.setdefault("silent", True)
        # offline=False: TorchRL would write WANDB_MODE into os.environ; the mode is passed above.
        return WandbLogger(
            exp_name=init.pop("name", wandb_run_name(cfg, run_id)),
            offline=False,
            save_dir=str(self.run_dir),
            id=run_id,  # TorchRL's WandbLogger passes resume="allow": a known id continues
            project=log.project,
            entity=log.wandb_entity,
            group=log.wandb_group or cfg.env.name,
            tags=wandb_tags(cfg, n_agents),
            settings=wandb.Settings(**settings),
            **init,
        )

    def _make_backend(self, name: str):
        exp_name = self.run_dir.name
        if name == "csv":
            from torchrl.record.loggers.csv import CSVLogger

            return CSVLogger(exp_name=exp_name, log_dir=str(self.run_dir / "torchrl_csv"))
        from torchrl.record.loggers.tensorboard import TensorboardLogger

        return TensorboardLogger(exp_name=exp_name, log_dir=str(self.run_dir / "tensorboard"))

    # ------------------------------------------------------------------ logging
    def log_scalars(self, metrics: dict[str, float], step: int) -> None:
        """Add ``metrics`` to step ``step`` (frames); a new step sends the previous one."""
        self._gather(step)
        self._scalars.update({name: float(value) for name, value in metrics.items()})

    def _gather(self, step: int) -> None:
        if step != self._step:
            self.flush()
            self._step = step

    def flush(self) -> None:
        """Send the step gathered so far to every backend: one ``log_metrics`` call each (one wandb
        history row)."""
        if self._step is None:
            return
        for backend in self.backends:
            media = self._media if backend is self._wandb else {}
            backend.log_metrics({**self._scalars, **media}, step=self._step)
        self._step, self._scalars, self._media = None, {}, {}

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
        re-encode), in step ``step``'s row."""
        if self._wandb is not None:
            import wandb

            self._gather(step)
            self._media["eval/video"] = wandb.Video(str(path), format="mp4")

    def close(self) -> None:
        self.flush()
        for handle, _ in (self._episodes, self._evals):
            handle.close()
        if self._wandb is not None:
            self._wandb.experiment.finish()
