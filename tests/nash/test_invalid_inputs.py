"""Bad input raises clear errors; nothing silently becomes NaN."""

from __future__ import annotations

import pytest
import torch

from marl_manip.nash import solve_bimatrix
from marl_manip.nash.numba_backend import pure_stage_numba


def _games(*shape):
    return torch.rand(*shape, dtype=torch.float64), torch.rand(*shape, dtype=torch.float64)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_payoff_names_first_bad_batch_index(bad):
    m1, m2 = _games(3, 4, 5, 5)
    m2[2, 1, 3, 0] = bad
    m2[2, 3, 0, 0] = bad
    with pytest.raises(ValueError, match=r"m2 .*first bad batch index is \(2, 1\)"):
        solve_bimatrix(m1, m2)


def test_non_finite_in_unbatched_game():
    m1, m2 = _games(2, 2)
    m1[0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN or infinite"):
        solve_bimatrix(m1, m2)


def test_shape_mismatch_quotes_both_shapes():
    with pytest.raises(ValueError, match=r"\(4, 3, 3\).*\(4, 3, 2\)"):
        solve_bimatrix(torch.rand(4, 3, 3), torch.rand(4, 3, 2))


def test_one_dimensional_payoffs_rejected():
    with pytest.raises(ValueError, match=r"\[\*B, A1, A2\]"):
        solve_bimatrix(torch.rand(3), torch.rand(3))


def test_empty_action_set_rejected():
    with pytest.raises(ValueError, match="at least one action"):
        solve_bimatrix(torch.rand(2, 0, 3), torch.rand(2, 0, 3))


def test_non_tensor_rejected():
    with pytest.raises(TypeError, match="torch.Tensor"):
        solve_bimatrix([[1.0]], torch.ones(1, 1))


def test_integer_dtype_rejected():
    with pytest.raises(TypeError, match="float32 or float64"):
        solve_bimatrix(torch.ones(2, 2, dtype=torch.long), torch.ones(2, 2, dtype=torch.long))


def test_mixed_dtypes_rejected():
    with pytest.raises(TypeError, match="same dtype"):
        solve_bimatrix(torch.ones(2, 2), torch.ones(2, 2, dtype=torch.float64))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"method": "simplex"}, "method must be one of"),
        ({"selection": "best"}, "selection must be one of"),
        ({"labels": 4}, r"labels must be .* \[0, 4\)"),
        ({"labels": "some"}, "labels must be"),
        ({"tol": 0.0}, r"tol must lie in \(0, inf\)"),
        ({"tol": float("nan")}, "tol must lie"),
        ({"max_pivots": 0}, "max_pivots must be >= 1"),
        ({"backend": "cuda"}, "backend must be one of"),
    ],
)
def test_bad_options_rejected(kwargs, match):
    m1, m2 = _games(2, 2)
    with pytest.raises(ValueError, match=match):
        solve_bimatrix(m1, m2, **kwargs)


def test_support_enumeration_refuses_large_games():
    m1, m2 = _games(1, 9, 9)
    with pytest.raises(ValueError, match="SUPPORT_ENUMERATION_MAX_PAIRS"):
        solve_bimatrix(m1, m2, method="support_enumeration")


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_overflowing_range_rejected(backend):
    m1 = torch.tensor([[-1e308, 1e308], [0.0, 0.0]], dtype=torch.float64)
    with pytest.raises(ValueError, match="overflows"):
        solve_bimatrix(m1, m1.clone(), backend=backend)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_huge_finite_payoffs_are_solved_not_rejected(backend):
    # The payoff sums overflow to inf (the numba stage's finiteness probe), the ranges do not.
    m1 = torch.tensor([[1.0e308, 0.9e308], [0.8e308, 0.7e308]], dtype=torch.float64)
    m1, m2 = (
        torch.stack([m1, torch.eye(2, dtype=torch.float64)]),
        torch.stack([m1.T.contiguous(), torch.eye(2, dtype=torch.float64)]),
    )
    if backend == "numba":
        flagged = pure_stage_numba(m1, m2, 1e-9, "welfare", 1e-6)["bad"]
        assert flagged.tolist() == [True, False], "the probe should flag exactly the huge game"
    sol = solve_bimatrix(m1, m2, backend=backend)
    assert sol.converged.all() and sol.pure.all(), f"{sol}"
    assert torch.equal(sol.pi1[0], torch.tensor([1.0, 0.0], dtype=torch.float64))
    assert torch.isfinite(sol.values).all() and sol.values[0, 0] == 1.0e308


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_equilibria_whose_welfare_overflows_to_minus_inf_are_still_selected(backend):
    # The only pure equilibrium, (1, 1), has welfare -1.8e308, which is -inf in float64: an
    # argmax over scores with the non-equilibria masked to -inf would return (0, 0).
    m1 = torch.tensor([[-1.7e308, -1.7e308], [-0.9e308, -0.9e308]], dtype=torch.float64)
    m2 = torch.tensor([[-1.7e308, -0.9e308], [-1.7e308, -0.9e308]], dtype=torch.float64)
    sol = solve_bimatrix(m1, m2, backend=backend)
    assert sol.converged and sol.pure, f"{sol}"
    assert sol.pi1.tolist() == [0.0, 1.0] and sol.pi2.tolist() == [0.0, 1.0]
