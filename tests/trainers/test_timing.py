"""Phase timings: a PhaseTimer sums each phase's wall-clock; train() writes them in its summary."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from marl_manip.trainers.timing import PHASES, PhaseTimer


def test_a_phase_sums_the_seconds_of_every_entry_and_only_entered_phases_show():
    timer = PhaseTimer()
    for _ in range(2):
        with timer("learner"):
            time.sleep(0.01)
    with timer("logging"):
        pass
    seconds = timer.seconds()
    assert list(seconds) == ["learner", "logging"]  # PHASES order, the entered ones
    assert seconds["learner"] >= 0.02 and seconds["logging"] >= 0.0


def test_a_phase_counts_a_block_that_raises_and_an_unknown_phase_is_refused():
    timer = PhaseTimer()
    with pytest.raises(RuntimeError), timer("checkpoint"):
        time.sleep(0.01)
        raise RuntimeError("boom")
    assert timer.seconds()["checkpoint"] >= 0.01
    with pytest.raises(ValueError, match="phase='learning'; expected one of start_up"):
        with timer("learning"):
            pass


def test_train_writes_its_phase_seconds_into_the_summary(tiny_trained_run):
    timing = tiny_trained_run["timing"]
    assert set(timing) <= set(PHASES)
    assert {"start_up", "collection", "learner", "evaluation", "checkpoint"} <= set(timing)
    assert all(s >= 0.0 for s in timing.values()) and timing["learner"] > 0.0
    # the run's wall-clock starts with the loop, after the set-up and the first evaluation
    in_loop = sum(timing.values()) - timing["start_up"] - timing["evaluation"]
    assert in_loop <= tiny_trained_run["wall_clock_s"] + 0.01
    written = json.loads((Path(tiny_trained_run["run_dir"]) / "summary.json").read_text())
    assert written["timing"] == timing
