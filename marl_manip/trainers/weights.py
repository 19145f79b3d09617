"""Network weights from a checkpoint into a built algorithm, shape-checked, with a one-line error.

A checkpoint's ``"loss"`` entry is its loss module's ``state_dict``. Its network weights are the
``*_params`` entries: the value network and its target (``value_network_params``,
``target_value_network_params``), and for VDN/QMIX the per-agent network, the mixer and their
targets. :func:`init_weights` (``init_from=<checkpoint>`` in training) copies exactly those, online
and target, into a freshly built algorithm; nothing else crosses over: not the optimiser's moments,
the replay buffer, epsilon's annealing, the counters, the RNG states nor the value estimator's
settings (``gamma`` is the new run's). The acting policy shares its parameters with the loss module,
so it acts with the loaded weights too.
"""

from __future__ import annotations

import dataclasses

import torch
from torchrl.objectives import LossModule

from marl_manip.trainers.config import ConfigError, TrainConfig

__all__ = ["network_weights", "check_compatible", "check_same_function", "init_weights"]


def network_weights(loss_state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The online and target network weights of a loss ``state_dict`` (its ``*_params`` entries)."""
    return {k: v for k, v in loss_state.items() if k.partition(".")[0].endswith("_params")}


def _flat(config: dict, groups: tuple[str, ...] = ("algo", "env")) -> dict[str, object]:
    return {f"{g}.{k}": v for g in groups for k, v in config.get(g, {}).items()}


def check_compatible(
    source: dict[str, torch.Tensor],
    target: dict[str, torch.Tensor],
    origin: str,
    source_config: dict | None = None,
    target_config: dict | None = None,
) -> None:
    """Raise a one-line :class:`ConfigError` unless ``source`` has every key of ``target`` with the
    same shape (both: :func:`network_weights` dicts). ``origin`` names the checkpoint; the two runs'
    configs, when given, let the message name the ``algo.*``/``env.*`` settings that differ."""

    def online_first(keys) -> list[str]:
        return sorted(keys, key=lambda k: (k.startswith("target_"), k))

    missing = online_first(target.keys() - source.keys())
    mismatched = [
        f"{k} is {list(source[k].shape)} there, {list(target[k].shape)} here"
        for k in online_first(target.keys() & source.keys())
        if source[k].shape != target[k].shape
    ]
    if not (missing or mismatched):
        return
    problem = (
        f"{len(mismatched)} weight shape(s) differ, e.g. {mismatched[0]}"
        if mismatched
        else f"{len(missing)} weight(s) of this run's networks are missing there, e.g. {missing[0]}"
    )
    differ = ""
    if source_config is not None and target_config is not None:
        old, new = _flat(source_config), _flat(target_config)
        keys = [k for k in new if k not in ("env.name", "env.num_envs") and old.get(k) != new[k]]
        if keys:
            differ = "; settings that differ (there -> here): " + ", ".join(
                f"{k}={old.get(k)!r} -> {new[k]!r}" for k in keys
            )
    raise ConfigError(
        f"checkpoint {origin!r} does not fit this run's networks: {problem}{differ}; expected a "
        "checkpoint of the same algorithm, network widths and observation/action sizes"
    )


# Settings that change what the networks compute but not their weights' shapes: a saved config
# without one ran with the value given here (the networks before the setting existed).
FUNCTION_SETTINGS = {"layer_norm": False}


def check_same_function(source_config: dict | None, cfg: TrainConfig, origin: str) -> None:
    """Raise a one-line :class:`ConfigError` when the checkpoint's networks compute another
    function than this run's from the same weights (a :data:`FUNCTION_SETTINGS` entry differs)."""
    saved = (source_config or {}).get("algo", {})
    for key, before in FUNCTION_SETTINGS.items():
        there, here = saved.get(key, before), getattr(cfg.algo, key)
        if there != here:
            raise ConfigError(
                f"checkpoint {origin!r} was trained with algo.{key}={there!r}, this run has "
                f"algo.{key}={here!r}: the same weights compute another function; expected "
                f"algo.{key}={there!r}"
            )


def init_weights(loss: LossModule, checkpoint: dict, cfg: TrainConfig, origin: str) -> list[str]:
    """Copy the network and target-network weights of ``checkpoint`` (a loaded checkpoint dict)
    into ``loss``; returns the keys copied.

    Raises:
        ConfigError: the checkpoint's networks do not have this run's keys and shapes (the message
            names the first mismatch and the ``algo.*``/``env.*`` settings that differ), or compute
            another function from them (:func:`check_same_function`).
    """
    own = loss.state_dict()
    source = network_weights(checkpoint["loss"])
    target = network_weights(own)
    check_compatible(source, target, origin, checkpoint.get("config"), dataclasses.asdict(cfg))
    check_same_function(checkpoint.get("config"), cfg, origin)
    loss.load_state_dict({**own, **{k: source[k] for k in target}})
    return sorted(target)
