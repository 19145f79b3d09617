"""Wall-clock seconds per phase of a training run.

``timer = PhaseTimer()``; ``with timer("learner"): ...`` adds the block's ``time.perf_counter``
seconds to its phase, however often it is entered. ``timer.seconds()`` is the totals in
:data:`PHASES` order (the phases entered so far), rounded to the millisecond. Reading the clock
is the only thing it does: the run's numbers are the same with or without it.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["PHASES", "PhaseTimer"]

#: The phases :func:`~marl_manip.trainers.train.train` times: building the envs, networks, replay
#: and collector (and restoring a checkpoint); waiting for the collector's batches and counting
#: their episodes; storing and learning from them (updates, annealing, weight sync); evaluations;
#: checkpoints (latest and best); the logs and the progress bar; and shutting the collector,
#: logger and envs down.
PHASES = ("start_up", "collection", "learner", "evaluation", "checkpoint", "logging", "shut_down")


class PhaseTimer:
    """Sums the wall-clock seconds spent in each named phase (one of :data:`PHASES`)."""

    def __init__(self) -> None:
        self._seconds = dict.fromkeys(PHASES, 0.0)
        self._entered: set[str] = set()

    @contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        if phase not in self._seconds:
            raise ValueError(f"phase={phase!r}; expected one of {', '.join(PHASES)}")
        start = time.perf_counter()
        try:
            yield
        finally:
            self._seconds[phase] += time.perf_counter() - start
            self._entered.add(phase)

    def seconds(self) -> dict[str, float]:
        """``{phase: seconds}`` of the phases entered so far, in :data:`PHASES` order."""
        return {p: round(s, 3) for p, s in self._seconds.items() if p in self._entered}
