"""Evaluate, render or export a trained policy from its checkpoint, in its own env or with env
overrides.

``checkpoint`` is a run's checkpoint, a run directory (its latest), a file written by
:func:`export_policy` (the policy's weights and config alone, no replay), or a run's ``best.pt``
(the same, from its best evaluation so far).

``overrides`` (``["env.dynamics=dynamic"]``) change the task a checkpoint is evaluated on, key by
key over the config it was trained with: a kinematic-trained policy evaluated in physics is
``evaluate_checkpoint(path, overrides=["env.dynamics=dynamic"])``. Only ``env.*`` and ``reward.*``
keys may change (the networks are the checkpoint's); a change that alters the observation or action
shapes (``env.n_agents``, ``env.target``, ``env.actions``) fails when the weights are loaded.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from marl_manip.envs import CooperativeCarryEnv, episode_outcomes, record_rollout
from marl_manip.trainers.algorithms import Algorithm, build_algorithm
from marl_manip.trainers.checkpoint import CHECKPOINT_NAME, load_checkpoint, save_checkpoint
from marl_manip.trainers.config import ConfigError, TrainConfig, merge_config, register_configs
from marl_manip.trainers.weights import init_weights, network_weights

__all__ = [
    "BEST_NAME",
    "EVAL_OVERRIDE_GROUPS",
    "EXPORT_NAME",
    "checkpoint_path",
    "load_trained",
    "evaluate_checkpoint",
    "export_policy",
    "policy_state",
    "render_checkpoint",
]

EXPORT_NAME = "policy.pt"
BEST_NAME = "best.pt"  # the policy of a run's best evaluation so far, written by training

EVAL_OVERRIDE_GROUPS = ("env", "reward")  # the config groups an evaluation may change


def checkpoint_path(checkpoint: str | Path) -> Path:
    """``checkpoint`` itself, or for a run directory its latest checkpoint."""
    path = Path(checkpoint)
    return path / CHECKPOINT_NAME if path.is_dir() else path


def load_trained(
    checkpoint: str | Path, overrides: list[str] | tuple[str, ...] = ()
) -> tuple[TrainConfig, Algorithm]:
    """The run's config (with ``overrides`` applied) and its algorithm with the trained weights
    (policy ready to act). ``checkpoint``: a checkpoint file or a run directory (its latest).

    Raises:
        FileNotFoundError: no checkpoint at ``checkpoint``.
        CheckpointError: the file is not a complete, safe checkpoint (see
            :func:`~marl_manip.trainers.checkpoint.load_checkpoint`).
        ConfigError: an override outside :data:`EVAL_OVERRIDE_GROUPS`, an unknown key, a bad value,
            or an override that changes the networks' shapes.
    """
    register_configs()
    for pair in overrides:
        if pair.partition("=")[0].partition(".")[0] not in EVAL_OVERRIDE_GROUPS:
            raise ConfigError(
                f"cannot override {pair!r} when evaluating a checkpoint; expected env.KEY=VALUE "
                "or reward.KEY=VALUE (the networks are the checkpoint's)"
            )
    checkpoint = checkpoint_path(checkpoint)
    state = load_checkpoint(checkpoint)
    cfg = merge_config(state["config"], overrides)
    env = CooperativeCarryEnv(num_envs=1, **cfg.carry_kwargs())
    alg = build_algorithm(cfg, env)
    # The networks alone, shape-checked: the rest of the loss's state (the value estimator's gamma)
    # is the config's, and an exported policy carries only the networks.
    init_weights(alg.loss, state, cfg, origin=str(checkpoint))
    alg.policy.load_state_dict(state["policy"])
    alg.sync_acting_network()
    env.close()
    return cfg, alg


def export_policy(checkpoint: str | Path, out: str | Path | None = None) -> Path:
    """Write the policy of ``checkpoint`` (file or run directory) for sharing: its config,
    counters, the online and target networks and the acting policy's state, without the replay,
    optimiser or RNG states. ``eval``, ``render`` and ``init_from`` take the file. ``out`` defaults
    to ``policy.pt`` beside the checkpoint. Returns the path written.
    """
    checkpoint = checkpoint_path(checkpoint)
    state = load_checkpoint(checkpoint)
    out = checkpoint.with_name(EXPORT_NAME) if out is None else Path(out)
    if out.resolve() == checkpoint.resolve():
        raise ValueError(f"out={str(out)!r} would overwrite the checkpoint it exports")
    return save_checkpoint(policy_state(state), out, keep_previous=False)


def policy_state(state: dict) -> dict:
    """What :func:`export_policy` writes from a checkpoint's ``state``: its config, counters,
    acting policy and networks (the ``*_params`` entries of ``loss``, online and target)."""
    exported = {part: state[part] for part in ("config", "counters", "policy")}
    exported["loss"] = network_weights(state["loss"])
    return exported


def evaluate_checkpoint(
    checkpoint: str | Path,
    episodes: int = 100,
    seed: int = 12_345,
    video: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
) -> dict:
    """Greedy success ratio (and mean system return) over ``episodes`` fresh episodes, in the env
    the checkpoint was trained in with ``overrides`` applied (the result lists them)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    cfg, alg = load_trained(checkpoint, overrides)
    env = CooperativeCarryEnv(num_envs=episodes, seed=seed, **cfg.carry_kwargs())
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = episode_outcomes(env, alg.greedy_policy)
    env.close()
    result = {
        "checkpoint": str(checkpoint_path(checkpoint)),
        "overrides": list(overrides),
        "dynamics": cfg.env.dynamics,
        "episodes": episodes,
        "success_ratio": float(out["success"].float().mean()),
        "system_return": float(out["system_return"].mean()),
        "mean_length": float(out["length"].float().mean()),
    }
    if video is not None:
        result["video"] = str(render_checkpoint(checkpoint, video, seed=seed, overrides=overrides))
    return result


def render_checkpoint(
    checkpoint: str | Path,
    out: str | Path,
    seed: int = 0,
    overrides: list[str] | tuple[str, ...] = (),
) -> Path:
    """One greedy episode of the trained policy (env ``overrides`` as in
    :func:`evaluate_checkpoint`), written to ``out`` (``.mp4`` or ``.gif``)."""
    cfg, alg = load_trained(checkpoint, overrides)
    env = CooperativeCarryEnv(num_envs=1, seed=seed, **cfg.carry_kwargs())
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        path = record_rollout(env, out, alg.greedy_policy)
    env.close()
    return path
