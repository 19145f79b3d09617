"""Input checks shared by the Nash solvers (private).

Every public solver calls these before touching the numbers, so bad input fails loudly with the
offending value in the message instead of turning into NaN strategies.
"""

from __future__ import annotations

import torch

from marl_manip.checks import check_int, is_real

_FLOAT_DTYPES = (torch.float32, torch.float64)


def check_tensor(x: object, name: str) -> torch.Tensor:
    """Return ``x`` if it is a float32/float64 tensor, else raise ``TypeError``."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dtype not in _FLOAT_DTYPES:
        raise TypeError(f"{name} must have dtype float32 or float64, got {x.dtype}")
    return x


def check_finite(x: torch.Tensor, name: str, n_event_dims: int) -> None:
    """Raise ``ValueError`` naming the first batch index whose payoffs are NaN or infinite.

    Args:
        x: tensor of shape ``[*B, *event]`` with ``len(event) == n_event_dims``.
        name: name used in the message.
        n_event_dims: number of trailing (non-batch) dims.
    """
    if bool(torch.isfinite(x.sum())):  # a NaN or infinite entry makes the sum non-finite
        return
    finite = torch.isfinite(x)
    if bool(finite.all()):  # finite entries whose sum overflowed
        return
    batch_shape = x.shape[: x.dim() - n_event_dims]
    bad = ~finite.reshape(*batch_shape, -1).all(-1) if n_event_dims else ~finite
    first = torch.nonzero(bad.reshape(-1))[0, 0].item()
    index = (
        tuple(int(i) for i in torch.unravel_index(torch.tensor(first), batch_shape))
        if len(batch_shape)
        else ()
    )
    raise ValueError(
        f"{name} contains NaN or infinite payoffs; first bad batch index is {index} "
        f"(batch shape {tuple(batch_shape)})"
    )


def check_bimatrix(m1: object, m2: object) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate a batch of bimatrix games and return ``(m1, m2)``.

    Args:
        m1: player 1's payoffs ``[*B, A1, A2]``.
        m2: player 2's payoffs ``[*B, A1, A2]``, same shape, dtype and device as ``m1``.

    Raises:
        TypeError: not a float32/float64 tensor, or the dtypes differ.
        ValueError: fewer than 2 dims, shapes or devices differ, or an empty action set.
    """
    m1 = check_tensor(m1, "m1")
    m2 = check_tensor(m2, "m2")
    if m1.dim() < 2:
        raise ValueError(f"payoffs must have shape [*B, A1, A2]; got m1 of shape {tuple(m1.shape)}")
    if m1.shape != m2.shape:
        raise ValueError(
            f"m1 and m2 must have the same shape [*B, A1, A2]; got m1 {tuple(m1.shape)} "
            f"and m2 {tuple(m2.shape)}"
        )
    if m1.dtype != m2.dtype:
        raise TypeError(f"m1 and m2 must have the same dtype; got {m1.dtype} and {m2.dtype}")
    if m1.device != m2.device:
        raise ValueError(f"m1 and m2 must be on one device; got {m1.device} and {m2.device}")
    if m1.shape[-1] < 1 or m1.shape[-2] < 1:
        raise ValueError(f"each player needs at least one action; got shape {tuple(m1.shape)}")
    # Finiteness is checked by the solver's first pass over the payoffs (see solve_bimatrix).
    return m1, m2


def check_choice(value: object, name: str, choices: tuple[str, ...]) -> str:
    """Raise ``ValueError`` unless ``value`` is one of ``choices``."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value


def check_positive(value: object, name: str) -> float:
    """Raise unless ``value`` is a finite positive real number."""
    if not is_real(value):
        raise TypeError(f"{name} must be a float, got {type(value).__name__}")
    if not (value > 0 and value < float("inf")):
        raise ValueError(f"{name} must lie in (0, inf), got {value}")
    return float(value)


def check_positive_int(value: object, name: str) -> int:
    """Raise unless ``value`` is an int (not a bool) >= 1 (:func:`marl_manip.checks.check_int`)."""
    return check_int(name, value, minimum=1)
