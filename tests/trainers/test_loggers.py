"""Every logger backend writes locally: wandb offline (no network), TensorBoard, TorchRL CSV."""

from __future__ import annotations

from pathlib import Path

import pytest

from marl_manip.trainers.config import load_config
from marl_manip.trainers.train import train


@pytest.mark.parametrize(
    "logger,pattern",
    [
        ("wandb", "wandb/offline-run-*/run-*.wandb"),
        ("tensorboard", "tensorboard/**/events.out.tfevents.*"),
        ("csv", "torchrl_csv/**/scalars/charts/epsilon.csv"),
    ],
)
def test_logger_backend_writes_its_files(logger, pattern, tiny_overrides, monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)  # the config's offline default must be enough
    summary = train(load_config(tiny_overrides(f"logger={logger}", "episodes=6")))
    files = list(Path(summary["run_dir"]).glob(pattern))
    assert files and all(f.stat().st_size > 0 for f in files), (
        f"no {pattern} under {summary['run_dir']}"
    )
