"""The ``marl-manip`` command, not the library, picks the OpenGL backend: ``egl`` when the host set
none, the host's own otherwise; a backend that cannot render says so in one clear message."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _demo(out: Path, **env_vars: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env.pop("DISPLAY", None)
    env.update(PYTHONPATH=str(ROOT), **env_vars)
    return subprocess.run(
        [sys.executable, "-m", "marl_manip.cli", "demo", "episodes=2", f"out={out}"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_command_renders_headless_when_the_host_set_no_backend(tmp_path):
    """The command's own process (~8 s of imports): the only default-suite subprocess here."""
    run = _demo(tmp_path)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "carry_frame.png").stat().st_size > 0


@pytest.mark.slow
def test_the_hosts_backend_wins_and_a_failing_one_is_named(tmp_path):
    run = _demo(tmp_path, MUJOCO_GL="glfw")  # needs a display; there is none
    assert run.returncode != 0 and not (tmp_path / "carry_frame.png").exists()
    assert "offscreen rendering failed" in run.stderr, run.stderr
    assert "MUJOCO_GL='glfw'. Set MUJOCO_GL=egl (or osmesa)" in run.stderr, run.stderr
