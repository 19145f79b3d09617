"""The learner's gradient clipping: torch's ``clip_grad_norm_`` in its fewest ops."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch.utils._foreach_utils import _device_has_foreach_support

__all__ = ["clip_grad_norm_"]


def clip_grad_norm_(parameters: Iterable[torch.Tensor], max_norm: float) -> torch.Tensor:
    """Scales the gradients of ``parameters`` in place to a total 2-norm of at most ``max_norm``;
    returns the total norm before clipping (a 0-dim tensor).

    What :func:`torch.nn.utils.clip_grad_norm_` does with its defaults (2-norm, multi-tensor
    ops): the same ops in the same order, hence the same gradients to the bit, where every
    gradient is a plain tensor of one device and dtype (the trainer's networks); without the
    per-call grouping of the gradients by device and dtype, which costs about as much as the ops
    on the default job's networks (``benchmarks/learner_update.py``). Other gradients, or none,
    go to torch's function. The trainer passes its list of the parameters, walked once.

    Example:
        >>> import torch
        >>> w = torch.nn.Parameter(torch.ones(4))
        >>> w.grad = torch.full((4,), 3.0)
        >>> clip_grad_norm_([w], max_norm=1.0)  # the norm before clipping
        tensor(6.)
        >>> w.grad
        tensor([0.5000, 0.5000, 0.5000, 0.5000])
    """
    parameters = list(parameters)
    grads = [p.grad for p in parameters if p.grad is not None]
    if not _one_group(grads):
        return torch.nn.utils.clip_grad_norm_(parameters, max_norm)
    with torch.no_grad():
        # torch's _get_total_norm and _clip_grads_with_norm_, as they run for one group
        total_norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads, 2.0)), 2.0)
        clip_coef = float(max_norm) / (total_norm + 1e-6)
        torch._foreach_mul_(grads, torch.clamp(clip_coef, max=1.0))
    return total_norm


def _one_group(grads: list[torch.Tensor]) -> bool:
    """Whether ``grads`` are plain tensors of one device, with multi-tensor ops, and one dtype."""
    if not grads:
        return False
    device, dtype = grads[0].device, grads[0].dtype
    return _device_has_foreach_support(device) and all(
        type(g) is torch.Tensor and g.device == device and g.dtype == dtype for g in grads
    )
