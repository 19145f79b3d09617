"""The trainer's clip_grad_norm_ gives torch's clipped gradients and norm to the bit, and hands
gradients it does not take (mixed dtypes, none) to torch."""

from __future__ import annotations

import pytest
import torch

from marl_manip.trainers.gradients import clip_grad_norm_

SHAPES = [(2, 128, 22), (2, 128), (2, 128, 128), (2, 128), (2, 15, 128), (2, 15)]


def _parameters(scale: float, seed: int = 0, dtypes=(torch.float32,)) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    params = []
    for i, shape in enumerate(SHAPES):
        dtype = dtypes[i % len(dtypes)]
        p = torch.nn.Parameter(torch.randn(shape, generator=g, dtype=dtype))
        p.grad = scale * torch.randn(shape, generator=g, dtype=dtype)
        params.append(p)
    return params


@pytest.mark.parametrize("scale", [1e-3, 1.0, 30.0], ids=["below", "near", "above"])
@pytest.mark.parametrize("dtypes", [(torch.float32,), (torch.float32, torch.float64)])
def test_the_gradients_and_norm_are_torchs_bit_for_bit(scale, dtypes):
    for seed in range(3):
        ours, theirs = _parameters(scale, seed, dtypes), _parameters(scale, seed, dtypes)
        theirs[1].grad = ours[1].grad = None  # a parameter without a gradient
        norm = clip_grad_norm_(iter(ours), 10.0)  # any iterable, as torch takes
        reference = torch.nn.utils.clip_grad_norm_(theirs, 10.0)
        assert torch.equal(norm, reference), f"seed {seed}: norm {norm} != torch's {reference}"
        for i, (a, b) in enumerate(zip(ours, theirs, strict=True)):
            assert (a.grad is None) == (b.grad is None)
            assert a.grad is None or torch.equal(a.grad, b.grad), f"seed {seed}: grad {i} differs"


def test_the_gradients_are_clipped_to_the_norm():
    params = _parameters(30.0)
    before = torch.linalg.vector_norm(torch.cat([p.grad.flatten() for p in params]))
    norm = clip_grad_norm_(params, 10.0)
    after = torch.linalg.vector_norm(torch.cat([p.grad.flatten() for p in params]))
    torch.testing.assert_close(norm, before)
    torch.testing.assert_close(after, torch.tensor(10.0), rtol=1e-5, atol=0)


def test_no_gradients_give_torchs_zero_norm():
    params = [torch.nn.Parameter(torch.ones(3))]
    assert torch.equal(clip_grad_norm_(params, 1.0), torch.nn.utils.clip_grad_norm_(params, 1.0))
