"""The cooperative-carry task: robots' MJCF, scene, rewards, composer task and the TorchRL env.

Importing the package registers the gymnasium id (:data:`GYM_ID`) and loads only the task's
config (:class:`CarryConfig` and its valid values); every other name imports its module, with
torch, TorchRL, MuJoCo and dm_control, when it is first used.
"""

from marl_manip.envs.carry_config import (
    ACTION_SETS,
    DYNAMICS,
    REWARD_STRUCTURES,
    TARGETS,
    CarryConfig,
)
from marl_manip.envs.registration import GYM_ID, register
from marl_manip.lazy_imports import lazy_attributes

register()

__getattr__, __dir__ = lazy_attributes(
    __name__,
    {
        "action_sets": ("increment_table",),
        "carry_env": ("CarryKeys", "CooperativeCarryEnv"),
        "carry_task": ("CooperativeCarry",),
        "evaluation": ("episode_outcomes", "success_ratio"),
        "gym_env": ("CentralizedCarryEnv",),
        "oracle": ("JacobianOracle",),
        "rendering": ("record_rollout", "rollout_frames", "write_video"),
        "rewards": (
            "carry_rewards",
            "l1_distance",
            "object_rotation_angle",
            "posture_angle",
            "rs1",
            "rs2",
            "system_reward",
        ),
        "scene": ("build_carry_scene",),
    },
)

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
