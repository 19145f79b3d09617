"""Standard normal samples with exactly the values ``torch.randn`` draws, vectorised on the CPU.

For a float64 CPU tensor of at least 16 entries, ``torch.randn`` fills it with uniforms from the
generator (one 53-bit draw each) and turns every block of 16 into normals with a scalar Box-Muller
loop (``normal_fill_16`` in ATen: entry ``j < 8`` of a block is ``r cos(theta)``, entry ``j + 8``
is ``r sin(theta)``, with ``r = sqrt(-2 log(1 - u_j))``, ``theta = 2 pi u_{j+8}``); when the size
is no multiple of 16 it draws 16 more uniforms and recomputes the last 16 entries from them. The
scalar loop costs about 25 ns an entry. :func:`standard_normal` draws the same uniforms with
``torch.rand`` (the same generator stream) and applies the same transform with vectorised torch
ops: the same values to a unit in the last place (the vectorised ``log``, ``cos`` and ``sin``
round differently), the generator left in the same state, at about half the cost for large
tensors. Small tensors, other dtypes and other devices go to ``torch.randn`` itself.
"""

from __future__ import annotations

import math

import torch

__all__ = ["standard_normal"]

_BLOCK = 16  # entries ATen's Box-Muller loop transforms at a time (8 pairs)
# Below this many entries the dozen vectorised ops cost more than torch.randn's scalar loop
# (measured: benchmarks/env_throughput.py's kinematic step at 64 and 4,096 envs).
VECTORISE_FROM = 4096


def standard_normal(shape: tuple[int, ...], generator: torch.Generator) -> torch.Tensor:
    """``torch.randn(shape, generator=generator, dtype=torch.float64)``, on the generator's device.

    Args:
        shape: the output shape.
        generator: the source; left in the state ``torch.randn`` leaves it in.

    Returns:
        float64 ``[*shape]``.

    Example:
        >>> a = standard_normal((4096, 2, 7), torch.Generator().manual_seed(0))
        >>> gen = torch.Generator().manual_seed(0)
        >>> b = torch.randn((4096, 2, 7), generator=gen, dtype=torch.float64)
        >>> bool(torch.allclose(a, b, rtol=0, atol=1e-14))
        True
    """
    size = math.prod(shape)
    if generator.device.type != "cpu" or size < VECTORISE_FROM:
        return torch.randn(shape, generator=generator, dtype=torch.float64, device=generator.device)
    blocks, tail = divmod(size, _BLOCK)
    u = torch.rand(size + (_BLOCK if tail else 0), generator=generator, dtype=torch.float64)
    if not tail:
        return _box_muller(u).view(shape)
    out = u.new_empty(size)
    out[: blocks * _BLOCK] = _box_muller(u[: blocks * _BLOCK])
    out[size - _BLOCK :] = _box_muller(u[size:])  # ATen redoes the last 16 from 16 more uniforms
    return out.view(shape)


def _box_muller(u: torch.Tensor) -> torch.Tensor:
    """ATen's ``normal_fill_16`` on uniforms ``u [16 C]`` in ``[0, 1)``: normals ``[16 C]``; in each
    block of 16, entry ``j < 8`` is ``r_j cos(theta_j)`` and entry ``j + 8`` is
    ``r_j sin(theta_j)``, ``r_j = sqrt(-2 log(1 - u_j))``, ``theta_j = 2 pi u_{j+8}``."""
    u = u.view(-1, 2, _BLOCK // 2).transpose(0, 1).contiguous()  # [2, C, 8]: contiguous rows
    radius = torch.rsub(u[0], 1.0).log_().mul_(-2.0).sqrt_()  # (0, 1] for the log
    theta = u[1].mul_(2.0 * math.pi)
    out = torch.empty_like(u)
    torch.cos(theta, out=out[0]).mul_(radius)
    torch.sin(theta, out=out[1]).mul_(radius)
    return out.transpose(0, 1).reshape(-1)
