"""Sweeps: algo x reward x seeds (plus extra runs such as baselines), one run directory each.

A sweep config (``marl_manip/configs/sweep/NAME.yaml``, schema :class:`SweepConfig`) lists the grid.
Each run is ``marl-manip train ... resume=true`` in its own process, so re-running a sweep resumes
unfinished runs from their checkpoints and skips finished ones (those with ``summary.json``). Every
run of a sweep is in the wandb group ``name`` (default: the sweep config's name).
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from marl_manip.trainers.config import ConfigError, config_error, load_config

__all__ = ["SweepConfig", "SweepRun", "check_sweep", "load_sweep", "sweep_runs", "run_sweep"]


@dataclass
class ExtraRuns:
    """Runs outside the main grid, e.g. baselines on one reward."""

    algos: list[str] = field(default_factory=list)
    rewards: list[str] = field(default_factory=lambda: ["rs1"])


@dataclass
class SweepConfig:
    name: str = "default"  # the runs' wandb group (load_sweep: the config's name)
    algos: list[str] = field(default_factory=lambda: ["da_rl", "gt_rl"])
    rewards: list[str] = field(default_factory=lambda: ["rs1", "rs2"])
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    extra: ExtraRuns = field(default_factory=ExtraRuns)
    overrides: list[str] = field(
        default_factory=list
    )  # applied to every run, e.g. ["episodes=8000"]
    runs_dir: str = "runs/sweep"
    parallel: int = 1  # runs at once (processes)


@dataclass(frozen=True)
class SweepRun:
    algo: str
    reward: str
    seed: int
    run_dir: Path
    group: str  # the sweep's name

    def train_overrides(self, overrides: list[str]) -> list[str]:
        """The ``marl-manip train`` arguments of this run, the sweep's ``overrides`` last."""
        return [
            f"algo={self.algo}",
            f"reward={self.reward}",
            f"seed={self.seed}",
            f"run_dir={self.run_dir}",
            f"logger.wandb_group={self.group}",
            "resume=true",
            "progress=false",
            *overrides,
        ]

    def command(self, overrides: list[str]) -> list[str]:
        return [sys.executable, "-m", "marl_manip.cli", "train", *self.train_overrides(overrides)]


def load_sweep(
    config_name: str = "default", overrides: list[str] | tuple[str, ...] = ()
) -> SweepConfig:
    """Load ``configs/sweep/<config_name>.yaml`` onto :class:`SweepConfig` with ``key=value``
    overrides.

    Raises:
        FileNotFoundError: no sweep config of that name (the message lists them).
        ConfigError: an unknown key or a value of the wrong type (one line naming it).
    """
    path = resources.files("marl_manip.configs").joinpath("sweep", f"{config_name}.yaml")
    if not path.is_file():
        available = sorted(
            p.name.removesuffix(".yaml")
            for p in resources.files("marl_manip.configs").joinpath("sweep").iterdir()
            if p.name.endswith(".yaml")
        )
        raise FileNotFoundError(f"no sweep config {config_name!r}; available: {available}")
    for pair in overrides:
        if "=" not in pair:
            raise ConfigError(f"cannot parse sweep override {pair!r}; expected key=value")
    try:
        cfg = OmegaConf.merge(
            OmegaConf.structured(SweepConfig),
            {"name": config_name},
            OmegaConf.load(str(path)),
            OmegaConf.from_dotlist(list(overrides)),
        )
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as exc:
        raise config_error(exc) from exc


def sweep_runs(cfg: SweepConfig) -> list[SweepRun]:
    """Every run of the sweep, seed-major (every configuration gets seed 0 before any gets seed 1),
    so a sweep stopped early is still balanced across configurations."""
    root = Path(cfg.runs_dir)
    combos = [(a, r) for a in cfg.algos for r in cfg.rewards]
    combos += [(a, r) for a in cfg.extra.algos for r in cfg.extra.rewards if (a, r) not in combos]
    return [
        SweepRun(a, r, s, root / f"{a}_{r}" / f"s{s}", cfg.name)
        for s in cfg.seeds
        for a, r in combos
    ]


def check_sweep(cfg: SweepConfig) -> None:
    """Compose the training config of every ``(algo, reward)`` of the sweep, so that a bad override
    fails here, once, instead of in every run's log.

    Raises:
        ConfigError: naming the configuration and the key.
    """
    checked = set()
    for run in sweep_runs(cfg):
        if (run.algo, run.reward) not in checked:
            checked.add((run.algo, run.reward))
            try:
                load_config(run.train_overrides(cfg.overrides))
            except ConfigError as exc:
                raise ConfigError(f"sweep run {run.algo}/{run.reward}: {exc}") from exc


def run_sweep(cfg: SweepConfig) -> list[dict]:
    """Run (or resume) every unfinished run, after :func:`check_sweep`; returns
    ``{run, returncode}`` per run started."""
    check_sweep(cfg)
    pending = [run for run in sweep_runs(cfg) if not (run.run_dir / "summary.json").is_file()]

    def launch(run: SweepRun) -> dict:
        run.run_dir.mkdir(parents=True, exist_ok=True)
        with (run.run_dir / "train.log").open("a") as log:
            code = subprocess.run(
                run.command(cfg.overrides), stdout=log, stderr=subprocess.STDOUT
            ).returncode
        print(f"[sweep] {run.algo}/{run.reward}/s{run.seed}: exit {code}", flush=True)
        return {"run": dataclasses.asdict(run), "returncode": code}

    with ThreadPoolExecutor(max_workers=max(1, cfg.parallel)) as pool:
        return list(pool.map(launch, pending))
