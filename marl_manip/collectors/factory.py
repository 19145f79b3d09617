"""``make_collector``: one call that builds TorchRL's one-process, multi-process or Ray collector.

Kinds and the layout of the batches they yield (``B`` = the env's own batch size, ``num_envs`` of
:class:`~marl_manip.envs.CooperativeCarryEnv`; ``W = num_workers``; time ``T`` is the last dim):

- ``"sync"``: :class:`~torchrl.collectors.Collector` in this process, batches ``[B, T]``.
- ``"multiprocess"``: :class:`~torchrl.collectors.MultiSyncCollector`, one process per worker,
  batches ``[W, B, T]`` (``cat_results="stack"``; row ``w`` is worker ``w``, every batch).
- ``"ray"``: :class:`~torchrl.collectors.distributed.RayCollector` (``sync=True``), one Ray actor
  per worker (the path to many machines), batches ``[W, B, T]`` in actor order.

Every batch holds exactly ``frames_per_batch`` frames (``batch.numel()``): the factory refuses a
``frames_per_batch`` that ``W * B`` does not divide, which TorchRL would silently round up.

Weight synchronisation: call ``collector.update_policy_weights_()`` after each optimiser step
(or exploration-schedule step). The next batch is then collected with the policy's current
parameters *and buffers*, so an :class:`~torchrl.modules.EGreedyModule`'s annealed ``eps`` travels
too. Per kind:

- ``"sync"``: the collector runs the policy object it was given (same device), so it sees in-place
  changes at once and ``update_policy_weights_()`` has nothing to copy (it copies when the
  collector's ``device`` differs from the policy's).
- ``"multiprocess"``: :class:`~torchrl.weight_update.SharedMemWeightSyncScheme` with
  ``atomic=True``: each worker keeps a private copy and sees new weights only after
  ``update_policy_weights_()``, never a half-written optimiser step.
- ``"ray"``: TorchRL's default :class:`~torchrl.weight_update.RayWeightSyncScheme`, private copies
  too. The factory pushes the initial weights once; with ``sync=True`` each batch is requested
  only after the previous one was consumed, so an update between two batches reaches the next.

Seeding (``seed``): worker ``i`` builds its env and calls ``env.set_seed(s_i)`` before the
collector's first reset, with TorchRL's seed chain ``s_0 = seed``,
``s_{i+1} = torchrl._utils.seed_generator(s_i)`` (:func:`worker_seeds`; what ``collector.set_seed``
would give, without its ``collector.reset()``). In a worker *process* (``"multiprocess"``,
``"ray"``) ``torch.manual_seed(s_i)`` is called as well, so exploration noise drawn there repeats;
the driver's global RNG is never touched. What repeats under the same ``seed``:

- ``"sync"``: the whole batch sequence, provided the driver's torch RNG is seeded too
  (``torch.manual_seed``; exploration and ``init_random_frames`` draw from it).
- ``"multiprocess"`` (tested) and ``"ray"`` (same mechanism, not tested for repeats): each worker's
  env resets and exploration noise, and the worker order inside a batch. Which batch a weight
  update reaches is fixed, since both kinds wait for every worker before the next request.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Callable

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl._utils import seed_generator
from torchrl.collectors import BaseCollector, Collector, MultiSyncCollector
from torchrl.envs import EnvBase
from torchrl.weight_update import SharedMemWeightSyncScheme

from marl_manip.checks import check_int
from marl_manip.collectors.ray_defaults import (
    DEFAULT_RAY_INIT_KWARGS,
    DEFAULT_RAY_REMOTE_CONFIG,
    DEFAULT_RAY_START_TIMEOUT_S,
)

__all__ = [
    "COLLECTOR_KINDS",
    "DEFAULT_RAY_INIT_KWARGS",
    "DEFAULT_RAY_REMOTE_CONFIG",
    "DEFAULT_RAY_START_TIMEOUT_S",
    "RayActorStartError",
    "SeededEnvFactory",
    "make_collector",
    "worker_seeds",
]

COLLECTOR_KINDS = ("sync", "multiprocess", "ray")

# RayCollector loops ``while collected_frames < total_frames``: TorchRL's "-1 = endless" would
# yield nothing there, so endless Ray collection asks for this many frames instead.
_RAY_ENDLESS_FRAMES = sys.maxsize


class RayActorStartError(RuntimeError):
    """A Ray collector's actors had not all started within ``ray_start_timeout_s``: no live node
    of the cluster had room for them. The actors were killed; the message is one line."""


@dataclasses.dataclass(frozen=True)
class SeededEnvFactory:
    """Picklable ``create_env_fn`` wrapper: build the env, then seed it (and a worker's torch RNG).

    Args:
        create_env_fn: returns an :class:`~torchrl.envs.EnvBase`.
        seed: passed to ``env.set_seed`` right after construction, before any reset.
        driver_pid: the process that built the wrapper. When called in another process (a
            collector worker), ``torch.manual_seed(seed)`` seeds that worker's exploration noise;
            in the driver the global RNG is left alone.

    Example:
        >>> import functools
        >>> from marl_manip.envs import CooperativeCarryEnv
        >>> fn = SeededEnvFactory(functools.partial(CooperativeCarryEnv, robot="planar3"), seed=7)
        >>> fn().reset()["agents", "observation"].shape
        torch.Size([1, 2, 14])
    """

    create_env_fn: Callable[[], EnvBase]
    seed: int
    driver_pid: int = dataclasses.field(default_factory=os.getpid)

    def __call__(self) -> EnvBase:
        env = self.create_env_fn()
        if not isinstance(env, EnvBase):
            raise TypeError(
                f"create_env_fn must return a torchrl EnvBase, got {type(env).__name__}"
            )
        env.set_seed(self.seed)
        if os.getpid() != self.driver_pid:
            torch.manual_seed(self.seed)
        return env


def worker_seeds(seed: int, num_workers: int) -> list[int]:
    """TorchRL's seed chain: ``[seed, seed_generator(seed), ...]``, ``num_workers`` distinct seeds.

    Example:
        >>> s = worker_seeds(0, 3)
        >>> s[0], len(set(s))
        (0, 3)
    """
    seeds = [int(seed)]
    for _ in range(num_workers - 1):
        seeds.append(seed_generator(seeds[-1]))
    return seeds


def make_collector(
    kind: str,
    create_env_fn: Callable[[], EnvBase],
    policy: TensorDictModuleBase,
    *,
    frames_per_batch: int,
    total_frames: int = -1,
    num_workers: int = 2,
    device: str | torch.device = "cpu",
    init_random_frames: int = 0,
    seed: int | None = None,
    ray_init_kwargs: dict | None = None,
    ray_remote_config: dict | None = None,
    ray_start_timeout_s: float = DEFAULT_RAY_START_TIMEOUT_S,
) -> BaseCollector:
    """Build a TorchRL collector of ``kind`` (see the module docstring for layouts and weight sync).

    Args:
        kind: one of :data:`COLLECTOR_KINDS` (``"sync"``, ``"multiprocess"``, ``"ray"``).
        create_env_fn: returns the env; picklable for ``"multiprocess"``/``"ray"`` (a
            ``functools.partial`` of the env class is).
        policy: the exploration policy (e.g.
            ``TensorDictSequential(q_net, QValueModule, EGreedyModule)``).

    Keyword Args:
        frames_per_batch: frames per yielded batch (``batch.numel()``); ``W * B`` must divide it.
        total_frames: stop after this many frames; ``-1`` (default) never stops. A positive value
            must be a multiple of ``frames_per_batch``.
        num_workers: processes (``"multiprocess"``) or Ray actors (``"ray"``); ``"sync"`` ignores it
            (but still checks it is ``>= 1``).
        device: where the policy runs and the batches are stored (``Collector(device=...)``).
        init_random_frames: the first ``ceil(init_random_frames / frames_per_batch)`` batches use
            TorchRL's random policy on the action spec instead of ``policy``.
        seed: seeds the envs, distinct per worker (see the module docstring); ``None`` keeps the
            seed ``create_env_fn`` gives (then every worker starts identically).
        ray_init_kwargs: ``ray.init`` arguments if Ray is not already running; defaults to
            :data:`DEFAULT_RAY_INIT_KWARGS`. The collector then owns that Ray runtime and
            ``collector.shutdown()`` stops it.
        ray_remote_config: ``ray.remote`` options per actor; defaults to
            :data:`DEFAULT_RAY_REMOTE_CONFIG` (``num_cpus=1``).
        ray_start_timeout_s: seconds the Ray actors have to start (placed on a live node and
            constructed; ``> 0``), at the first build and at each rebuild; defaults to
            :data:`DEFAULT_RAY_START_TIMEOUT_S`. An actor no live node has room for would otherwise
            wait for one forever, and so would the collector's constructor.

    Returns:
        A :class:`~torchrl.collectors.BaseCollector`: iterate it for batches; it has
        ``update_policy_weights_()`` and ``shutdown()``.

    Raises:
        ValueError: unknown ``kind``; ``frames_per_batch <= 0`` or not divisible by ``W * B``;
            ``total_frames`` neither ``-1`` nor a positive multiple of ``frames_per_batch``;
            ``num_workers < 1``; ``init_random_frames < 0``; more Ray actors' CPUs than
            ``ray.init``'s; ``ray_start_timeout_s`` not a finite number ``> 0``.
        RayActorStartError: some Ray actor had not started after ``ray_start_timeout_s``.
        TypeError: a non-callable ``create_env_fn``, a policy that is not a
            :class:`~tensordict.nn.TensorDictModuleBase`, a non-integer count or seed.

    Example (batch ``[B=4, T=2]``, keys from :class:`~marl_manip.envs.CarryKeys`):
        >>> import functools
        >>> from torch import nn
        >>> from tensordict.nn import TensorDictModule, TensorDictSequential
        >>> from torchrl.modules import QValueModule
        >>> from marl_manip.envs import CooperativeCarryEnv
        >>> make_env = functools.partial(CooperativeCarryEnv, num_envs=4, robot="planar3", seed=0)
        >>> env = make_env()
        >>> q_net = TensorDictModule(nn.Linear(14, env.num_actions),
        ...     in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")])
        >>> policy = TensorDictSequential(q_net, QValueModule(action_space=None,
        ...     spec=env.full_action_spec_unbatched, action_value_key=("agents", "action_value"),
        ...     out_keys=[("agents", "action"), ("agents", "action_value"),
        ...               ("agents", "chosen_action_value")]))
        >>> collector = make_collector("sync", make_env, policy, frames_per_batch=8, seed=0)
        >>> batch = next(iter(collector))
        >>> (batch.batch_size, batch["agents", "action"].shape,
        ...  batch["next", "agents", "reward"].shape)
        (torch.Size([4, 2]), torch.Size([4, 2, 2]), torch.Size([4, 2, 2, 1]))
        >>> collector.update_policy_weights_()  # after each optimiser step
        >>> collector.shutdown()
    """
    if not isinstance(kind, str) or kind not in COLLECTOR_KINDS:
        raise ValueError(f"kind must be one of {COLLECTOR_KINDS}, got {kind!r}")
    if not callable(create_env_fn):
        raise TypeError(f"create_env_fn must be callable, got {type(create_env_fn).__name__}")
    if not isinstance(policy, TensorDictModuleBase):
        raise TypeError(
            f"policy must be a tensordict.nn.TensorDictModuleBase, got {type(policy).__name__}"
        )
    check_int("frames_per_batch", frames_per_batch, minimum=1)
    check_int("num_workers", num_workers, minimum=1)
    check_int("init_random_frames", init_random_frames, minimum=0)
    check_int("total_frames", total_frames, minimum=-1)
    if total_frames == 0 or (total_frames > 0 and total_frames % frames_per_batch):
        raise ValueError(
            f"total_frames must be -1 (endless) or a positive multiple of frames_per_batch="
            f"{frames_per_batch}, got {total_frames}"
        )
    if seed is not None:
        check_int("seed", seed, minimum=0)
    if not _is_positive_seconds(ray_start_timeout_s):
        raise ValueError(
            f"ray_start_timeout_s must be a finite number of seconds > 0, got "
            f"{ray_start_timeout_s!r}"
        )

    workers = 1 if kind == "sync" else num_workers
    seeds = worker_seeds(seed, workers) if seed is not None else [None] * workers
    env_fns = [create_env_fn if s is None else SeededEnvFactory(create_env_fn, s) for s in seeds]
    common = {
        "frames_per_batch": frames_per_batch,
        "device": device,
        "init_random_frames": init_random_frames,
    }

    # Feed-forward Q policies need no InitTracker; TorchRL 0.15 warns (and 0.16 would add one).
    no_auto_transforms = {"auto_register_policy_transforms": False}
    if kind == "sync":
        env = env_fns[0]()  # built here: its batch size is checked before the collector resets it
        _check_divisible(frames_per_batch, 1, _env_batch_numel(env))
        return Collector(env, policy, total_frames=total_frames, **no_auto_transforms, **common)

    probe = create_env_fn()  # one throw-away env for the per-worker batch size
    envs_per_worker = _env_batch_numel(probe)
    probe.close()
    _check_divisible(frames_per_batch, num_workers, envs_per_worker)

    if kind == "multiprocess":
        return MultiSyncCollector(
            env_fns,
            policy,
            total_frames=total_frames,
            cat_results="stack",
            weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
            num_threads=torch.get_num_threads(),  # TorchRL would lower the caller's thread count
            **no_auto_transforms,
            **common,
        )

    common["collector_kwargs"] = no_auto_transforms  # for each actor's Collector
    common["start_timeout_s"] = ray_start_timeout_s
    return _make_ray_collector(
        env_fns, policy, total_frames, ray_init_kwargs, ray_remote_config, common
    )


def _make_ray_collector(env_fns, policy, total_frames, ray_init_kwargs, remote_config, common):
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # before Ray starts: no network calls
    from marl_manip.collectors.ray_start import StartBoundedRayCollector

    init_kwargs = dict(DEFAULT_RAY_INIT_KWARGS if ray_init_kwargs is None else ray_init_kwargs)
    remote_config = dict(DEFAULT_RAY_REMOTE_CONFIG if remote_config is None else remote_config)
    cluster_cpus, actor_cpus = init_kwargs.get("num_cpus"), remote_config.get("num_cpus", 1)
    if init_kwargs.get("address") is None and cluster_cpus is not None:
        # Actors that cannot fit: refuse them now, not after ray_start_timeout_s.
        if len(env_fns) * actor_cpus > cluster_cpus:
            raise ValueError(
                f"num_workers={len(env_fns)} Ray actors of num_cpus={actor_cpus} need "
                f"{len(env_fns) * actor_cpus} CPUs, "
                f"but ray_init_kwargs gives num_cpus={cluster_cpus}"
            )
    collector = StartBoundedRayCollector(
        env_fns,
        policy,
        total_frames=_RAY_ENDLESS_FRAMES if total_frames == -1 else total_frames,
        sync=True,
        ray_init_config=init_kwargs,
        remote_configs=remote_config,
        **common,
    )
    collector.update_policy_weights_()  # the actors start from the driver's current weights
    return collector


def _is_positive_seconds(value: object) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value > 0
    )


def _env_batch_numel(env: EnvBase) -> int:
    if not isinstance(env, EnvBase):
        raise TypeError(f"create_env_fn must return a torchrl EnvBase, got {type(env).__name__}")
    return max(env.batch_size.numel(), 1)


def _check_divisible(frames_per_batch: int, workers: int, envs_per_worker: int) -> None:
    per_batch_step = workers * envs_per_worker
    if frames_per_batch % per_batch_step:
        raise ValueError(
            f"frames_per_batch={frames_per_batch} must be a multiple of num_workers * env batch "
            f"size = {workers} * {envs_per_worker} = {per_batch_step} (one step of every env), "
            f"or TorchRL would round each batch up"
        )
