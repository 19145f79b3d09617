"""``standard_normal`` draws torch.randn's values from the same generator stream, at every size
(below its vectorising threshold, at whole blocks of 16, with a tail), and leaves the generator
where torch.randn leaves it."""

from __future__ import annotations

import pytest
import torch

from marl_manip.envs.noise import VECTORISE_FROM, standard_normal

SHAPES = [
    (7,),  # torch.randn's scalar path (fewer than 16 entries)
    (64, 2, 7),  # below the threshold: torch.randn itself
    (VECTORISE_FROM,),
    (4096, 2, 7),  # whole blocks of 16
    (VECTORISE_FROM + 9,),  # a tail: torch.randn redraws the last 16 entries
    (1001, 3, 3),
]


@pytest.mark.parametrize("shape", SHAPES, ids=str)
def test_same_values_and_generator_state_as_torch_randn(shape):
    ours, theirs = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    got = standard_normal(shape, ours)
    expected = torch.randn(shape, generator=theirs, dtype=torch.float64)
    assert got.shape == shape and got.dtype == torch.float64
    err = (got - expected).abs().max().item()
    assert err < 1e-14, f"{shape}: {err:.1e} away from torch.randn's values"
    assert torch.equal(ours.get_state(), theirs.get_state()), "the generators drifted apart"
    assert torch.equal(torch.rand(3, generator=ours), torch.rand(3, generator=theirs))
