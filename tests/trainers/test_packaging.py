"""The configs ship inside the package: a non-editable build trains from another directory."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_wheel_carries_configs_and_trains_from_elsewhere(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            str(ROOT),
        ],
        check=True,
    )
    wheel = next((tmp_path / "dist").glob("marl_manip-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "marl_manip/configs/config.yaml" in names
    assert (
        "marl_manip/configs/env/sawyer2_dynamic.yaml" in names
        and "marl_manip/configs/sweep/default.yaml" in names
    )
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    workdir = tmp_path / "elsewhere"
    workdir.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    where = subprocess.run(
        [sys.executable, "-c", "import marl_manip; print(marl_manip.__file__)"],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert where.startswith(str(site)), f"imported the checkout, not the wheel: {where}"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "marl_manip.cli",
            "train",
            "env=planar2",
            "env.num_envs=4",
            "env.horizon=10",
            "collector.frames_per_batch=40",
            "collector.init_random_frames=40",
            "algo.batch_size=16",
            "algo.utd=1",
            "algo.hidden=[16]",
            "episodes=4",
            "eval_episodes=2",
            "logger=csv",
            "logger.video=false",
            "progress=false",
            "run_dir=run",
        ],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert (workdir / "run" / "checkpoint.pt").is_file() and "done:" in out.stdout
