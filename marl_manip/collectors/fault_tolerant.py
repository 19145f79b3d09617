"""``FaultTolerantCollector``: a collector that is rebuilt when one of its workers is lost.

A worker is *lost* when it stops for a reason outside the run: a ``"multiprocess"`` worker process
ended by a signal (SIGKILL, an out-of-memory kill), or a ``"ray"`` actor whose process or node died.
The wrapper then shuts the broken collector down, builds a new one through ``rebuild`` (which gives
it the policy's current weights, and fresh env seeds), warns in one line
(:class:`CollectorRestartWarning`) and goes on yielding batches. The batch being collected when the
loss came is never yielded, so a consumer counts only what was delivered, once; the episodes still
running in the old collector's envs are gone (``on_restart`` is called so that a consumer can drop
their partial returns). Every worker is rebuilt, not only the lost one: TorchRL's collectors have no
public way to replace one worker, and a rebuild is what a resumed run does anyway.

For Ray the wrapper recreates the actors itself rather than relying on Ray's actor
``max_restarts``: a restarted actor runs its constructor again with the arguments it was first given
(the policy as it was at the start, the first env seed, so it would replay the first episodes with
stale weights) and without the weight-sync receiver the collector registered after construction,
and the task in flight fails either way. Recreating costs one actor start and gives current weights.
The Ray runtime stays up across the rebuild: the survivors of the old collector are stopped first
(they would hold the CPUs the new actors need), the new collector joins the same runtime, and only
then does the old one let it go.

What is not a lost worker is a failure: an exception raised by the env (in this process, in a worker
process, which then exits with a status > 0, or in a Ray actor), a replacement that cannot be built
(a cluster whose live nodes have no room for its actors within ``make_collector``'s
``ray_start_timeout_s``), or a loss after ``max_restarts`` rebuilds. These raise
:class:`CollectorFailure` with a one-line message and the original error as ``__cause__``.

A worker lost while the driver waits for it to acknowledge a weight update (a window of
milliseconds per batch, from the kill to the moment its exit is visible) stalls that update for
TorchRL's ``WEIGHT_SYNC_TIMEOUT`` (60 s by default) before the loss is seen; the wrapper checks that
every worker process is alive before each update, so a loss during collection never does.
"""

from __future__ import annotations

import signal
import sys
import time
import warnings
from collections.abc import Callable, Iterator

import torch
from tensordict import TensorDictBase
from torchrl.collectors import BaseCollector

from marl_manip.checks import check_int

__all__ = ["CollectorFailure", "CollectorRestartWarning", "FaultTolerantCollector", "lost_worker"]

# A broken collector's surviving workers get this long to stop before they are terminated.
_BROKEN_SHUTDOWN_S = 2.0
# How long a Ray actor has to answer a liveness probe after an error.
_RAY_PROBE_S = 2.0


class CollectorRestartWarning(UserWarning):
    """A collector worker was lost and the collector was rebuilt (one line per restart)."""


class CollectorFailure(RuntimeError):
    """The collector cannot go on: the env raised, a worker was lost past ``max_restarts``, or a
    replacement could not be built. The message is one line; the original error is ``__cause__``."""


def lost_worker(error: BaseException, collector: BaseCollector) -> str | None:
    """A one-line description of the worker ``error`` says was lost, or ``None`` if it says
    something else (the env raised, a bug).

    Args:
        error: what iterating ``collector`` or updating its weights raised.
        collector: the collector that raised it; a ``"multiprocess"`` collector's worker processes
            (``collector.procs``) are read for their exit status.
    """
    codes = _exit_codes(collector)
    if any(code is not None and code > 0 for code in codes):  # a worker's own exception
        return None
    # Ended by a signal. TorchRL SIGTERMs the survivors of a failed worker: name another one first.
    killed = [
        (code == -signal.SIGTERM, i, -code) for i, code in enumerate(codes) if code and code < 0
    ]
    if killed:
        _, i, signum = min(killed)
        return f"collector worker {i} was lost (killed by signal {signum})"
    if "ray" in sys.modules:  # a Ray collector's errors come from Ray, which is then imported
        import ray.exceptions as rex

        if isinstance(error, _ray_losses()) and not isinstance(error, rex.RayTaskError):
            return f"a Ray collector actor was lost ({_first_line(error)})"
        # Other errors (a weight update's broken connection) may hide a dead actor: ask them all
        # (never with no actors: a Ray call would start a Ray runtime).
        actors = getattr(collector, "remote_collectors", None)
        if actors:
            return _dead_ray_actor(actors)
    return None


class FaultTolerantCollector:
    """Iterate ``collector``; when a worker is lost, rebuild it with ``rebuild()`` and go on.

    Args:
        collector: the TorchRL collector to start with (any kind of :func:`make_collector`; a
            ``"sync"`` one has no worker to lose, and only turns env errors into
            :class:`CollectorFailure`).
        rebuild: returns a new collector of the same kind, built from the policy as it is now
            (:func:`make_collector` pushes its current weights), seeded afresh.

    Keyword Args:
        max_restarts: how many losses are survived (``>= 0``); the next one raises
            :class:`CollectorFailure`.
        on_restart: called after each rebuild, before the first batch of the new collector (e.g. to
            drop the partial returns of the episodes that were in flight).

    Attributes:
        restarts: the rebuilds so far.

    Batches are the wrapped collector's (``[W, B, T]`` for ``W`` workers of ``B`` envs); iterating
    ends when the collector's ``total_frames`` does.

    Example (a ``"sync"`` collector of batches ``[B=4, T=2]``, random actions):
        >>> import functools
        >>> from tensordict.nn import TensorDictModule
        >>> from marl_manip.collectors import make_collector
        >>> from marl_manip.envs import CooperativeCarryEnv
        >>> make_env = functools.partial(CooperativeCarryEnv, num_envs=4, robot="planar3", seed=0)
        >>> env = make_env()
        >>> policy = TensorDictModule(lambda obs: env.action_spec.rand(),
        ...     in_keys=[("agents", "observation")], out_keys=[("agents", "action")])
        >>> build = functools.partial(make_collector, "sync", make_env, policy,
        ...     frames_per_batch=8, total_frames=16)
        >>> collector = FaultTolerantCollector(build(), build, max_restarts=2)
        >>> [batch.batch_size for batch in collector], collector.restarts
        ([torch.Size([4, 2]), torch.Size([4, 2])], 0)
        >>> collector.shutdown()
    """

    def __init__(
        self,
        collector: BaseCollector,
        rebuild: Callable[[], BaseCollector],
        *,
        max_restarts: int,
        on_restart: Callable[[], None] | None = None,
    ) -> None:
        if not callable(rebuild):
            raise TypeError(f"rebuild must be callable, got {type(rebuild).__name__}")
        check_int("max_restarts", max_restarts, minimum=0)
        self.max_restarts = max_restarts
        self.restarts = 0
        self._collector = collector
        self._rebuild = rebuild
        self._on_restart = on_restart
        self._batches = None  # iter(collector), on the first batch asked for

    def __iter__(self) -> Iterator[TensorDictBase]:
        if self._batches is None:
            self._batches = iter(self._collector)
        while True:
            try:
                batch = next(self._batches)
            except StopIteration:
                return
            except Exception as err:
                self._recover(err)
                continue
            yield batch

    def update_policy_weights_(self) -> None:
        """Push the policy's weights to the workers (a lost worker is replaced instead)."""
        try:
            for i, code in enumerate(_exit_codes(self._collector)):
                if code is not None:  # would stall the update until TorchRL's timeout
                    raise ChildProcessError(f"collector worker {i} exited with status {code}")
            self._collector.update_policy_weights_()
        except Exception as err:
            self._recover(err)  # the rebuilt collector starts from the current weights

    def shutdown(self) -> None:
        if self._collector is not None:
            threads = torch.get_num_threads()
            self._collector.shutdown()
            torch.set_num_threads(threads)  # TorchRL may change this process's threads on shutdown
            self._collector = None

    def _recover(self, error: Exception) -> None:
        """Rebuild after a lost worker (retrying while the attempts themselves lose workers), or
        raise :class:`CollectorFailure`."""
        while True:
            cause = lost_worker(error, self._collector)
            if cause is None:
                raise CollectorFailure(_failure(error, self._collector)) from error
            if self.restarts >= self.max_restarts:
                raise CollectorFailure(
                    f"{cause} after {self.restarts} restarts; collector.max_restarts="
                    f"{self.max_restarts} allows no more"
                ) from error
            self.restarts += 1
            start = time.perf_counter()
            try:
                self._replace()
            except Exception as rebuild_error:
                if lost_worker(rebuild_error, self._collector) is None:
                    raise CollectorFailure(
                        f"{cause}, and no replacement could be built: {_first_line(rebuild_error)}"
                    ) from rebuild_error
                error = rebuild_error  # the replacement lost a worker too: another restart
                continue
            warnings.warn(
                f"{cause}; collector rebuilt with the current policy weights in "
                f"{time.perf_counter() - start:.1f} s (restart {self.restarts} of at most "
                f"{self.max_restarts}); the episodes in flight were dropped",
                CollectorRestartWarning,
                stacklevel=3,
            )
            if self._on_restart is not None:
                self._on_restart()
            return

    def _replace(self) -> None:
        old, self._collector = self._collector, None
        threads = torch.get_num_threads()
        # A Ray collector's surviving actors would hold the resources the new ones need: stop them
        # first, and release the Ray runtime (old.shutdown) only once the new collector holds it.
        stop_actors = getattr(old, "stop_remote_collectors", None)
        if stop_actors is not None:
            stop_actors()
        elif old is not None:  # None after a rebuild that failed
            old.shutdown(timeout=_BROKEN_SHUTDOWN_S)
        try:
            self._collector = self._rebuild()
        finally:
            if stop_actors is not None:
                old.shutdown()
            torch.set_num_threads(threads)
        self._batches = iter(self._collector)


def _exit_codes(collector: BaseCollector | None) -> list[int | None]:
    """Each worker process's exit status (``None`` while it runs or once TorchRL closed it)."""
    codes = []
    for proc in getattr(collector, "procs", ()):
        try:
            codes.append(proc.exitcode)
        except ValueError:  # closed: TorchRL stops and closes the survivors of a failed worker
            codes.append(None)
    return codes


def _ray_losses() -> tuple[type[Exception], ...]:
    import ray.exceptions as rex

    return rex.RayActorError, rex.WorkerCrashedError, rex.NodeDiedError, rex.ObjectLostError


def _dead_ray_actor(actors: list) -> str | None:
    """A description of the first actor in ``actors`` that is dead, or ``None``; an actor still
    busy with a task after ``_RAY_PROBE_S`` counts as alive."""
    import ray

    probes = [actor.__ray_ready__.remote() for actor in actors]
    ray.wait(probes, num_returns=len(probes), timeout=_RAY_PROBE_S)
    for i, probe in enumerate(probes):
        try:
            ray.get(probe, timeout=0)
        except _ray_losses() as err:
            return f"Ray collector actor {i} was lost ({_first_line(err)})"
        except ray.exceptions.GetTimeoutError:
            pass
    return None


def _failure(error: BaseException, collector: BaseCollector | None) -> str:
    """One line for an error that is not a lost worker."""
    for i, code in enumerate(_exit_codes(collector)):
        if code is not None and code > 0:
            return (
                f"collector worker {i} exited with status {code} (an exception in the env or the "
                f"policy there; its traceback is above)"
            )
    cause = getattr(error, "cause", None)  # a Ray task error wraps the actor's exception
    if isinstance(cause, BaseException):
        return f"the env or the policy raised in a Ray collector actor: {_first_line(cause)}"
    return f"the env or the policy raised while collecting: {_first_line(error)}"


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0]}" if text else type(error).__name__
