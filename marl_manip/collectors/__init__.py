"""Data collection and replay: factories for TorchRL's collectors and replay buffers.

- :func:`make_collector`: ``"sync"`` (:class:`~torchrl.collectors.Collector`), ``"multiprocess"``
  (:class:`~torchrl.collectors.MultiSyncCollector`) or ``"ray"``
  (:class:`~torchrl.collectors.distributed.RayCollector`), policy weights kept in sync through
  ``collector.update_policy_weights_()``; Ray actors that do not start within
  ``ray_start_timeout_s`` (no live node has room) raise :class:`RayActorStartError`.
- :class:`FaultTolerantCollector`: wraps one of them; a lost worker process or Ray actor is
  replaced by a rebuilt collector (current weights) and iteration goes on.
- :func:`make_replay_buffer`: a seeded ``TensorDictReplayBuffer`` on a lazy tensor or memmap
  storage, uniform or (where TorchRL's C++ extension loads) prioritized sampling;
  :func:`replay_state` / :func:`load_replay_state`: its checkpoint state, written rows only.

Importing the package loads only the Ray defaults (:mod:`~marl_manip.collectors.ray_defaults`);
every other name imports its module, with torch and TorchRL, when it is first used.
"""

from marl_manip.collectors.ray_defaults import (
    DEFAULT_RAY_INIT_KWARGS,
    DEFAULT_RAY_REMOTE_CONFIG,
    DEFAULT_RAY_START_TIMEOUT_S,
)
from marl_manip.lazy_imports import lazy_attributes

__getattr__, __dir__ = lazy_attributes(
    __name__,
    {
        "factory": (
            "COLLECTOR_KINDS",
            "RayActorStartError",
            "SeededEnvFactory",
            "make_collector",
            "worker_seeds",
        ),
        "fault_tolerant": (
            "CollectorFailure",
            "CollectorRestartWarning",
            "FaultTolerantCollector",
            "lost_worker",
        ),
        "replay": (
            "REPLAY_SAMPLERS",
            "REPLAY_STORAGES",
            "UniformReplayBuffer",
            "load_replay_state",
            "make_replay_buffer",
            "prioritized_replay_available",
            "prioritized_replay_unavailable_reason",
            "replay_state",
        ),
    },
)

__all__ = [
    "COLLECTOR_KINDS",
    "CollectorFailure",
    "CollectorRestartWarning",
    "FaultTolerantCollector",
    "DEFAULT_RAY_INIT_KWARGS",
    "DEFAULT_RAY_REMOTE_CONFIG",
    "DEFAULT_RAY_START_TIMEOUT_S",
    "REPLAY_SAMPLERS",
    "REPLAY_STORAGES",
    "RayActorStartError",
    "SeededEnvFactory",
    "UniformReplayBuffer",
    "load_replay_state",
    "lost_worker",
    "make_collector",
    "make_replay_buffer",
    "prioritized_replay_available",
    "prioritized_replay_unavailable_reason",
    "replay_state",
    "worker_seeds",
]
