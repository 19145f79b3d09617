r"""Pairwise (coordination-graph) Q network: each agent's Q is a polymatrix payoff (GT-RL at scale).

Agent ``k``'s joint-action value is factored over the pairs it belongs to,

.. math:: Q^k(s, a) = u^k(s, a_k) + \sum_{j \ne k} f^{kj}(s, a_k, a_j),

as in Deep Coordination Graphs (Böhmer et al., ICML 2020) on the complete graph, but with one
payoff per agent (general-sum: every robot keeps its own reward). The stage game
:math:`(Q^1(s), \ldots, Q^N(s))` is then a polymatrix game, solved by
:func:`~marl_manip.nash.solve_polymatrix`. Size per agent: ``A + (N-1) A^2`` outputs instead of
``A^N`` (N = 6, A = 15: 1,140 instead of 11,390,625).

What it gives up against the full table: agent ``k``'s value cannot depend on interactions that do
not involve ``k`` (how ``i`` and ``j`` move together) nor on three-way and higher interactions of
the actions; those are averaged into the pair terms by the regression.

``rank=R`` factors every pair table as DCG's low-rank payoffs do,
:math:`f^{kj}(s, a, b) = \sum_{r=1}^{R} l^{kj}_r(s, a)\, m^{kj}_r(s, b)`: ``A + 2 (N-1) R A``
outputs per agent (N = 6, A = 15, R = 1: 165) instead of ``A + (N-1) A^2``. It gives up pair
tables of rank above ``R``; the stage game is the same polymatrix game, solved the same way.
GT-RL's default is ``R = 1`` (``ALGO_OPTIONS["gt_rl"]`` in ``marl_manip/trainers/config.py``,
measured in BENCHMARKS.md).
"""

from __future__ import annotations

import torch
from torch import nn

from marl_manip.checks import is_int
from marl_manip.modules.agent_mlp import AgentMLP, check_observation

__all__ = ["PairwiseQNet", "pairwise_output_count"]


def pairwise_output_count(n_actions: int, n_agents: int, rank: int | None = None) -> int:
    """Head outputs per agent: ``A`` utilities plus ``(N - 1) A^2`` pair entries, or with
    ``rank=R`` ``(N - 1) R`` pairs of ``A``-vectors (each pair table's factors)."""
    if rank is None:
        return n_actions + (n_agents - 1) * n_actions**2
    return n_actions + 2 * (n_agents - 1) * rank * n_actions


class PairwiseQNet(nn.Module):
    r"""Per-agent utilities and pairwise payoff tables from per-agent observations.

    Maps ``obs [*B, n_agents, obs_dim]`` to ``(utility [*B, n_agents, A],
    pairwise [*B, n_agents, n_agents, A, A])`` through :class:`~marl_manip.modules.AgentMLP`
    (per-agent layers as batched products; a shared one appends the agent index itself) with
    ``A + (N-1) A^2`` outputs per agent (``rank=R``: ``A + 2 (N-1) R A``, the factors of each
    pair table). ``share_params=False``: each agent has its own network,
    trunk and both heads (its utility ``u^k`` and its pair tables ``f^{kj}``), so no robot's
    payoff shares a weight with another's; the learner's default (``AlgoConfig.share_params``),
    as DA-RL's, measured in BENCHMARKS.md ("Scaling").
    ``pairwise[..., k, j, a, b]`` is :math:`f^{kj}(s, a, b)`; the diagonal blocks ``k == j`` are
    zero. The layout is the one :func:`~marl_manip.nash.solve_polymatrix` reads.

    Args:
        obs_dim: per-agent observation size.
        n_actions: actions per agent ``A`` (the same for all agents).
        n_agents: number of agents ``N >= 2``.

    Keyword Args:
        rank (int or None): ``None`` (default): every pair table is a free ``A x A`` table;
            an int ``R >= 1``: each is :math:`\sum_r l_r(a) m_r(b)`, rank at most ``R``.
        **mlp_options: the keyword arguments of :class:`~marl_manip.modules.AgentMLP`
            (``share_params``, ``centralized``, ``agent_index``, ``depth``, ``num_cells``,
            ``activation_class``, ``layer_norm``, ``device``), with its defaults.

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from marl_manip.modules import PairwiseQNet
        >>> net = PairwiseQNet(obs_dim=22, n_actions=15, n_agents=6, num_cells=64)
        >>> utility, pairwise = net(torch.randn(8, 6, 22))
        >>> utility.shape, pairwise.shape  # [*B, N, A], [*B, N, N, A, A]
        (torch.Size([8, 6, 15]), torch.Size([8, 6, 6, 15, 15]))
        >>> bool((pairwise[:, 2, 2] == 0).all())  # no self-pair
        True
        >>> low = PairwiseQNet(obs_dim=22, n_actions=15, n_agents=6, num_cells=64, rank=1)
        >>> int(torch.linalg.matrix_rank(low(torch.randn(8, 6, 22))[1][0, 2, 4]))
        1
        >>> module = TensorDictModule(net, in_keys=[("agents", "observation")],
        ...     out_keys=[("agents", "utility"), ("agents", "pairwise")])
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        n_agents: int,
        *,
        rank: int | None = None,
        **mlp_options,
    ) -> None:
        super().__init__()
        if not is_int(n_agents) or n_agents < 2:
            raise ValueError(f"n_agents={n_agents!r}; a pairwise Q needs an int >= 2 agents.")
        if not is_int(n_actions) or n_actions < 1:
            raise ValueError(f"n_actions={n_actions!r}; expected an int >= 1 (same for all).")
        if rank is not None and not (is_int(rank) and rank >= 1):
            raise ValueError(f"rank={rank!r}; expected None (full pair tables) or an int >= 1.")
        self.n_agents, self.n_actions, self.rank = n_agents, n_actions, rank
        self.mlp = AgentMLP(
            obs_dim,
            pairwise_output_count(n_actions, n_agents, rank),
            n_agents,
            **mlp_options,
        )
        # Row k of the pair block lists the partners j != k in increasing order.
        partners = [j for k in range(n_agents) for j in range(n_agents) if j != k]
        self.register_buffer("partners", torch.tensor(partners).view(n_agents, n_agents - 1))

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``obs [*B, N, obs_dim]`` -> ``(utility [*B, N, A], pairwise [*B, N, N, A, A])``."""
        check_observation(observation, self.n_agents)
        n, a = self.n_agents, self.n_actions
        hidden, weight, bias = self.mlp.hidden_and_head(observation)
        lead = hidden.shape[:-2]
        # The whole head as one product, agent-major ([N, *B, outputs]): agent k's outputs are
        # its utility, then its pair blocks or (rank=R) their factors, partners in increasing
        # order; the blocks are copied into row k of the tables around its zero diagonal block.
        out = _head_agent_major(hidden, weight, bias)
        if self.rank is None:
            pairs = out[..., a:].unflatten(-1, (n - 1, a, a))  # [N, *B, N-1, A, A]
        else:
            left, right = self._factors(out)
            # [N, *B, N-1, A, A]: sum_r l_r(a) m_r(b) (einsum: at R = 1 one broadcast product,
            # where `left.mT @ right` makes N * B * (N-1) rank-1 matmuls)
            pairs = torch.einsum("...ra,...rb->...ab", left, right)
        tables = out.new_empty(*lead, n, n, a, a)  # every block is written below
        for k in range(n):
            tables[..., k, :k, :, :] = pairs[k, ..., :k, :, :]
            tables[..., k, k, :, :] = 0.0
            tables[..., k, k + 1 :, :, :] = pairs[k, ..., k:, :, :]
        return out[..., :a].movedim(0, -2).contiguous(), tables

    def _factors(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A low-rank head's ``out [N, *B, A + 2 (N-1) R A]`` -> the factors ``(l, m)``, each
        ``[N, *B, N-1, R, A]`` (``l`` over the agent's own action, ``m`` over its partner's)."""
        factors = out[..., self.n_actions :].unflatten(
            -1, (self.n_agents - 1, 2, self.rank, self.n_actions)
        )
        return factors[..., 0, :, :], factors[..., 1, :, :]

    def joint_payoff(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Each agent's :math:`Q^k(s, a)` ``[*B, N]`` at the joint action ``action int64 [*B, N]``.

        Equal to :func:`~marl_manip.nash.polymatrix_game.polymatrix_joint_payoff` of
        ``self(observation)`` (values and gradients), but without the ``[*B, N, N, A, A]``
        tables. Full pair tables: only the ``N`` outputs per agent that the joint action selects
        are computed (the selected rows of the output layer, agent ``k``'s own layer when each
        agent has one, summed by ``embedding_bag`` and dotted with the last hidden layer).
        ``rank=R``: the whole (small) head, then the factors at the taken actions. The action
        is not range-checked here (the loss checks it).
        """
        n, a = self.n_agents, self.n_actions
        hidden, weight, bias = self.mlp.hidden_and_head(observation)
        if self.rank is not None:
            out = _head_agent_major(hidden, weight, bias)  # [N, *B, outputs]
            left, right = self._factors(out)  # [N, *B, N-1, R, A]
            own = action.movedim(-1, 0)  # [N, *B]: a_k
            partner = action[..., self.partners].movedim(-2, 0)  # [N, *B, N-1]: a_j
            at_own = left.gather(-1, own[..., None, None, None].expand(*left.shape[:-1], 1))
            at_partner = right.gather(-1, partner[..., None, None].expand(*right.shape[:-1], 1))
            pair_sum = (at_own * at_partner).sum((-3, -2, -1))  # [N, *B]
            q = out[..., :a].gather(-1, own.unsqueeze(-1)).squeeze(-1) + pair_sum
            return q.movedim(0, -1)
        lead = action.shape[:-1]
        own = action.unsqueeze(-1)  # [*B, N, 1]: a_k
        partner = action[..., self.partners]  # [*B, N, N-1]: a_j for the partners j of k
        slot = torch.arange(n - 1, device=action.device) * (a * a) + a  # pair block offsets
        columns = torch.cat([own, slot + own * a + partner], -1)  # [*B, N, N]
        if weight.ndim == 3:  # one output layer per agent [N, outputs, H]: agent k's rows
            columns = (
                columns + torch.arange(n, device=action.device).unsqueeze(-1) * weight.shape[1]
            )
            weight, bias = weight.flatten(0, 1), bias.flatten()
        flat = columns.reshape(-1, n)
        rows = torch.nn.functional.embedding_bag(flat, weight, mode="sum")  # [*B * N, H]
        offset = torch.nn.functional.embedding_bag(flat, bias.unsqueeze(-1), mode="sum")
        q = (rows * hidden.reshape(-1, hidden.shape[-1])).sum(-1) + offset.squeeze(-1)
        return q.reshape(*lead, n)


def _head_agent_major(
    hidden: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor
) -> torch.Tensor:
    """The output layer of :meth:`AgentMLP.hidden_and_head` in agent-major layout: ``hidden
    [*B, N, H]`` with a shared ``weight [O, H]``, ``bias [O]`` or per-agent ``[N, O, H]``,
    ``[N, O]`` -> ``[N, *B, O]`` (contiguous; bias added inside the product)."""
    x = hidden.movedim(-2, 0).reshape(hidden.shape[-2], -1, hidden.shape[-1])  # [N, prod(B), H]
    if weight.ndim == 2:
        weight, bias = weight.expand(x.shape[0], -1, -1), bias.expand(x.shape[0], -1)
    out = torch.baddbmm(bias.unsqueeze(1), x, weight.mT)  # [N, prod(B), O]
    return out.view(x.shape[0], *hidden.shape[:-2], -1)
