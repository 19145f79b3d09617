"""The cooperative-carry task: robots' MJCF, scene, rewards, composer task and the TorchRL env."""

from marl_manip.envs.action_sets import ACTION_SETS, increment_table
from marl_manip.envs.carry_env import CarryKeys, CooperativeCarryEnv
from marl_manip.envs.carry_task import TARGETS, CarryConfig, CooperativeCarry
from marl_manip.envs.evaluation import episode_outcomes, success_ratio
from marl_manip.envs.gym_env import GYM_ID, CentralizedCarryEnv, register
from marl_manip.envs.oracle import JacobianOracle
from marl_manip.envs.rendering import record_rollout, rollout_frames, write_video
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

register()

__all__ = [
    "ACTION_SETS",
    "GYM_ID",
    "CentralizedCarryEnv",
    "JacobianOracle",
    "episode_outcomes",
    "record_rollout",
    "rollout_frames",
    "success_ratio",
    "write_video",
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
