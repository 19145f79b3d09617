"""Atomic checkpoints with the previous one kept beside the latest.

``save_checkpoint`` writes to a temporary file in the same folder, fsyncs it, moves the current
checkpoint to ``checkpoint.prev.pt`` and renames the new file over ``checkpoint.pt``. A reader
therefore finds complete files only, whatever kills the writer (SIGKILL, power loss after the
rename's fsync), and always the previous good checkpoint as well. :func:`load_resume_checkpoint`
reads the latest; if that one is corrupt or truncated (a disk that filled up, a copy cut short), it
warns in one line (:class:`CheckpointFallbackWarning`) and returns the previous one. The replay
buffer, when included, is stored in the same file so the two can never disagree.
"""

from __future__ import annotations

import os
import random
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = [
    "CHECKPOINT_NAME",
    "PREVIOUS_CHECKPOINT_NAME",
    "CheckpointError",
    "CheckpointFallbackWarning",
    "save_checkpoint",
    "load_checkpoint",
    "load_resume_checkpoint",
    "previous_path",
    "rng_state",
    "set_rng_state",
]

CHECKPOINT_NAME = "checkpoint.pt"
PREVIOUS_CHECKPOINT_NAME = "checkpoint.prev.pt"


class CheckpointError(ValueError):
    """A checkpoint file exists but cannot be read (corrupt, truncated, not a checkpoint)."""


class CheckpointFallbackWarning(UserWarning):
    """The latest checkpoint could not be read; the run continues from the previous one."""


def previous_path(path: str | Path) -> Path:
    """Where :func:`save_checkpoint` keeps the checkpoint that ``path`` replaced."""
    path = Path(path)
    if path.name == CHECKPOINT_NAME:
        return path.with_name(PREVIOUS_CHECKPOINT_NAME)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """``torch.save(state)`` to ``path`` atomically (temp file + fsync + ``os.replace``); the file
    it replaces becomes :func:`previous_path` ``(path)``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        if path.is_file():  # killed between the two renames: only the previous one is left
            os.replace(path, previous_path(path))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # make the renames themselves durable
    finally:
        os.close(dir_fd)
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint` (on the CPU).

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: the file is not a complete checkpoint (corrupt or truncated).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {str(path)!r}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch/zipfile/pickle raise many types for a damaged file
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise CheckpointError(
            f"checkpoint {str(path)!r} is corrupt or truncated ({reason}); expected a complete "
            "file written by marl-manip train"
        ) from err
    if not isinstance(state, dict) or "counters" not in state:
        raise CheckpointError(
            f"{str(path)!r} is not a marl-manip checkpoint (expected a dict with 'counters', got "
            f"{type(state).__name__})"
        )
    return state


def load_resume_checkpoint(path: str | Path) -> dict[str, Any] | None:
    """The checkpoint a resumed run continues from: ``path``, or if that is missing, corrupt or
    truncated, the previous one (with a one-line :class:`CheckpointFallbackWarning`); ``None`` when
    neither file exists.

    Raises:
        CheckpointError: a checkpoint exists but neither it nor the previous one can be read.
    """
    path = Path(path)
    prev = previous_path(path)
    if not path.is_file() and not prev.is_file():
        return None
    try:
        return load_checkpoint(path)
    except (FileNotFoundError, CheckpointError) as err:
        if not prev.is_file():
            if isinstance(err, FileNotFoundError):
                return None
            raise
        try:
            state = load_checkpoint(prev)
        except CheckpointError as prev_err:
            raise CheckpointError(f"{err}; the previous one as well: {prev_err}") from prev_err
        problem = "is missing" if isinstance(err, FileNotFoundError) else "is corrupt or truncated"
        warnings.warn(
            f"checkpoint {str(path)!r} {problem}; resuming from the previous one {str(prev)!r} "
            f"(episode {state['counters']['episodes']})",
            CheckpointFallbackWarning,
            stacklevel=2,
        )
        return state


def rng_state() -> dict[str, Any]:
    """The global RNG states of Python, NumPy and torch."""
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
