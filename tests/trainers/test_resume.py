"""A stopped and resumed run is the run left alone, bit for bit.

The promise (sync collector, CPU): a run stopped by SIGTERM, or SIGKILLed after a checkpoint was
written, or whose latest checkpoint was truncated, and then resumed to the same budget ends with
the same network and target weights, optimiser state, replay contents (data, write cursor,
sampling generator), exploration epsilon, RNG streams, episode log and evaluation log as one
uninterrupted run.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDictBase

from marl_manip.trainers.checkpoint import CheckpointFallbackWarning, load_checkpoint
from marl_manip.trainers.config import load_config
from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import train

from .conftest import TINY

LONG = ["episodes=100000", "checkpoint_every_episodes=10"]
# Hard target copies every 7 updates: a resume that forgot the updater's count would copy off beat.
BUDGET = ["episodes=48", "algo.target_update=hard", "algo.target_update_interval=7"]


def _overrides(run: Path, *extra: str) -> list[str]:
    return [*TINY, f"run_dir={run}", *BUDGET, *extra]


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
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("no checkpoint in time")


def _assert_consistent(run: Path, episodes: int) -> None:
    rows = read_csv(run / "episodes.csv")
    assert [r["episode"] for r in rows] == list(range(1, episodes + 1)), (
        "episode log has gaps or repeats"
    )
    frames = [r["frames"] for r in rows]
    assert frames == sorted(frames)


def _assert_identical(a, b, where: str = "checkpoint") -> None:
    """Recursive bit-for-bit equality of checkpoint contents (tensors by value, dtype and shape)."""
    if isinstance(a, TensorDictBase):
        assert isinstance(b, TensorDictBase), where
        a, b = a.to_dict(), b.to_dict()
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape, where
        if a.ndim and not torch.equal(a, b):
            rows = (a != b).reshape(len(a), -1).any(-1).nonzero().flatten()
            raise AssertionError(f"{where} differs from row {int(rows[0])} on ({len(rows)} rows)")
        assert torch.equal(a, b), f"{where} differs"
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), f"{where} differs"
    elif isinstance(a, dict):
        assert isinstance(b, dict) and sorted(map(str, a)) == sorted(map(str, b)), (
            f"{where}: keys {sorted(map(str, a))} != {sorted(map(str, b))}"
        )
        for key in a:
            _assert_identical(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), f"{where}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_identical(x, y, f"{where}[{i}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _written(replay: dict) -> dict:
    """A replay buffer's state with its storage cut to the rows written (the rest is uninitialised
    memory); the write cursor, counts and sampling generator stay in."""
    storage = replay["_storage"]
    rows = {k: v[: storage["_len"]] for k, v in storage["_storage"].items()}
    assert storage["_len"] > 0 and all(len(v) == storage["_len"] for v in rows.values())
    return {**replay, "_storage": {**storage, "_storage": rows}}


def _epsilon(state: dict) -> float:
    """The exploration epsilon in a checkpoint's policy (its ``EGreedyModule``'s ``eps`` buffer)."""
    (eps,) = [v for k, v in state["policy"].items() if k.split(".")[-1] == "eps"]
    return float(eps)


def _assert_same_run(run: Path, reference: Path) -> None:
    got, want = load_checkpoint(run / "checkpoint.pt"), load_checkpoint(reference / "checkpoint.pt")
    for key in ("counters", "loss", "policy", "optimizer", "rng", "target_updater"):
        _assert_identical(got[key], want[key], key)
    _assert_identical(_written(got["replay"]), _written(want["replay"]), "replay")
    assert _epsilon(got) == _epsilon(want) < 1.0  # annealed on, not restarted
    for log in ("episodes.csv", "eval.csv"):
        assert read_csv(run / log) == read_csv(reference / log), f"{log} differs"


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted run."""
    run = tmp_path_factory.mktemp("reference") / "run"
    summary = train(load_config(_overrides(run)))
    assert summary["episodes"] >= 48 and not summary["interrupted"]
    return run


@pytest.mark.xdist_group("resume_reference")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
def test_stopped_and_resumed_run_is_bit_identical(reference, tmp_path, sig):
    run = tmp_path / "run"
    proc = _start(_overrides(run))
    _wait_for_checkpoint(run, proc, min_episodes=12)
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    stopped = load_checkpoint(run / "checkpoint.pt")  # loads: not torn
    assert stopped["counters"]["episodes"] < 48, f"the run finished before the {sig.name}"
    assert not (run / "summary.json").exists()
    if sig == signal.SIGTERM:
        assert proc.returncode == 130 and "interrupted" in out, out
    else:
        assert proc.returncode == -signal.SIGKILL, out
    summary = train(load_config(_overrides(run, "resume=true")))
    assert not summary["interrupted"]
    _assert_same_run(run, reference)
    _assert_consistent(run, summary["episodes"])
    assert not list(run.glob(".checkpoint.pt.*")), "stale temp checkpoint left behind"


@pytest.mark.xdist_group("resume_reference")
def test_truncated_checkpoint_resumes_from_the_previous_one(reference, tmp_path):
    run = tmp_path / "run"
    train(load_config(_overrides(run, "episodes=24")))
    latest, previous = run / "checkpoint.pt", run / "checkpoint.prev.pt"
    before = load_checkpoint(previous)["counters"]["episodes"]
    assert 0 < before < load_checkpoint(latest)["counters"]["episodes"]
    latest.write_bytes(latest.read_bytes()[: latest.stat().st_size // 2])
    with pytest.warns(CheckpointFallbackWarning) as caught:
        summary = train(load_config(_overrides(run, "resume=true")))
    (message,) = [str(w.message) for w in caught if w.category is CheckpointFallbackWarning]
    assert "\n" not in message and "checkpoint.pt" in message and "corrupt or truncated" in message
    assert f"episode {before})" in message
    assert summary["episodes"] >= 48
    _assert_same_run(run, reference)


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


def test_resuming_a_finished_run_changes_nothing(tiny_trained_run, tiny_overrides, tmp_path):
    first = tiny_trained_run
    shutil.copytree(first["run_dir"], tmp_path / "run")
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
