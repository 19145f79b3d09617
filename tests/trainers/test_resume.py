"""Killed runs resume from their last checkpoint with consistent counters and no corrupt file."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from marl_manip.trainers.checkpoint import load_checkpoint
from marl_manip.trainers.config import load_config
from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import train

LONG = ["episodes=100000", "checkpoint_every_episodes=10"]


def _start(overrides: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "marl_manip.cli", "train", *overrides],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _wait_for_checkpoint(
    run: Path, proc: subprocess.Popen, min_episodes: int, timeout: float = 120.0
) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"training exited early:\n{proc.stdout.read()}"
        path = run / "checkpoint.pt"
        if path.is_file():
            state = load_checkpoint(path)
            if state["counters"]["episodes"] >= min_episodes:
                return state
        time.sleep(0.2)
    proc.kill()
    raise AssertionError("no checkpoint in time")


def _assert_consistent(run: Path, episodes: int) -> None:
    rows = read_csv(run / "episodes.csv")
    assert [r["episode"] for r in rows] == list(range(1, episodes + 1)), (
        "episode log has gaps or repeats"
    )
    frames = [r["frames"] for r in rows]
    assert frames == sorted(frames)


def test_sigkill_mid_training_resumes(tiny_overrides, tmp_path):
    run = tmp_path / "run"
    proc = _start(tiny_overrides(*LONG))
    before = _wait_for_checkpoint(run, proc, min_episodes=20)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    last = load_checkpoint(run / "checkpoint.pt")  # loads: not torn
    assert last["counters"]["episodes"] >= before["counters"]["episodes"]
    target = last["counters"]["episodes"] + 15
    summary = train(load_config(tiny_overrides(f"episodes={target}", "resume=true")))
    assert summary["episodes"] >= target and not summary["interrupted"]
    state = load_checkpoint(run / "checkpoint.pt")
    assert state["counters"]["episodes"] == summary["episodes"]
    assert state["counters"]["frames"] > last["counters"]["frames"]
    assert state["counters"]["updates"] > last["counters"]["updates"]
    _assert_consistent(run, summary["episodes"])
    assert not list(run.glob(".checkpoint.pt.*")), "stale temp checkpoint left behind"


def test_ctrl_c_saves_and_exits_cleanly(tiny_overrides, tmp_path):
    run = tmp_path / "run"
    proc = _start(tiny_overrides(*LONG))
    before = _wait_for_checkpoint(run, proc, min_episodes=10)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out
    assert "interrupted" in out
    state = load_checkpoint(run / "checkpoint.pt")
    assert state["counters"]["episodes"] >= before["counters"]["episodes"]
    assert not (run / "summary.json").exists()
    _assert_consistent(run, state["counters"]["episodes"])


def test_resuming_a_finished_run_changes_nothing(tiny_overrides, tmp_path):
    first = train(load_config(tiny_overrides()))
    rows = read_csv(tmp_path / "run" / "episodes.csv")
    evals = read_csv(tmp_path / "run" / "eval.csv")
    again = train(load_config(tiny_overrides("resume=true")))
    assert (again["episodes"], again["frames"], again["updates"]) == (
        first["episodes"],
        first["frames"],
        first["updates"],
    )
    assert read_csv(tmp_path / "run" / "episodes.csv") == rows
    assert read_csv(tmp_path / "run" / "eval.csv") == evals, "a finished run was evaluated again"
