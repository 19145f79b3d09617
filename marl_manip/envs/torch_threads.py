"""Torch's intra-op thread count held at a value for the length of a block.

Torch runs an elementwise op on a few thousand values (a sine over ``[B, N, J]`` joints, say) on
its whole OpenMP/MKL team: waking it costs more than the op, and the woken threads then spin on
the cores for a while after it. Next to a MuJoCo thread pool stepping on those cores, that spin is
taken from the physics. :func:`torch_threads` runs such ops on the calling thread alone and gives
the caller its own count back (setting the count costs well under a microsecond).

The count is torch's process-wide setting: other threads of the process using torch meanwhile run
at it too.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from marl_manip.checks import is_int

__all__ = ["torch_threads"]


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Inside the block torch runs its intra-op work on ``n`` threads; on exit (an exception
    included) the count the caller had is restored.

    Example:
        >>> caller = torch.get_num_threads()
        >>> with torch_threads(1):
        ...     torch.get_num_threads()
        1
        >>> torch.get_num_threads() == caller
        True
    """
    if not is_int(n) or n < 1:
        raise ValueError(f"torch_threads needs an int >= 1, got {n!r}")
    caller = torch.get_num_threads()
    if caller == n:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(caller)
