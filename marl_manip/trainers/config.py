"""Structured training configs: every default lives here, registered in hydra's ConfigStore.

``TrainConfig()`` is the default job (``marl-manip train`` with no arguments). The ``algo`` group's
options are :data:`ALGO_OPTIONS` (each algorithm's values where they differ from
:class:`AlgoConfig`'s); the YAML files of the other groups under ``configs/`` (shipped inside the
package as ``marl_manip/configs``) only override these dataclasses. Hydra composes them in struct
mode, so an unknown key or a value of the wrong type is an error naming the key before anything
starts, and :meth:`TrainConfig.__post_init__` (run by :func:`load_config`) rejects out-of-range
values the same way.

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
from omegaconf import OmegaConf, open_dict

from marl_manip.checks import is_int, is_real
from marl_manip.collectors.ray_defaults import DEFAULT_RAY_START_TIMEOUT_S
from marl_manip.envs.carry_config import CarryConfig

__all__ = [
    "ALGOS",
    "ALGO_OPTIONS",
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
    "group_options",
    "load_config",
    "merge_config",
    "override_keys",
    "register_configs",
]

LOGGER_BACKENDS = ("wandb", "csv", "tensorboard")
#: ``wandb.init`` arguments that ``logger.wandb_kwargs`` may not give: those with a key of their
#: own (``logger.project``, ``logger.wandb_*``) and those of the run (its id, resume, directory).
WANDB_INIT_MANAGED = ("project", "entity", "group", "tags", "mode", "id", "resume", "dir")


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


def _counts(values: dict) -> None:
    """Each ``{key: value}`` an int >= 1."""
    for key, value in values.items():
        _check(is_int(value) and value >= 1, key, value, "an int >= 1")


def _one_of(key: str, value, options: tuple[str, ...]) -> None:
    _check(value in options, key, value, f"one of {options}")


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


def _check_env(self) -> None:
    _counts({"env.num_envs": self.num_envs})  # the task's own: TrainConfig, with the reward's


EnvConfig = dataclasses.make_dataclass(
    "EnvConfig", _env_config_fields(), namespace={"__post_init__": _check_env}
)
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

    def __post_init__(self) -> None:
        _positive("reward.kappa", self.kappa)


@dataclass
class AlgoConfig:
    """Learner and exploration, with DA-RL's values (the default job's); :data:`ALGO_OPTIONS` holds
    where each other algorithm differs (:meth:`of` builds its config). ``hidden``: MLP widths;
    ``utd``: gradient updates per collected batch."""

    name: str = "da_rl"
    gamma: float = 0.95
    lr: float = 1e-3
    # Adam's epsilon, added to the root of its second-moment estimate: far above the gradients'
    # scale, the steps shrink with the gradients; far below it (torch's 1e-8), each step is about
    # lr whatever the TD error left.
    adam_eps: float = 1e-8
    # The learning rate anneals linearly from lr to lr_end (null: a constant lr) over
    # lr_anneal_frames collected frames (null: eps_anneal_frames, with epsilon). 40,000 frames, as
    # epsilon's default: where epsilon anneals faster (15,000 on two planar arms), a rate annealed
    # with it ends at 0.9 on 5 of 10 seeds instead of 9 (BENCHMARKS.md, "Reach and hold").
    lr_end: float | None = 1e-4
    lr_anneal_frames: int | None = 40_000
    hidden: list[int] = field(default_factory=lambda: [128, 128])
    # One network per robot (false) or one shared by all, the agent index in its input (true).
    # One per robot learns where a shared one does not (6 Sawyers), is not worse on RS-1 at 2, and
    # helps RS-2, whose robots have unrelated rewards: see BENCHMARKS.md, section "Scaling".
    share_params: bool = False
    # DA-RL, VDN, QMIX: each robot's Q network is dueling (a state value plus mean-centred
    # advantages, modules.DuelingHead) instead of one output per action.
    dueling: bool = False
    # DA-RL and GT-RL: minibatches of 2048 with the learning rate annealed to 1e-4 hold what they
    # reach on two Sawyers on 15 and 14 of 20 seeds, 256 at a constant 1e-3 on 1 and 3 of 10, and
    # reach sooner; 4096 holds as 2048 does (BENCHMARKS.md, section "Reach and hold"). The
    # baselines keep 256 at a constant rate.
    batch_size: int = 2048
    utd: int = 8
    # Each hidden layer of the Q networks normalized (LayerNorm without affine parameters) before
    # its ReLU (AgentMLP's layer_norm). On two Sawyers GT-RL and DA-RL hold with it on 18 and 16 of
    # 20 seeds, 14 and 15 without (BENCHMARKS.md, section "Reach and hold"): within chance, and
    # not measured on the other tasks, so off by default.
    layer_norm: bool = False
    loss_function: str = "smooth_l1"
    # DA-RL: the loss's weight on negative TD errors (hysteretic Q-learning, IndependentQLoss's
    # hysteresis); 1 is plain Q-learning.
    hysteresis: float = 1.0
    # The network the exploring policy acts on while collecting: "online" (the network being
    # trained) or "target" (DA-RL, GT-RL: the target network, a Polyak average of the online one
    # over about 1/tau updates, copied into the policy after each batch's updates).
    acting_network: str = "online"
    # The network the greedy policy acts on (evaluations, best.pt, eval, render): the same choices.
    eval_network: str = "online"
    # DA-RL: advantage learning's alpha in [0, 1) (IndependentQLoss's advantage_learning); 0 is
    # the Q-learning target.
    advantage_learning: float = 0.0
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
    # than the solver's defaults (8, 2000); its cost and accuracy on the learner's stage games are
    # in BENCHMARKS.md, section "GT-RL pairwise".
    polymatrix_random_starts: int = 2  # best-response starts beside the two deterministic ones
    polymatrix_max_iter: int = 50  # fictitious-play iterations where no pure equilibrium is found
    # QMIX
    mixing_embed_dim: int = 32

    def __post_init__(self) -> None:
        _check(self.name in ALGOS, "algo.name", self.name, f"one of {ALGOS}")
        for key in ("lr", "adam_eps", "tau", "max_grad_norm"):
            _positive(f"algo.{key}", getattr(self, key))
        _check(0 <= self.gamma < 1, "algo.gamma", self.gamma, "a discount in [0, 1)")
        _check(
            is_real(self.hysteresis) and 0 < self.hysteresis <= 1,
            "algo.hysteresis",
            self.hysteresis,
            "a number in (0, 1] (1: plain Q-learning)",
        )
        _check(
            self.hysteresis == 1 or self.name == "da_rl",
            "algo.hysteresis",
            self.hysteresis,
            "1 unless algo.name is 'da_rl' (hysteresis is for DA-RL's independent learners)",
        )
        _check(
            is_real(self.advantage_learning) and 0 <= self.advantage_learning < 1,
            "algo.advantage_learning",
            self.advantage_learning,
            "a number in [0, 1) (0: the Q-learning target)",
        )
        _check(
            self.advantage_learning == 0 or self.name == "da_rl",
            "algo.advantage_learning",
            self.advantage_learning,
            "0 unless algo.name is 'da_rl' (IndependentQLoss's advantage_learning)",
        )
        _check(
            not self.dueling or self.name in ("da_rl", "vdn", "qmix"),
            "algo.dueling",
            self.dueling,
            "false unless algo.name is 'da_rl', 'vdn' or 'qmix' (their per-robot Q networks)",
        )
        for key in ("acting_network", "eval_network"):
            value = getattr(self, key)
            _check(
                value == "online" or (value == "target" and self.name in ("da_rl", "gt_rl")),
                f"algo.{key}",
                value,
                "'online', or 'target' with algo.name 'da_rl' or 'gt_rl'",
            )
        _check(
            self.lr_end is None or (is_real(self.lr_end) and self.lr_end > 0),
            "algo.lr_end",
            self.lr_end,
            "null (a constant learning rate) or a number > 0",
        )
        _check(
            self.lr_anneal_frames is None
            or (is_int(self.lr_anneal_frames) and self.lr_anneal_frames >= 1),
            "algo.lr_anneal_frames",
            self.lr_anneal_frames,
            "null (eps_anneal_frames) or an int >= 1",
        )
        _check(
            0 <= self.eps_end <= self.eps_start <= 1,
            "algo.eps_end/eps_start",
            (self.eps_end, self.eps_start),
            "0 <= eps_end <= eps_start <= 1",
        )
        _check(
            self.target_update in ("hard", "soft"),
            "algo.target_update",
            self.target_update,
            "'hard' or 'soft'",
        )
        _one_of("algo.value_estimator", self.value_estimator, ("td0", "td1", "td_lambda"))
        _one_of("algo.joint_q", self.joint_q, ("auto", "full", "pairwise"))
        _one_of("algo.loss_function", self.loss_function, ("l1", "l2", "smooth_l1"))
        keys = ("batch_size", "utd", "target_update_interval", "eps_anneal_frames")
        _counts({f"algo.{key}": getattr(self, key) for key in (*keys, "polymatrix_max_iter")})
        _check(
            is_int(self.polymatrix_random_starts) and self.polymatrix_random_starts >= 0,
            "algo.polymatrix_random_starts",
            self.polymatrix_random_starts,
            "an int >= 0",
        )
        _check(
            self.pairwise_rank is None or (is_int(self.pairwise_rank) and self.pairwise_rank >= 1),
            "algo.pairwise_rank",
            self.pairwise_rank,
            "null (full pair tables) or an int >= 1",
        )
        _check(
            all(h >= 1 for h in self.hidden) and len(self.hidden) > 0,
            "algo.hidden",
            self.hidden,
            "a non-empty list of positive widths",
        )

    @classmethod
    def of(cls, name: str) -> AlgoConfig:
        """The config of the ``algo`` option ``name`` (``algo=NAME`` on the command line)."""
        if name not in ALGO_OPTIONS:
            raise ConfigError(f"unknown option algo={name}; expected one of {sorted(ALGO_OPTIONS)}")
        return cls(name=name, **ALGO_OPTIONS[name])


# The baselines' learner: one network shared by the robots (VDN's and QMIX's per-agent Q),
# minibatches of 256 at a constant learning rate.
_BASELINE_OPTIONS = {"share_params": True, "batch_size": 256, "lr_end": None}

#: The ``algo`` group's options: each algorithm's values where they differ from
#: :class:`AlgoConfig`'s (DA-RL's), the one home of per-algorithm settings (registered by
#: :func:`register_configs`, so ``algo=gt_rl`` and ``AlgoConfig.of("gt_rl")`` are the same config).
ALGO_OPTIONS: dict[str, dict] = {
    # DA-RL: independent Q-learning, one Q-network per robot (the paper's distributed learner).
    "da_rl": {},
    # GT-RL: Nash-Q on a joint-action Q (algo.joint_q: full table for 2 robots, pairwise/polymatrix
    # stage game from 3), one network per robot (each its own trunk, utility and pair heads), as
    # DA-RL. pairwise_rank 1: each pair table f^kj(a_k, a_j) = l(a_k) m(a_j) (DCG's low-rank
    # payoffs), a 165-wide head per robot at 6 arms instead of 1,140, which learns as free tables
    # do at a smaller update cost (BENCHMARKS.md, sections "GT-RL pairwise" and "Scaling"); null
    # gives free 15 x 15 pair tables.
    "gt_rl": {"pairwise_rank": 1},
    "central_dqn": dict(_BASELINE_OPTIONS),
    "vdn": dict(_BASELINE_OPTIONS),
    "qmix": dict(_BASELINE_OPTIONS),
}
ALGOS = tuple(ALGO_OPTIONS)


@dataclass
class CollectorConfig:
    """``kind``: sync (one process), multiprocess (``num_workers`` processes) or ray.

    A ``multiprocess`` worker or Ray actor that is lost (killed, its node gone) is replaced, up to
    ``max_restarts`` times in a run; the episodes it had in flight are dropped.

    ``kind=ray`` runs ``num_workers`` collector actors, each reserving ``ray_num_cpus`` CPUs and
    ``ray_num_gpus`` GPUs; the learner stays in the launching process. ``ray_address=None`` starts
    a local 2-CPU Ray; ``"auto"`` or ``"host:port"`` joins an existing cluster (``ray start``).
    The actors have ``ray_start_timeout_s`` seconds to start, at the start and after each restart;
    past it (no live node has room for them, e.g. the only worker node was lost) the run stops.
    """

    kind: str = "sync"
    frames_per_batch: int = 320
    num_workers: int = 2
    init_random_frames: int = 1_280  # a multiple of frames_per_batch (TorchRL rounds up to one)
    max_restarts: int = 3  # lost workers survived (each rebuilds the collector); then the run stops
    ray_address: str | None = None
    ray_num_cpus: float = 1.0
    ray_num_gpus: float = 0.0
    ray_start_timeout_s: float = DEFAULT_RAY_START_TIMEOUT_S

    def __post_init__(self) -> None:
        _counts(
            {
                "collector.frames_per_batch": self.frames_per_batch,
                "collector.num_workers": self.num_workers,
            }
        )
        _check(
            is_int(self.max_restarts) and self.max_restarts >= 0,
            "collector.max_restarts",
            self.max_restarts,
            "an int >= 0 (lost collector workers survived per run)",
        )
        for key in ("ray_num_cpus", "ray_num_gpus"):
            value = getattr(self, key)
            _check(
                math.isfinite(value) and value >= 0,
                f"collector.{key}",
                value,
                "a finite number >= 0",
            )
        _check(
            math.isfinite(self.ray_start_timeout_s) and self.ray_start_timeout_s > 0,
            "collector.ray_start_timeout_s",
            self.ray_start_timeout_s,
            "a finite number of seconds > 0 (how long the Ray collector actors have to start)",
        )
        _check(
            self.ray_address is None or self.ray_address.strip() != "",
            "collector.ray_address",
            self.ray_address,
            "null (start a local Ray), 'auto' or 'host:port' of a running cluster",
        )

    def ray_kwargs(self) -> dict:
        """The ``ray_init_kwargs``, ``ray_remote_config`` and ``ray_start_timeout_s`` arguments of
        ``make_collector``."""
        init = None  # make_collector's local default
        if self.ray_address is not None:
            init = {"address": self.ray_address, "log_to_driver": False}
        remote = {"num_cpus": self.ray_num_cpus, "num_gpus": self.ray_num_gpus}
        return {
            "ray_init_kwargs": init,
            "ray_remote_config": remote,
            "ray_start_timeout_s": self.ray_start_timeout_s,
        }


@dataclass
class ReplayConfig:
    capacity: int = 100_000
    storage: str = "lazy_tensor"  # lazy_tensor | lazy_memmap
    sampler: str = "uniform"  # uniform | prioritized
    alpha: float = 0.6
    beta: float = 0.4
    in_checkpoint: bool = True  # save the buffer's contents with each checkpoint

    def __post_init__(self) -> None:
        _counts({"replay.capacity": self.capacity})


@dataclass
class LoggerConfig:
    """``backends`` from :data:`LOGGER_BACKENDS`; wandb runs with ``wandb_mode`` (default offline;
    a ``WANDB_MODE`` set in the environment wins), named ``{algo}_{reward}_{env}_s{seed}_{id}``,
    in ``wandb_group`` (``None``: the env's name; a sweep's runs: the sweep's name), job type the
    algo, tagged ``algo=``, ``reward=``, ``env=``, ``n_agents=``, ``dynamics=`` and
    ``wandb_tags`` (see :class:`~marl_manip.trainers.run_logger.RunLogger`)."""

    backends: list[str] = field(default_factory=lambda: ["wandb", "csv"])
    project: str = "marl-manip"
    wandb_mode: str = "offline"
    wandb_group: str | None = None
    wandb_tags: list[str] = field(default_factory=list)  # beside the five the run sets
    wandb_entity: str | None = None  # None: wandb's default entity
    # More wandb.init arguments (notes, name, job_type, settings, ...); not the ones set above
    # or the run's own (WANDB_INIT_MANAGED)
    wandb_kwargs: dict[str, typing.Any] = field(default_factory=dict)
    video: bool = True  # an evaluation video at the end of training (rendered offscreen)
    log_every_batches: int = 1

    def __post_init__(self) -> None:
        bad = [b for b in self.backends if b not in LOGGER_BACKENDS]
        _check(not bad, "logger.backends", self.backends, f"a list drawn from {LOGGER_BACKENDS}")
        _check(
            self.wandb_mode in ("offline", "online", "disabled"),
            "logger.wandb_mode",
            self.wandb_mode,
            "'offline', 'online' or 'disabled'",
        )


@dataclass
class TrainConfig:
    """One training run. Budgets are in episodes (the paper's unit). ``TrainConfig()`` is the
    default job, the config ``marl-manip train`` composes with no arguments."""

    algo: AlgoConfig = field(default_factory=AlgoConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    seed: int = 0
    episodes: int = 3_000
    eval_every_episodes: int = 200
    eval_episodes: int = 32
    checkpoint_every_episodes: int = 500
    run_dir: str | None = None  # None: runs/{algo.name}_{reward.name}_{env.name}_s{seed}
    resume: bool = False
    # A checkpoint whose network and target-network weights start this run (optimiser, replay,
    # exploration and counters start fresh); a resumed run's own checkpoint takes precedence.
    init_from: str | None = None
    device: str = "cpu"
    torch_threads: int = 1
    progress: bool = True

    def __post_init__(self) -> None:
        """The run's own values and those across sub-configs (each sub-config checks its own)."""
        if self.run_dir is None:
            self.run_dir = f"runs/{self.algo.name}_{self.reward.name}_{self.env.name}_s{self.seed}"
        _counts(
            {
                key: getattr(self, key)
                for key in (
                    "episodes",
                    "eval_every_episodes",
                    "eval_episodes",
                    "checkpoint_every_episodes",
                    "torch_threads",
                )
            }
        )
        _check(
            self.device == "cpu",
            "device",
            self.device,
            "'cpu' (the trainer runs its networks, replay and envs on the CPU)",
        )
        _check(
            self.collector.frames_per_batch % self.env.num_envs == 0,
            "collector.frames_per_batch",
            self.collector.frames_per_batch,
            f"a multiple of env.num_envs={self.env.num_envs}",
        )
        managed = sorted(k for k in self.logger.wandb_kwargs if k in WANDB_INIT_MANAGED)
        _check(
            not managed,
            "logger.wandb_kwargs",
            self.logger.wandb_kwargs,
            f"no key of {WANDB_INIT_MANAGED} (the run sets them; logger.project, "
            "logger.wandb_entity, logger.wandb_group, logger.wandb_tags, logger.wandb_mode)",
        )
        _check(
            all(0 < len(tag) <= 64 for tag in self.logger.wandb_tags),
            "logger.wandb_tags",
            self.logger.wandb_tags,
            "tags of 1 to 64 characters (wandb's limit)",
        )
        try:  # the task's own checks, now not later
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
    for name in ALGO_OPTIONS:
        cs.store(group="algo", name=name, node=AlgoConfig.of(name))
    return cs


def group_options(group: str) -> list[str]:
    """The options of a config group (``"algo"``: :data:`ALGO_OPTIONS`; the others: their YAML
    files under ``marl_manip/configs/GROUP``), sorted."""
    from importlib import resources

    if group == "algo":
        return sorted(ALGO_OPTIONS)
    folder = resources.files("marl_manip.configs").joinpath(group)
    return sorted(p.stem for p in folder.iterdir() if p.name.endswith(".yaml"))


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
        _reject_unsettable(override_keys(overrides))
        with initialize_config_module(config_module="marl_manip.configs", version_base="1.3"):
            cfg = compose(
                config_name=config_name, overrides=list(overrides), return_hydra_config=True
            )
        with open_dict(cfg):
            cfg.env.name = cfg.hydra.runtime.choices.env  # the env option's name
            del cfg["hydra"]
        _reject_unknown_keys(cfg, TrainConfig)
        return OmegaConf.to_object(cfg)
    except (HydraException, OmegaConfBaseException) as exc:
        raise config_error(exc) from exc


def override_keys(overrides: list[str] | tuple[str, ...]) -> list[str]:
    """The key (``algo.lr``) or group (``algo``) each hydra override sets, in order (``+``, ``++``
    and ``~`` stripped).

    Raises:
        ConfigError: an override that does not parse.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import OverrideParseException

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except OverrideParseException as exc:
        raise config_error(exc) from exc
    return [o.key_or_group for o in parsed]


def _reject_unsettable(keys: list[str]) -> None:
    """``hydra.*``: hydra only composes the config here (its launcher, run directory and logging
    are not used); ``env.name``: the env option's name, not a setting."""
    for key in keys:
        if key == "hydra" or key.startswith(("hydra.", "hydra/")):
            raise ConfigError(
                f"config key {key} is not a marl-manip setting (hydra only composes the config); "
                "expected a key of marl-manip train --help, e.g. run_dir=DIR for the run directory"
            )
        if key == "env.name":
            raise ConfigError(
                "config key env.name is the env option's name (it names the run directory); "
                f"expected env=OPTION, one of {group_options('env')}"
            )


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
