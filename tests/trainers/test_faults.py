"""Faults a run survives or stops cleanly on.

- A collector worker lost mid-run (a ``multiprocess`` worker process, a Ray actor, SIGKILLed by a
  watcher thread once the run has logged a few episodes; the workers are found as the shipped
  ``benchmarks/fault_recovery.py`` finds them) is replaced: the run finishes its budget,
  says so in one warning, and its episode log holds every delivered episode once.
- A loss that turns NaN stops the run with a checkpoint of the batch it came in and one line
  (status 2), and the run resumes from it; an exception in the env does the same (status 1).
- A checkpoint write that fails halfway leaves the previous checkpoint readable, and says so.
"""

from __future__ import annotations

import errno
import functools
import io
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from marl_manip.cli import EXIT_FAILURE, EXIT_USAGE, main
from marl_manip.collectors import CollectorRestartWarning
from marl_manip.envs import CooperativeCarryEnv
from marl_manip.losses import IndependentQLoss
from marl_manip.trainers.checkpoint import CHECKPOINT_NAME, load_checkpoint
from marl_manip.trainers.config import ConfigError, load_config
from marl_manip.trainers.fatal import TrainingFailed
from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import train

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from fault_recovery import collector_workers  # noqa: E402

KILL_AFTER_EPISODES = 8
WATCH_TIMEOUT_S = 120.0
RUN_TIMEOUT_S = 480.0
# Two workers of four envs: a budget three times the kill point, so the kill lands mid-run.
FAULT_RUN = ["collector.num_workers=2", "episodes=24", "checkpoint_every_episodes=100"]


def _main_thread_waits_for_a_batch() -> bool:
    """The driver is inside a TorchRL collector's iterator (so not between two batches, where a
    weight update would wait out TorchRL's timeout for the killed worker's acknowledgment)."""
    frame = sys._current_frames().get(threading.main_thread().ident)
    while frame is not None:
        code = frame.f_code
        if code.co_name in ("iterator", "_sync_iterator") and "torchrl" in code.co_filename:
            return True
        frame = frame.f_back
    return False


class Killer(threading.Thread):
    """SIGKILLs the first pid ``find()`` returns once ``run_dir/episodes.csv`` has ``after`` rows,
    while the driver waits for a batch; a run still going ``RUN_TIMEOUT_S`` after the kill is
    asked to stop (SIGTERM, the run's clean stop), which fails the test."""

    def __init__(self, run_dir: Path, find, after: int = KILL_AFTER_EPISODES) -> None:
        super().__init__(daemon=True)
        self.run_dir, self.find, self.after = run_dir, find, after
        self.killed: int | None = None
        self.done = threading.Event()

    def run(self) -> None:
        deadline = time.monotonic() + WATCH_TIMEOUT_S
        log = self.run_dir / "episodes.csv"
        while time.monotonic() < deadline and not self.done.is_set():
            if log.is_file() and len(read_csv(log)) >= self.after:
                pids = self.find()
                if pids and _main_thread_waits_for_a_batch():
                    os.kill(pids[0], signal.SIGKILL)
                    self.killed = pids[0]
                    break
            time.sleep(0.005)
        if not self.done.wait(timeout=RUN_TIMEOUT_S):
            os.kill(os.getpid(), signal.SIGTERM)


def _train_through_a_kill(cfg, find) -> tuple[dict, list]:
    killer = Killer(Path(cfg.run_dir), find)
    killer.start()
    try:
        with pytest.warns(CollectorRestartWarning) as restarts:
            summary = train(cfg)
    finally:
        killer.done.set()
        killer.join(timeout=10)
    assert killer.killed is not None, "the watcher never killed a collector worker"
    return summary, [w for w in restarts if issubclass(w.category, CollectorRestartWarning)]


def _assert_budget_and_log(summary: dict, cfg, restarts: list) -> None:
    assert len(restarts) == 1, (
        f"one restart warning expected, got {[str(w.message) for w in restarts]}"
    )
    assert summary["collector_restarts"] == 1, summary
    assert summary["episodes"] >= cfg.episodes, f"the run stopped short: {summary}"
    rows = read_csv(Path(cfg.run_dir) / "episodes.csv")
    assert [r["episode"] for r in rows] == list(range(1, summary["episodes"] + 1)), (
        "the episode log should hold every delivered episode once"
    )
    frames = [r["frames"] for r in rows]
    assert frames == sorted(frames) and frames[-1] <= summary["frames"]
    workers_envs = cfg.collector.num_workers * cfg.env.num_envs
    assert 0 <= summary["episodes_dropped"] <= workers_envs, summary


@pytest.mark.slow
def test_a_killed_multiprocess_worker_is_replaced_and_the_run_finishes(tiny_overrides):
    cfg = load_config(tiny_overrides("collector=multiprocess", *FAULT_RUN))
    summary, restarts = _train_through_a_kill(
        cfg, functools.partial(collector_workers, os.getpid(), "multiprocess")
    )
    _assert_budget_and_log(summary, cfg, restarts)
    assert "collector worker" in str(restarts[0].message) and "signal 9" in str(
        restarts[0].message
    ), restarts[0].message


@pytest.mark.slow
@pytest.mark.xdist_group("ray")
def test_a_killed_ray_actor_is_replaced_and_the_run_finishes(tiny_overrides):
    import ray

    assert not ray.is_initialized(), "another test left Ray running"
    cfg = load_config(tiny_overrides("collector=ray", *FAULT_RUN))
    summary, restarts = _train_through_a_kill(
        cfg, functools.partial(collector_workers, os.getpid(), "ray")
    )
    assert not ray.is_initialized(), "the run should stop the local Ray it started"
    _assert_budget_and_log(summary, cfg, restarts)
    assert "Ray collector actor" in str(restarts[0].message), restarts[0].message


# ----------------------------------------------------------------- fatal errors (sync, seconds)
NAN_AT_UPDATE = 5  # the fifth gradient step: after the first checkpoint-free batches


@pytest.fixture
def loss_turns_nan(monkeypatch):
    """DA-RL's loss returns NaN from its ``NAN_AT_UPDATE``-th call on (its own value times NaN)."""
    calls = []
    forward = IndependentQLoss.forward  # each loss class has its own (TorchRL wraps it per class)

    def nan_forward(self, tensordict):
        out = forward(self, tensordict)
        calls.append(1)
        if len(calls) >= NAN_AT_UPDATE:
            out.set("loss", out.get("loss") * float("nan"))
        return out

    monkeypatch.setattr(IndependentQLoss, "forward", nan_forward)
    return calls


def test_a_nan_loss_stops_with_a_checkpoint_of_its_batch_and_one_line(
    loss_turns_nan, tiny_overrides, capsys
):
    overrides = tiny_overrides("checkpoint_every_episodes=100")  # no periodic checkpoint
    assert main(["train", *overrides]) == EXIT_USAGE, "a non-finite loss is the config's (status 2)"
    lines = capsys.readouterr().err.strip().splitlines()
    run = Path(load_config(overrides).run_dir)
    logged = len(read_csv(run / "episodes.csv"))
    assert lines[-1] == (
        f"marl-manip train: error: NonFiniteLossError: the loss is nan at update {NAN_AT_UPDATE} "
        f"(episode {logged}); expected a finite loss: lower algo.lr, or check the rewards; "
        f"checkpoint saved at {run / CHECKPOINT_NAME}; resume with resume=true"
    ), lines
    state = load_checkpoint(run / CHECKPOINT_NAME)
    # Updates 1-4 were applied; the fifth, in the batch the checkpoint ends with, was not.
    assert state["counters"]["updates"] == NAN_AT_UPDATE - 1, state["counters"]
    # utd=2 from the first batch on: updates 1-2, 3-4, then the NaN in the third batch.
    assert state["counters"]["batches"] == 3, "a checkpoint of the batch the NaN came in"
    assert state["counters"]["episodes"] == logged, "the checkpoint and the episode log disagree"
    weights = [v for v in state["loss"].values() if v.is_floating_point()]
    assert weights and all(v.isfinite().all() for v in weights), "non-finite weights saved"


def test_the_run_a_nan_loss_stopped_resumes(loss_turns_nan, tiny_overrides, monkeypatch):
    cfg = load_config(tiny_overrides())
    with pytest.raises(TrainingFailed, match="resume with resume=true"):
        train(cfg)
    monkeypatch.undo()  # the loss is finite again
    summary = train(load_config(tiny_overrides("resume=true")))
    assert summary["episodes"] >= cfg.episodes, summary


def test_an_env_exception_stops_with_a_checkpoint_and_status_1(monkeypatch, tiny_overrides, capsys):
    overrides = tiny_overrides("checkpoint_every_episodes=100")
    steps = []
    step = CooperativeCarryEnv._step

    def failing_step(self, tensordict):
        steps.append(1)
        if len(steps) > 30:  # past the first batches (and the evaluation env's episode)
            raise FloatingPointError("the simulation blew up")
        return step(self, tensordict)

    monkeypatch.setattr(CooperativeCarryEnv, "_step", failing_step)
    assert main(["train", *overrides]) == EXIT_FAILURE, "an env exception is not the user's"
    line = capsys.readouterr().err.strip().splitlines()[-1]
    run = Path(load_config(overrides).run_dir)
    assert (
        "the env or the policy raised while collecting: FloatingPointError: the simulation " in line
    )
    assert line.endswith(f"checkpoint saved at {run / CHECKPOINT_NAME}; resume with resume=true")
    state = load_checkpoint(run / CHECKPOINT_NAME)
    assert "collection" not in state, "a collector stopped mid-batch: its episodes are not saved"
    assert state["counters"]["batches"] >= 1


def test_a_checkpoint_write_failing_halfway_leaves_the_previous_one(monkeypatch, tiny_overrides):
    cfg = load_config(tiny_overrides())  # checkpoints at 6 and 12 episodes
    run = Path(cfg.run_dir)
    save = torch.save
    writes = []

    def disk_fills_on_the_second_write(obj, f, *args, **kwargs):
        target = Path(os.readlink(f"/proc/self/fd/{f.fileno()}")).name
        if not target.startswith(f".{CHECKPOINT_NAME}."):  # another file (best.pt)
            return save(obj, f, *args, **kwargs)
        writes.append(1)
        if len(writes) == 1:
            return save(obj, f, *args, **kwargs)
        whole = io.BytesIO()
        save(obj, whole, *args, **kwargs)
        f.write(whole.getvalue()[: len(whole.getvalue()) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", disk_fills_on_the_second_write)
    with pytest.raises(TrainingFailed) as stopped:
        train(cfg)
    assert len(writes) == 2, "one periodic checkpoint written, the second one failing"
    message = str(stopped.value)
    assert message == (
        f"OSError: [Errno {errno.ENOSPC}] {os.strerror(errno.ENOSPC)}; checkpoint not written; "
        f"the previous one at {run / CHECKPOINT_NAME} is intact; resume with resume=true"
    ), message
    assert stopped.value.checkpoint == run / CHECKPOINT_NAME
    monkeypatch.undo()
    state = load_checkpoint(run / CHECKPOINT_NAME)
    assert cfg.checkpoint_every_episodes <= state["counters"]["episodes"] < cfg.episodes, (
        "the checkpoint left should be the first, periodic one"
    )
    assert not list(run.glob(".checkpoint.pt.*.tmp")), "the half-written file was left behind"


def test_max_restarts_is_checked():
    with pytest.raises(ConfigError, match=r"collector.max_restarts=-1 .*an int >= 0"):
        load_config(["collector.max_restarts=-1"])
