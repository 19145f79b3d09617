"""Configs: every group option composes; unknown keys and bad values fail fast, naming the key."""

from __future__ import annotations

import pytest
from hydra.errors import ConfigCompositionException, MissingConfigException

from marl_manip.envs import CarryConfig
from marl_manip.trainers.config import ALGOS, ConfigError, load_config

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
    ],
)
def test_bad_values_fail_naming_the_key(override, needle):
    with pytest.raises(ConfigError, match=needle):
        load_config([override])
    assert issubclass(ConfigError, ValueError)  # callers catching ValueError keep working
