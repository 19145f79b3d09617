"""The cooperative-carry task: robots' MJCF, scene, rewards, the composer task and the TorchRL env."""

from marl_manip.envs.action_sets import ACTION_SETS, increment_table
from marl_manip.envs.carry_env import CarryKeys, CooperativeCarryEnv
from marl_manip.envs.carry_task import TARGETS, CarryConfig, CooperativeCarry
from marl_manip.envs.rewards import (
    REWARD_STRUCTURES,
    carry_rewards,
    l1_distance,
    object_rotation_angle,
    posture_angle,
    rs1,
    rs2,
    system_reward,
)
from marl_manip.envs.scene import DYNAMICS, build_carry_scene

__all__ = [
    "ACTION_SETS",
    "DYNAMICS",
    "REWARD_STRUCTURES",
    "TARGETS",
    "CarryConfig",
    "CarryKeys",
    "CooperativeCarry",
    "CooperativeCarryEnv",
    "build_carry_scene",
    "carry_rewards",
    "increment_table",
    "l1_distance",
    "object_rotation_angle",
    "posture_angle",
    "rs1",
    "rs2",
    "system_reward",
]
