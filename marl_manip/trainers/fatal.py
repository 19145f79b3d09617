"""A training run's fatal stop: the learner state is checkpointed, then one line says why and how to
resume.

``train`` calls :func:`checkpoint_before_stop` on any error its loop cannot recover from (a
collector past its restarts, a non-finite loss, an exception in a loss or the env) and raises the
:class:`TrainingFailed` it returns. The checkpoint is written with the usual atomic save, so the
previous one stays intact (as ``checkpoint.prev.pt``) and a write that fails halfway (a full disk)
leaves the latest one readable; the message then says the checkpoint was not written and which one
is left.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

__all__ = ["NonFiniteLossError", "TrainingFailed", "checkpoint_before_stop"]


class NonFiniteLossError(ArithmeticError):
    """A loss came out NaN or infinite; it is raised before the gradient step, so the weights and
    the optimiser state stay those of the last finite update."""


class TrainingFailed(RuntimeError):
    """A run stopped by an error, after checkpointing what it could. ``str()`` is one line: the
    cause, the checkpoint left, how to resume; the error itself is ``__cause__``.

    Attributes:
        checkpoint: the checkpoint a resumed run continues from, or ``None`` if there is none.
    """

    def __init__(self, message: str, checkpoint: Path | None) -> None:
        super().__init__(message)
        self.checkpoint = checkpoint


def checkpoint_before_stop(
    error: Exception, checkpoint: Callable[[], None], path: Path
) -> TrainingFailed:
    """Write the learner state with ``checkpoint()`` and return the error the run stops with.

    Args:
        error: what stopped the loop.
        checkpoint: writes the run's state to ``path`` (atomically, keeping the previous file).
        path: where ``checkpoint`` writes.

    Returns:
        A :class:`TrainingFailed` whose message names the cause and the checkpoint: ``"<cause>;
        checkpoint saved at <path>; resume with resume=true"``, or, when the write failed or was
        not tried (the error was itself a failed write), ``"<cause>; checkpoint not written (...);
        the previous one at <path> is intact; resume with resume=true"``.
    """
    cause = _one_line(error)
    write_error = error if isinstance(error, OSError) else None  # a full disk fails again
    if write_error is None:
        try:
            checkpoint()
        except Exception as err:  # whatever stops the write, the cause is still the one to report
            write_error = err
    if write_error is None:
        return TrainingFailed(
            f"{cause}; checkpoint saved at {path}; resume with resume=true", checkpoint=path
        )
    written = "" if write_error is error else f" ({_one_line(write_error)})"
    if path.is_file():
        left = f"the previous one at {path} is intact; resume with resume=true"
    else:
        left, path = "no checkpoint was written before; start again", None
    return TrainingFailed(f"{cause}; checkpoint not written{written}; {left}", checkpoint=path)


def _one_line(error: BaseException) -> str:
    if isinstance(error, OSError) and error.filename is not None:
        return f"{error.strerror or type(error).__name__}: {str(error.filename)!r}"
    text = " ".join(str(error).split())
    return f"{type(error).__name__}: {text}" if text else type(error).__name__
