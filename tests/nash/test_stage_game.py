"""NashValueOperator: TensorDict keys, shapes, no gradients, N-agent dispatch."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential

from marl_manip.nash import BimatrixSolution, NashValueOperator, solve_bimatrix


def _td(q: torch.Tensor, key=("agents", "joint_action_value")) -> TensorDict:
    return TensorDict({key: q}, batch_size=q.shape[:1])


def _joint_q(batch=8, a=4, seed=0, **kw) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(batch, 2, a, a, generator=gen, **kw)


def test_writes_strategies_and_values_with_shapes():
    q = _joint_q()
    td = NashValueOperator()(_td(q))
    assert td["agents", "nash_strategy"].shape == (8, 2, 4)
    assert td["agents", "nash_value"].shape == (8, 2, 1)
    assert td["nash", "gap"].shape == (8,) and td["nash", "converged"].dtype == torch.bool
    assert td["nash", "pure"].shape == (8,)


def test_outputs_equal_solve_bimatrix():
    q = _joint_q(dtype=torch.float64)
    td = NashValueOperator()(_td(q))
    ref = solve_bimatrix(q[:, 0], q[:, 1])
    assert torch.equal(td["agents", "nash_strategy"][:, 0], ref.pi1)
    assert torch.equal(td["agents", "nash_strategy"][:, 1], ref.pi2)
    assert torch.equal(td["agents", "nash_value"][..., 0], ref.values)


def test_no_gradient_flows():
    q = _joint_q().requires_grad_(True)
    td = NashValueOperator()(_td(q))
    assert not td["agents", "nash_value"].requires_grad
    assert not td["agents", "nash_strategy"].requires_grad
    assert q.grad is None


def test_solve_returns_a_bimatrix_solution():
    sol = NashValueOperator().solve(_joint_q())
    assert isinstance(sol, BimatrixSolution) and sol.pi1.shape == (8, 4)


def test_set_keys_redirects_input_and_outputs():
    op = NashValueOperator(diagnostics=False).set_keys(
        joint_action_value="q", nash_value=("out", "v")
    )
    assert op.in_keys == ["q"] and ("out", "v") in op.out_keys
    td = op(_td(_joint_q(), key="q"))
    assert td["out", "v"].shape == (8, 2, 1) and ("nash", "gap") not in td.keys(True)


def test_set_keys_rejects_unknown_names_listing_valid_ones():
    with pytest.raises(ValueError, match="joint_action_value"):
        NashValueOperator().set_keys(qvalues="q")


def test_composes_in_tensordict_sequential():
    lin = torch.nn.Linear(3, 2 * 4 * 4)
    net = TensorDictModule(
        lambda x: lin(x).reshape(*x.shape[:-1], 2, 4, 4),
        in_keys=["obs"],
        out_keys=[("agents", "joint_action_value")],
    )
    seq = TensorDictSequential(net, NashValueOperator())
    td = seq(TensorDict({"obs": torch.randn(5, 3)}, batch_size=[5]))
    assert td["agents", "nash_value"].shape == (5, 2, 1)
    assert not td["agents", "nash_value"].requires_grad


def test_rectangular_games_point_to_solve_bimatrix():
    q = torch.randn(3, 2, 3, 5)
    with pytest.raises(ValueError, match="solve_bimatrix"):
        NashValueOperator()(_td(q))


def test_three_agents_dispatch_to_normal_form():
    team = torch.randn(6, 3, 3, 3)
    q = team.unsqueeze(1).expand(6, 3, 3, 3, 3).clone()  # [B, N=3, A, A, A]
    td = NashValueOperator(n_agents=3)(_td(q))
    assert td["agents", "nash_strategy"].shape == (6, 3, 3)
    best = team.reshape(6, -1).amax(-1)
    assert torch.allclose(td["agents", "nash_value"][:, :, 0], best[:, None].expand(6, 3))
    assert td["nash", "converged"].all()


def test_wrong_agent_dim_quotes_shape():
    with pytest.raises(ValueError, match=r"\(4, 3, 2, 2\)"):
        NashValueOperator().solve(torch.zeros(4, 3, 2, 2))
