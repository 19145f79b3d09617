"""FaultTolerantCollector: a lost worker is replaced with the current weights; anything else, and a
loss past ``max_restarts``, is a one-line CollectorFailure."""

from __future__ import annotations

import functools
import os
import signal
import threading

import pytest

from marl_manip.collectors import (
    CollectorFailure,
    CollectorRestartWarning,
    FaultTolerantCollector,
    make_collector,
)
from marl_manip.envs import CooperativeCarryEnv

from .collector_helpers import ParamPolicy, actions_of, make_env


class ExplodingEnv(CooperativeCarryEnv):
    """The carry env, raising from its third step on."""

    def _step(self, tensordict):
        self.steps = getattr(self, "steps", 0) + 1
        if self.steps > 2:
            raise FloatingPointError("the simulation blew up")
        return super()._step(tensordict)


def test_an_env_exception_is_a_collector_failure_not_a_restart():
    make = functools.partial(ExplodingEnv, num_envs=2, robot="planar3", seed=0)
    pol = ParamPolicy(make())
    build = functools.partial(make_collector, "sync", make, pol.policy, frames_per_batch=4)
    collector = FaultTolerantCollector(build(), build, max_restarts=3)
    with pytest.raises(CollectorFailure, match="raised while collecting: FloatingPointError: the "):
        for _ in collector:
            pass
    assert collector.restarts == 0, "an env exception must not be retried as a lost worker"
    collector.shutdown()


@pytest.mark.parametrize(
    "kwargs, error",
    [({"max_restarts": -1}, ValueError), ({"max_restarts": 1.5}, TypeError)],
)
def test_bad_arguments_are_refused(kwargs, error):
    env = make_env()
    build = functools.partial(
        make_collector, "sync", make_env, ParamPolicy(env).policy, frames_per_batch=4
    )
    with pytest.raises(error, match="max_restarts"):
        FaultTolerantCollector(build(), build, **kwargs)
    with pytest.raises(TypeError, match="rebuild must be callable"):
        FaultTolerantCollector(build(), None, max_restarts=1)


def _kill_worker_while_collecting(collector: FaultTolerantCollector) -> None:
    """SIGKILL worker 0 of the wrapped multiprocess collector 0.2 s into the next batch request."""
    pid = collector._collector.procs[0].pid
    threading.Timer(0.2, os.kill, (pid, signal.SIGKILL)).start()


@pytest.mark.slow
def test_a_killed_worker_is_replaced_acting_with_the_current_weights():
    env = make_env()
    pol = ParamPolicy(env, action=1)
    build = functools.partial(
        make_collector, "multiprocess", make_env, pol.policy, frames_per_batch=4096, seed=0
    )
    collector = FaultTolerantCollector(build(), build, max_restarts=1)
    batches = iter(collector)
    try:
        assert actions_of(next(batches)) == {1}
        pol.set_action(4)  # an optimiser step not pushed to the workers
        _kill_worker_while_collecting(collector)
        with pytest.warns(
            CollectorRestartWarning, match=r"worker 0 was lost \(killed by signal 9\)"
        ):
            batch = next(batches)
        assert collector.restarts == 1
        assert actions_of(batch) == {4}, "the rebuilt workers should act with the current weights"
        _kill_worker_while_collecting(collector)
        with pytest.raises(CollectorFailure, match="after 1 restarts; collector.max_restarts=1"):
            next(batches)
    finally:
        collector.shutdown()
