"""Structured training configs: every default lives here, registered in hydra's ConfigStore.

The YAML files under ``configs/`` (shipped inside the package as ``marl_manip/configs``) only
override these dataclasses; hydra composes them in struct mode, so an unknown key or a value of the
wrong type is an error naming the key before anything starts, and
:meth:`TrainConfig.__post_init__` (run by :func:`load_config`) rejects out-of-range values the
same way.

Groups: ``algo`` (``da_rl``, ``gt_rl``, ``central_dqn``, ``vdn``, ``qmix``), ``env``
(``sawyer2_kinematic``, ``sawyer2_dynamic``, ``sawyer3_kinematic``, ``sawyer4_kinematic``,
``sawyer6_kinematic``, ``planar2``), ``reward``
(``rs1``, ``rs2``), ``collector`` (``sync``, ``multiprocess``, ``ray``), ``logger`` (``wandb``,
``csv``, ``tensorboard``).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from marl_manip.checks import is_int
from marl_manip.envs import CarryConfig

__all__ = [
    "ALGOS",
    "ConfigError",
    "LOGGER_BACKENDS",
    "AlgoConfig",
    "CollectorConfig",
    "EnvConfig",
    "LoggerConfig",
    "ReplayConfig",
    "RewardConfig",
    "TrainConfig",
    "config_error",
    "load_config",
    "merge_config",
    "register_configs",
]

ALGOS = ("da_rl", "gt_rl", "central_dqn", "vdn", "qmix")
LOGGER_BACKENDS = ("wandb", "csv", "tensorboard")


class ConfigError(ValueError):
    """A config the run cannot use: an unknown key or group option, a value of the wrong type or out
    of range, an override that does not parse. The message is one line naming the key (or the
    override) and what was expected; the underlying hydra/omegaconf error, if any, is its
    ``__cause__``."""


def _check(condition: bool, key: str, value, expected: str) -> None:
    if not condition:
        raise ConfigError(f"config value {key}={value!r} is invalid; expected {expected}")


def _positive(key: str, value) -> None:
    _check(
        isinstance(value, int | float) and math.isfinite(value) and value > 0,
        key,
        value,
        "a number > 0",
    )


#: :class:`~marl_manip.envs.CarryConfig` fields held by :class:`RewardConfig`, not ``EnvConfig``.
_REWARD_FIELDS = ("reward", "kappa", "kappas")


def _structured_type(annotation):
    """The annotation OmegaConf can hold: a tuple ``tuple[X, ...]`` (optional or not) is a list."""
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType) and type(None) in args:
        (inner,) = (arg for arg in args if arg is not type(None))
        return _structured_type(inner) | None
    if typing.get_origin(annotation) is tuple:
        return list[args[0]]
    return annotation


def _env_config_fields() -> list[tuple]:
    """``name``, ``num_envs``, then every CarryConfig field but the reward's, with its default."""
    hints = typing.get_type_hints(CarryConfig)
    fields = [
        ("name", str, field(default="sawyer2_kinematic")),
        ("num_envs", int, field(default=16)),
    ]
    for task_field in dataclasses.fields(CarryConfig):
        if task_field.name not in _REWARD_FIELDS:
            annotation = _structured_type(hints[task_field.name])
            fields.append((task_field.name, annotation, field(default=task_field.default)))
    return fields


EnvConfig = dataclasses.make_dataclass("EnvConfig", _env_config_fields())
EnvConfig.__module__ = __name__  # importable by name (pickling, hydra's ConfigStore)
EnvConfig.__doc__ = """The task and the number of parallel instances.

``name`` (the env option) and ``num_envs``, then every :class:`~marl_manip.envs.CarryConfig` field
except the reward's (``reward``, ``kappa``, ``kappas`` are :class:`RewardConfig`), with
CarryConfig's defaults; tuples are lists here (``action_joints``)."""


@dataclass
class RewardConfig:
    """RS-1 (eq. 1) or RS-2 (eq. 2); ``kappa = kappa_1 + kappa_2`` (RS-1 splits it evenly unless
    ``kappas`` is given)."""

    name: str = CarryConfig.reward
    kappa: float = CarryConfig.kappa
    kappas: list[float] | None = CarryConfig.kappas


@dataclass
class AlgoConfig:
    """Learner and exploration. ``hidden``: MLP widths; ``utd``: gradient updates per collected
    batch."""

    name: str = "da_rl"
    gamma: float = 0.95
    lr: float = 1e-3
    # The learning rate anneals linearly from lr to lr_end (null: a constant lr) over
    # lr_anneal_frames collected frames (null: eps_anneal_frames, with epsilon).
    lr_end: float | None = None
    lr_anneal_frames: int | None = None
    hidden: list[int] = field(default_factory=lambda: [128, 128])
    share_params: bool = True
    batch_size: int = 256
    utd: int = 8
    loss_function: str = "smooth_l1"
    double_dqn: bool = True
    value_estimator: str = "td0"  # td0 | td1 | td_lambda
    lmbda: float = 0.9
    target_update: str = "soft"  # soft (Polyak, tau) | hard (copy every target_update_interval)
    target_update_interval: int = 100  # updates between hard copies
    tau: float = 0.01  # soft update rate
    max_grad_norm: float = 10.0
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_anneal_frames: int = 40_000
    # GT-RL
    nash_method: str = "auto"
    nash_selection: str = "welfare"
    double_nash: bool = False
    act_sample: bool = False  # act on a sample of the equilibrium strategy instead of its argmax
    # GT-RL's joint-action value: "full" table (|A|^N per agent, N-player stage game), "pairwise"
    # (u^k(a_k) + sum_j f^kj(a_k, a_j), polymatrix stage game) or "auto" (full while |A|^N is at
    # most trainers.algorithms.FULL_MAX_JOINT_ACTIONS, else pairwise; full is refused beyond it)
    joint_q: str = "auto"
    # The pairwise Q's pair tables: null (free A x A tables) or their rank R >= 1 (each table
    # sum_r l_r(a_k) m_r(a_j), DCG's low-rank payoffs; PairwiseQNet(rank=R))
    pairwise_rank: int | None = None
    # The pairwise stage game's search (solve_polymatrix's random_starts and max_iter): cheaper
    # than the solver's defaults (8, 2000), measured in BENCHMARKS.md ("GT-RL pairwise").
    polymatrix_random_starts: int = 2  # best-response starts beside the two deterministic ones
    polymatrix_max_iter: int = 50  # fictitious-play iterations where no pure equilibrium is found
    # QMIX
    mixing_embed_dim: int = 32


@dataclass
class CollectorConfig:
    """``kind``: sync (one process), multiprocess (``num_workers`` processes) or ray.

    A ``multiprocess`` worker or Ray actor that is lost (killed, its node gone) is replaced, up to
    ``max_restarts`` times in a run; the episodes it had in flight are dropped.

    ``kind=ray`` runs ``num_workers`` collector actors, each reserving ``ray_num_cpus`` CPUs and
    ``ray_num_gpus`` GPUs; the learner stays in the launching process. ``ray_address=None`` starts
    a local 2-CPU Ray; ``"auto"`` or ``"host:port"`` joins an existing cluster (``ray start``).
    """

    kind: str = "sync"
    frames_per_batch: int = 320
    num_workers: int = 2
    init_random_frames: int = 1_280  # a multiple of frames_per_batch (TorchRL rounds up to one)
    max_restarts: int = 3  # lost workers survived (each rebuilds the collector); then the run stops
    ray_address: str | None = None
    ray_num_cpus: float = 1.0
    ray_num_gpus: float = 0.0

    def ray_kwargs(self) -> dict:
        """The ``ray_init_kwargs`` and ``ray_remote_config`` arguments of ``make_collector``."""
        init = None  # make_collector's local default
        if self.ray_address is not None:
            init = {"address": self.ray_address, "log_to_driver": False}
        remote = {"num_cpus": self.ray_num_cpus, "num_gpus": self.ray_num_gpus}
        return {"ray_init_kwargs": init, "ray_remote_config": remote}


@dataclass
class ReplayConfig:
    capacity: int = 100_000
    storage: str = "lazy_tensor"  # lazy_tensor | lazy_memmap
    sampler: str = "uniform"  # uniform | prioritized
    alpha: float = 0.6
    beta: float = 0.4
    in_checkpoint: bool = True  # save the buffer's contents with each checkpoint


@dataclass
class LoggerConfig:
    """``backends`` from :data:`LOGGER_BACKENDS`; wandb runs with ``wandb_mode`` (default
    offline)."""

    backends: list[str] = field(default_factory=lambda: ["wandb", "csv"])
    project: str = "marl-manip"
    wandb_mode: str = "offline"
    video: bool = True  # an evaluation video at the end of training (rendered offscreen)
    log_every_batches: int = 1


@dataclass
class TrainConfig:
    """One training run. Budgets are in episodes (the paper's unit)."""

    algo: AlgoConfig = MISSING
    env: EnvConfig = MISSING
    reward: RewardConfig = MISSING
    collector: CollectorConfig = MISSING
    logger: LoggerConfig = MISSING
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    seed: int = 0
    episodes: int = 3_000
    eval_every_episodes: int = 200
    eval_episodes: int = 32
    checkpoint_every_episodes: int = 500
    run_dir: str = "runs/${algo.name}_${reward.name}_${env.name}_s${seed}"
    resume: bool = False
    # A checkpoint whose network and target-network weights start this run (optimiser, replay,
    # exploration and counters start fresh); a resumed run's own checkpoint takes precedence.
    init_from: str | None = None
    device: str = "cpu"
    torch_threads: int = 1
    progress: bool = True

    def __post_init__(self) -> None:
        a, e, c, r = self.algo, self.env, self.collector, self.replay
        _check(a.name in ALGOS, "algo.name", a.name, f"one of {ALGOS}")
        for key, value in {
            "algo.lr": a.lr,
            "algo.tau": a.tau,
            "algo.max_grad_norm": a.max_grad_norm,
            "reward.kappa": self.reward.kappa,
        }.items():
            _positive(key, value)
        _check(0 <= a.gamma < 1, "algo.gamma", a.gamma, "a discount in [0, 1)")
        lr_end_ok = isinstance(a.lr_end, int | float) and not isinstance(a.lr_end, bool)
        _check(
            a.lr_end is None or (lr_end_ok and a.lr_end > 0),
            "algo.lr_end",
            a.lr_end,
            "null (a constant learning rate) or a number > 0",
        )
        _check(
            a.lr_anneal_frames is None or (is_int(a.lr_anneal_frames) and a.lr_anneal_frames >= 1),
            "algo.lr_anneal_frames",
            a.lr_anneal_frames,
            "null (eps_anneal_frames) or an int >= 1",
        )
        _check(
            0 <= a.eps_end <= a.eps_start <= 1,
            "algo.eps_end/eps_start",
            (a.eps_end, a.eps_start),
            "0 <= eps_end <= eps_start <= 1",
        )
        _check(
            a.target_update in ("hard", "soft"),
            "algo.target_update",
            a.target_update,
            "'hard' or 'soft'",
        )
        _check(
            a.value_estimator in ("td0", "td1", "td_lambda"),
            "algo.value_estimator",
            a.value_estimator,
            "one of ('td0', 'td1', 'td_lambda')",
        )
        _check(
            a.joint_q in ("auto", "full", "pairwise"),
            "algo.joint_q",
            a.joint_q,
            "one of ('auto', 'full', 'pairwise')",
        )
        _check(
            a.loss_function in ("l1", "l2", "smooth_l1"),
            "algo.loss_function",
            a.loss_function,
            "one of ('l1', 'l2', 'smooth_l1')",
        )
        for key, value in {
            "algo.batch_size": a.batch_size,
            "algo.utd": a.utd,
            "algo.target_update_interval": a.target_update_interval,
            "algo.eps_anneal_frames": a.eps_anneal_frames,
            "algo.polymatrix_max_iter": a.polymatrix_max_iter,
            "env.num_envs": e.num_envs,
            "collector.frames_per_batch": c.frames_per_batch,
            "collector.num_workers": c.num_workers,
            "replay.capacity": r.capacity,
            "episodes": self.episodes,
            "eval_every_episodes": self.eval_every_episodes,
            "eval_episodes": self.eval_episodes,
            "checkpoint_every_episodes": self.checkpoint_every_episodes,
            "torch_threads": self.torch_threads,
        }.items():
            _check(is_int(value) and value >= 1, key, value, "an int >= 1")
        _check(
            is_int(a.polymatrix_random_starts) and a.polymatrix_random_starts >= 0,
            "algo.polymatrix_random_starts",
            a.polymatrix_random_starts,
            "an int >= 0",
        )
        _check(
            is_int(c.max_restarts) and c.max_restarts >= 0,
            "collector.max_restarts",
            c.max_restarts,
            "an int >= 0 (lost collector workers survived per run)",
        )
        _check(
            a.pairwise_rank is None or (is_int(a.pairwise_rank) and a.pairwise_rank >= 1),
            "algo.pairwise_rank",
            a.pairwise_rank,
            "null (full pair tables) or an int >= 1",
        )
        _check(
            all(h >= 1 for h in a.hidden) and len(a.hidden) > 0,
            "algo.hidden",
            a.hidden,
            "a non-empty list of positive widths",
        )
        _check(
            c.frames_per_batch % e.num_envs == 0,
            "collector.frames_per_batch",
            c.frames_per_batch,
            f"a multiple of env.num_envs={e.num_envs}",
        )
        for key, value in {
            "collector.ray_num_cpus": c.ray_num_cpus,
            "collector.ray_num_gpus": c.ray_num_gpus,
        }.items():
            _check(math.isfinite(value) and value >= 0, key, value, "a finite number >= 0")
        _check(
            c.ray_address is None or c.ray_address.strip() != "",
            "collector.ray_address",
            c.ray_address,
            "null (start a local Ray), 'auto' or 'host:port' of a running cluster",
        )
        bad = [b for b in self.logger.backends if b not in LOGGER_BACKENDS]
        _check(
            not bad, "logger.backends", self.logger.backends, f"a list drawn from {LOGGER_BACKENDS}"
        )
        _check(
            self.logger.wandb_mode in ("offline", "online", "disabled"),
            "logger.wandb_mode",
            self.logger.wandb_mode,
            "'offline', 'online' or 'disabled'",
        )
        from marl_manip.envs.carry_task import CarryConfig  # the task's own checks, now not later

        try:
            CarryConfig(**self.carry_kwargs())
        except ValueError as exc:
            raise ConfigError(f"config env/reward is invalid: {exc}") from exc

    def carry_kwargs(self) -> dict:
        """Keyword arguments of :class:`~marl_manip.envs.CooperativeCarryEnv` (no ``num_envs``)."""
        env = dataclasses.asdict(self.env)
        env.pop("name")
        env.pop("num_envs")
        if env["action_joints"] is not None:
            env["action_joints"] = tuple(env["action_joints"])
        kappas = self.reward.kappas
        return {
            **env,
            "reward": self.reward.name,
            "kappa": self.reward.kappa,
            "kappas": tuple(kappas) if kappas is not None else None,
        }


def register_configs() -> ConfigStore:
    """Register the schemas: ``base_config`` and one ``base`` node per group (YAML extends them)."""
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=TrainConfig)
    for group, node in (
        ("algo", AlgoConfig),
        ("env", EnvConfig),
        ("reward", RewardConfig),
        ("collector", CollectorConfig),
        ("logger", LoggerConfig),
    ):
        cs.store(group=group, name="base", node=node)
    return cs


def config_error(exc: Exception) -> ConfigError:
    """The one-line :class:`ConfigError` for a hydra/omegaconf error ``exc`` (an unknown key or
    group option, a wrong type, a missing value, an override that does not parse)."""
    import difflib
    import re

    from hydra.errors import MissingConfigException, OverrideParseException
    from omegaconf.errors import (
        ConfigAttributeError,
        ConfigKeyError,
        MissingMandatoryValue,
        OmegaConfBaseException,
        ValidationError,
    )

    first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    if isinstance(exc, MissingConfigException) and exc.missing_cfg_file:
        group, _, option = exc.missing_cfg_file.partition("/")
        options = [o for o in exc.options or () if o != "base"]
        return ConfigError(f"unknown option {group}={option}; expected one of {options}")
    if isinstance(exc, OverrideParseException):
        reason = str(exc).strip().splitlines()[1:2]
        return ConfigError(
            f"{first_line.replace('Error parsing', 'cannot parse')}"
            f"{f' ({reason[0]})' if reason else ''}; expected key=value, e.g. algo.lr=0.001"
        )
    cause = exc
    while cause is not None and not (
        isinstance(cause, OmegaConfBaseException) and getattr(cause, "full_key", None)
    ):
        cause = cause.__cause__
    if cause is None:
        return ConfigError(first_line)
    key, msg = cause.full_key, str(cause.msg).strip().splitlines()[0]
    if isinstance(cause, ConfigKeyError | ConfigAttributeError):
        schema = getattr(cause, "object_type", None)
        prefix, _, name = key.rpartition(".")
        valid = (
            [f.name for f in dataclasses.fields(schema)] if dataclasses.is_dataclass(schema) else []
        )
        close = [
            f"{prefix}.{c}" if prefix else c for c in difflib.get_close_matches(name, valid, 1)
        ]
        where = f"the keys of {prefix} are" if prefix else "expected one of"
        return ConfigError(
            f"unknown config key {key!r}"
            + (f" (did you mean {close[0]!r}?)" if close else "")
            + (f"; {where}: {', '.join(valid)}" if valid else "")
        )
    if isinstance(cause, MissingMandatoryValue):
        return ConfigError(f"config value {key} is missing; expected {key}=...")
    if isinstance(cause, ValidationError):
        found = re.match(r"Value '(.*)' of type '\w+' could not be converted to (\w+)", msg)
        if found:
            kind = {"Integer": "an int", "Float": "a float", "Boolean": "true or false"}.get(
                found[2], f"a {found[2].lower()}"
            )
            return ConfigError(f"config value {key}={found[1]!r} is invalid; expected {kind}")
    return ConfigError(f"config value {key} is invalid: {msg}")


def _reject_unknown_keys(node, schema: type, prefix: str = "") -> None:
    """Struct mode still lets a ``+key=value`` override add a key; reject any key of ``node``
    that the dataclass ``schema`` (recursively) does not declare."""
    declared = {f.name for f in dataclasses.fields(schema)}
    hints = typing.get_type_hints(schema)
    for key in node:
        if key not in declared:
            raise ConfigError(
                f"config key {prefix}{key} is unknown; expected one of {sorted(declared)}"
            )
        child = hints[key]
        if dataclasses.is_dataclass(child):
            _reject_unknown_keys(node[key], child, f"{prefix}{key}.")


def load_config(
    overrides: list[str] | tuple[str, ...] = (), config_name: str = "config"
) -> TrainConfig:
    """Compose ``config_name`` (from the packaged ``marl_manip/configs``) with hydra-style
    ``overrides`` (``["algo=gt_rl", "reward=rs2", "seed=3"]``) and return the validated
    :class:`TrainConfig`.

    Raises:
        ConfigError: an unknown key or group option, a value of the wrong type or out of range, an
            override that does not parse (one line naming it; the hydra error is its cause).
    """
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    register_configs()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module="marl_manip.configs", version_base="1.3"):
            cfg = compose(config_name=config_name, overrides=list(overrides))
        _reject_unknown_keys(cfg, TrainConfig)
        return OmegaConf.to_object(cfg)
    except (HydraException, OmegaConfBaseException) as exc:
        raise config_error(exc) from exc


def merge_config(saved: dict, overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """A run's saved config (``dataclasses.asdict`` of a :class:`TrainConfig`, as checkpoints store
    it) with dotted ``key=value`` overrides (``["env.dynamics=dynamic"]``) applied and validated.

    Raises:
        ConfigError: as :func:`load_config`.
    """
    from omegaconf.errors import OmegaConfBaseException

    for pair in overrides:
        if "=" not in pair:
            raise ConfigError(f"cannot parse override {pair!r}; expected key=value")
    try:
        merged = OmegaConf.merge(
            OmegaConf.structured(TrainConfig), saved, OmegaConf.from_dotlist(list(overrides))
        )
        return OmegaConf.to_object(merged)
    except OmegaConfBaseException as exc:
        raise config_error(exc) from exc
