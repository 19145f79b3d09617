"""Configs: every group option composes; unknown keys and bad values fail fast, naming the key."""

from __future__ import annotations

import pytest
from hydra.errors import ConfigCompositionException, MissingConfigException

from marl_manip.envs import CarryConfig
from marl_manip.trainers.config import (
    ALGOS,
    AlgoConfig,
    CollectorConfig,
    ConfigError,
    EnvConfig,
    LoggerConfig,
    ReplayConfig,
    RewardConfig,
    TrainConfig,
    load_config,
)

GROUPS = {
    "algo": ALGOS,
    "env": (
        "sawyer2_kinematic",
        "sawyer2_dynamic",
        "sawyer3_kinematic",
        "sawyer4_kinematic",
        "sawyer6_kinematic",
        "planar2",
    ),
    "reward": ("rs1", "rs2"),
    "collector": ("sync", "multiprocess", "ray"),
    "logger": ("wandb", "csv", "tensorboard"),
}


@pytest.mark.parametrize("group,option", [(g, o) for g, opts in GROUPS.items() for o in opts])
def test_every_group_option_composes(group, option):
    cfg = load_config([f"{group}={option}"])
    node = getattr(cfg, group)
    if group == "collector":
        chosen = node.kind
    elif group == "logger":  # each logger option lists its own backend first (csv rides along)
        chosen = node.backends[0]
    else:
        chosen = node.name
    assert chosen == option, f"{group}={option} composed {chosen!r}"
    CarryConfig(**cfg.carry_kwargs())  # the env part is a valid task config


def test_defaults_are_the_paper_default_job():
    cfg = load_config()
    assert (cfg.algo.name, cfg.reward.name, cfg.env.name, cfg.collector.kind) == (
        "da_rl",
        "rs1",
        "sawyer2_kinematic",
        "sync",
    )
    assert cfg.logger.backends == ["wandb", "csv"] and cfg.logger.wandb_mode == "offline"
    assert cfg.run_dir == "runs/da_rl_rs1_sawyer2_kinematic_s0"


def test_dynamic_env_defaults_to_the_servo_state_and_kinematic_to_the_papers():
    dynamic, kinematic = load_config(["env=sawyer2_dynamic"]), load_config()
    assert (dynamic.env.dynamics, dynamic.env.observation) == ("dynamic", "servo")
    # Twice the control period at half the speed: the kinematic task's move per action.
    assert (dynamic.env.dt, dynamic.env.delta, dynamic.env.substeps) == (0.08, 0.5, 40)
    move = kinematic.env.delta * kinematic.env.dt
    assert dynamic.env.delta * dynamic.env.dt == move
    assert dynamic.env.dt / dynamic.env.substeps == kinematic.env.dt / kinematic.env.substeps
    assert (kinematic.env.dynamics, kinematic.env.observation) == ("kinematic", "paper")
    assert CarryConfig().observation == "paper"


def test_overrides_reach_the_config():
    cfg = load_config(
        [
            "algo=gt_rl",
            "reward=rs2",
            "seed=3",
            "algo.lr=0.01",
            "env.num_envs=8",
            "collector.frames_per_batch=80",
        ]
    )
    assert (cfg.algo.name, cfg.reward.name, cfg.seed, cfg.algo.lr, cfg.env.num_envs) == (
        "gt_rl",
        "rs2",
        3,
        0.01,
        8,
    )
    assert cfg.run_dir.endswith("gt_rl_rs2_sawyer2_kinematic_s3")


@pytest.mark.parametrize(
    "override,needle",
    [
        (
            "algo.lrr=0.1",
            "unknown config key 'algo.lrr' (did you mean 'algo.lr'?); the keys of algo",
        ),
        ("nonsense=1", "unknown config key 'nonsense'; expected one of: algo, env,"),
        ("env.robott=sawyer", "unknown config key 'env.robott' (did you mean 'env.robot'?)"),
    ],
)
def test_unknown_key_fails_in_one_line_naming_it(override, needle):
    with pytest.raises(ConfigError) as err:
        load_config([override])
    assert needle in str(err.value) and "\n" not in str(err.value), str(err.value)
    assert isinstance(err.value.__cause__, ConfigCompositionException)  # hydra's error kept


@pytest.mark.parametrize(
    "override,key",
    [("+bogus=1", "bogus"), ("+algo.bogus=1", "algo.bogus"), ("+env.colour=red", "env.colour")],
)
def test_added_key_fails_naming_it(override, key):
    # hydra's struct mode lets "+key=value" add a key; the schema check must still reject it
    with pytest.raises(ConfigError, match=f"^config key {key} is unknown; expected one of "):
        load_config([override])


def test_wrong_type_fails_naming_the_key():
    with pytest.raises(
        ConfigError, match="^config value algo.lr='fast' is invalid; expected a float$"
    ):
        load_config(["algo.lr=fast"])


def test_unknown_group_option_fails_listing_the_options():
    with pytest.raises(ConfigError) as err:
        load_config(["algo=ppo"])
    assert str(err.value) == (
        "unknown option algo=ppo; expected one of ['central_dqn', 'da_rl', 'gt_rl', 'qmix', 'vdn']"
    )
    assert isinstance(err.value.__cause__, MissingConfigException)


def test_unparsable_override_fails_naming_it():
    with pytest.raises(ConfigError, match="cannot parse override 'algo.lr'.*expected key=value"):
        load_config(["algo.lr"])


@pytest.mark.parametrize(
    "override,needle",
    [
        ("algo.lr=-1", "algo.lr"),
        ("algo.gamma=1.5", "algo.gamma"),
        ("algo.eps_start=0.01", "eps_start"),
        ("collector.frames_per_batch=17", "collector.frames_per_batch"),
        ("logger.backends=[wandb,mlflow]", "logger.backends"),
        ("episodes=0", "episodes"),
        ("env.robot=ur5", "unknown robot 'ur5'; expected one of"),
        ("algo.advantage_learning=1.0", r"algo.advantage_learning.*\[0, 1\)"),
        ("algo.hysteresis=0", r"algo.hysteresis.*\(0, 1\]"),
        (["algo=gt_rl", "algo.advantage_learning=0.5"], "0 unless algo.name is 'da_rl'"),
        ("algo.adam_eps=0", "algo.adam_eps"),
        ("device=cuda", r"^config value device='cuda' is invalid; expected 'cpu' \(the trainer"),
    ],
)
def test_bad_values_fail_naming_the_key(override, needle):
    with pytest.raises(ConfigError, match=needle):
        load_config(override if isinstance(override, list) else [override])
    assert issubclass(ConfigError, ValueError)  # callers catching ValueError keep working


def test_the_composed_default_job_is_the_dataclass_defaults():
    """One home for each default: the YAML files add nothing to the dataclasses for the default
    job, and each ``algo`` option is its row of ALGO_OPTIONS."""
    assert load_config() == TrainConfig()
    for name in ALGOS:
        assert load_config([f"algo={name}"]).algo == AlgoConfig.of(name), name


@pytest.mark.parametrize(
    "algo,share_params,pairwise_rank",
    [
        ("da_rl", False, None),
        ("gt_rl", False, 1),
        ("central_dqn", True, None),
        ("vdn", True, None),
        ("qmix", True, None),
    ],
)
def test_each_algo_trains_with_its_measured_settings(algo, share_params, pairwise_rank):
    for cfg in (load_config([f"algo={algo}"]).algo, AlgoConfig.of(algo)):
        assert (cfg.name, cfg.share_params, cfg.pairwise_rank) == (
            algo,
            share_params,
            pairwise_rank,
        )


def test_the_env_name_is_the_env_option_and_not_a_setting():
    assert load_config(["env=sawyer3_kinematic", "env.n_agents=3"]).env.name == "sawyer3_kinematic"
    with pytest.raises(ConfigError, match="^config key env.name is the env option's name.*env=OPT"):
        load_config(["env.name=foo"])


@pytest.mark.parametrize("override", ["hydra.run.dir=x", "+hydra.job.chdir=true", "hydra/help=x"])
def test_hydra_keys_are_refused(override):
    key = override.lstrip("+").partition("=")[0]
    with pytest.raises(ConfigError, match=f"^config key {key} is not a marl-manip setting"):
        load_config([override])


@pytest.mark.parametrize(
    "make,message",
    [
        (lambda: AlgoConfig(lr=-1), "config value algo.lr=-1 is invalid; expected a number > 0"),
        (lambda: AlgoConfig(name="ppo"), "config value algo.name='ppo' is invalid; expected one"),
        (lambda: EnvConfig(num_envs=0), "config value env.num_envs=0 is invalid; expected an int"),
        (lambda: RewardConfig(kappa=0.0), "config value reward.kappa=0.0 is invalid"),
        (lambda: CollectorConfig(num_workers=0), "config value collector.num_workers=0 is"),
        (lambda: ReplayConfig(capacity=0), "config value replay.capacity=0 is invalid"),
        (lambda: LoggerConfig(wandb_mode="on"), "config value logger.wandb_mode='on' is invalid"),
    ],
)
def test_each_sub_config_checks_its_own_values(make, message):
    """In Python too, not only through load_config: a sub-config is checked when it is made."""
    with pytest.raises(ConfigError) as err:
        make()
    assert str(err.value).startswith(message), str(err.value)
