"""Evaluate or render a trained policy from its checkpoint."""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from marl_manip.envs import CooperativeCarryEnv, episode_outcomes, record_rollout
from marl_manip.trainers.algorithms import Algorithm, build_algorithm
from marl_manip.trainers.checkpoint import load_checkpoint
from marl_manip.trainers.config import TrainConfig, register_configs

__all__ = ["load_trained", "evaluate_checkpoint", "render_checkpoint"]


def load_trained(checkpoint: str | Path) -> tuple[TrainConfig, Algorithm]:
    """The run's config and its algorithm with the trained weights (policy ready to act)."""
    register_configs()
    state = load_checkpoint(checkpoint)
    cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainConfig), state["config"]))
    env = CooperativeCarryEnv(num_envs=1, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    alg.loss.load_state_dict(state["loss"])
    alg.policy.load_state_dict(state["policy"])
    env.close()
    return cfg, alg


def evaluate_checkpoint(
    checkpoint: str | Path, episodes: int = 100, seed: int = 12_345, video: str | Path | None = None
) -> dict:
    """Greedy success ratio (and mean system return) over ``episodes`` fresh episodes."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    cfg, alg = load_trained(checkpoint)
    env = CooperativeCarryEnv(num_envs=episodes, seed=seed, **cfg.carry_kwargs())
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = episode_outcomes(env, alg.policy)
    env.close()
    result = {
        "checkpoint": str(checkpoint),
        "episodes": episodes,
        "success_ratio": float(out["success"].float().mean()),
        "system_return": float(out["system_return"].mean()),
        "mean_length": float(out["length"].float().mean()),
    }
    if video is not None:
        result["video"] = str(render_checkpoint(checkpoint, video, seed=seed))
    return result


def render_checkpoint(checkpoint: str | Path, out: str | Path, seed: int = 0) -> Path:
    """One greedy episode of the trained policy, written to ``out`` (``.mp4`` or ``.gif``)."""
    cfg, alg = load_trained(checkpoint)
    env = CooperativeCarryEnv(num_envs=1, seed=seed, **cfg.carry_kwargs())
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        path = record_rollout(env, out, alg.policy)
    env.close()
    return path
