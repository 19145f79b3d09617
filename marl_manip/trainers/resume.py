"""Resume is the saved run.

``resume=true`` continues the run in ``run_dir`` with the config it was started with, its
``config.json``: :func:`load_train_config` takes that config and refuses a command-line override
that would change it, naming the key, unless the key is one of :data:`RESUMABLE_KEYS` (a longer
budget, how the run is logged and shown). :func:`check_resume` holds a config to the checkpoint's
own the same way; :func:`~marl_manip.trainers.train.train` calls it before it writes anything in
the run directory. A ``run_dir`` without a ``config.json`` starts afresh from the command line.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from marl_manip.trainers.config import (
    ConfigError,
    TrainConfig,
    config_error,
    load_config,
    merge_config,
    override_keys,
)

__all__ = [
    "CONFIG_NAME",
    "RESUMABLE",
    "RESUMABLE_KEYS",
    "check_resume",
    "load_train_config",
]

CONFIG_NAME = "config.json"  # a run directory's config, as the run was started (or extended)

#: What a resumed run may change: its budget, how it is logged (every ``logger.*`` key) and shown,
#: and the CPU threads it uses. Anything else would make it another run than its checkpoint's.
RESUMABLE_KEYS = ("episodes", "logger", "progress", "torch_threads")
#: :data:`RESUMABLE_KEYS` as messages and ``--help`` say it.
RESUMABLE = ", ".join(f"{key}.*" if key == "logger" else key for key in RESUMABLE_KEYS)

_COMMAND_KEYS = ("run_dir", "resume")  # where the run is and whether it resumes: the command's
_OPTION_KEYS = {"algo": "name", "env": "name", "reward": "name", "collector": "kind"}  # algo=NAME


def _resumable(key: str) -> bool:
    """Whether a resumed run may change the dotted config ``key`` (see :data:`RESUMABLE_KEYS`)."""
    return any(key == r or key.startswith(f"{r}.") for r in RESUMABLE_KEYS)


def _flat(node: dict, prefix: str = "") -> dict[str, Any]:
    """``{"algo": {"lr": 0.1}}`` -> ``{"algo.lr": 0.1}``."""
    out = {}
    for key, value in node.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _under(flat: dict[str, Any], key: str) -> dict[str, Any]:
    """The entries of ``flat`` at ``key`` or below it."""
    return {k: v for k, v in flat.items() if k == key or k.startswith(f"{key}.")}


def load_train_config(overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """The config ``marl-manip train`` runs: :func:`~marl_manip.trainers.config.load_config` of
    ``overrides``, or, with ``resume=true`` and a ``config.json`` in ``run_dir``, that saved config
    with the overrides of :data:`RESUMABLE_KEYS` applied. An override of any other key must leave
    its saved value as it is (``algo=da_rl`` on a DA-RL run is fine; ``algo=gt_rl`` is refused).

    Raises:
        ConfigError: as ``load_config``; an override that would change the saved run (one line
            naming the key); a ``config.json`` that is not a valid config.
    """
    cfg = load_config(overrides)
    path = Path(cfg.run_dir) / CONFIG_NAME
    if not cfg.resume or not path.is_file():
        return cfg
    try:
        saved = merge_config(json.loads(path.read_text()))
    except (ConfigError, ValueError) as exc:
        raise ConfigError(f"cannot resume from {str(path)!r}: {exc}") from exc
    given, kept = _flat(dataclasses.asdict(cfg)), _flat(dataclasses.asdict(saved))
    updates = {key: given[key] for key in _COMMAND_KEYS}
    for key, pair in zip(override_keys(overrides), overrides, strict=True):
        if key in _COMMAND_KEYS:
            continue
        if _resumable(key):
            updates.update(_under(given, key))
            continue
        compared = f"{key}.{_OPTION_KEYS[key]}" if key in _OPTION_KEYS else key
        for name, value in _under(given, compared).items():
            if value != kept.get(name):
                raise ConfigError(
                    f"resume=true continues run_dir={cfg.run_dir!r} as saved in its "
                    f"{CONFIG_NAME}: {pair.lstrip('+~')} would change {name} from "
                    f"{kept.get(name)!r} to {value!r}; a resumed run may change only "
                    f"{RESUMABLE} (a new run_dir starts another run)"
                )
    node = OmegaConf.structured(saved)
    try:
        for key, value in updates.items():
            OmegaConf.update(node, key, value, merge=False)
        return OmegaConf.to_object(node)
    except OmegaConfBaseException as exc:
        raise config_error(exc) from exc


def check_resume(cfg: TrainConfig, saved: dict) -> None:
    """Check that ``cfg`` continues the run whose checkpoint holds the config ``saved`` (a
    ``dataclasses.asdict`` of a :class:`~marl_manip.trainers.config.TrainConfig`): it may differ
    only in :data:`RESUMABLE_KEYS`, ``run_dir`` and ``resume``.

    Raises:
        ConfigError: naming the first key that differs, with both values.
    """
    kept = _flat(dataclasses.asdict(merge_config(saved)))
    given = _flat(dataclasses.asdict(cfg))
    changed = [
        key
        for key, value in given.items()
        if key not in _COMMAND_KEYS and not _resumable(key) and value != kept.get(key)
    ]
    if changed:
        key, more = changed[0], changed[1:]
        raise ConfigError(
            f"cannot resume run_dir={cfg.run_dir!r} with {key}={given[key]!r}: its checkpoint was "
            f"trained with {key}={kept.get(key)!r}"
            + (f" (and {len(more)} more: {', '.join(more)})" if more else "")
            + f"; a resumed run may change only {RESUMABLE}"
        )
