"""Dueling Q head: action values from a state value and mean-centred advantages."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["DuelingHead"]


class DuelingHead(nn.Module):
    r"""Action values ``[*B, A]`` from a state value and advantages ``[*B, 1 + A]``.

    :math:`Q(s, a) = V(s) + A(s, a) - \frac{1}{|A|} \sum_b A(s, b)`.

    The dueling architecture (Wang et al., ICML 2016) with its mean-centred aggregation: a network
    with ``1 + A`` outputs gives the state value in output ``0`` and the advantages in outputs
    ``1..A``. The greedy action depends on the advantages alone, so a change of the state value,
    which most of the TD error moves near a goal where the actions' values are close, does not
    reorder the actions. Put it after any network: ``nn.Sequential(AgentMLP(obs_dim, 1 + A, N),
    DuelingHead())`` is a per-agent dueling Q ``[*B, N, A]``.

    Examples:
        >>> import torch
        >>> out = torch.tensor([[1.0, 0.5, -0.5, 0.0]])  # V = 1, advantages (0.5, -0.5, 0)
        >>> DuelingHead()(out)
        tensor([[1.5000, 0.5000, 1.0000]])
    """

    def forward(self, value_and_advantages: torch.Tensor) -> torch.Tensor:
        if value_and_advantages.shape[-1] < 2:
            raise ValueError(
                f"DuelingHead needs [*B, 1 + A] with A >= 1 (a value and A advantages); got shape "
                f"{tuple(value_and_advantages.shape)}"
            )
        value, advantages = value_and_advantages[..., :1], value_and_advantages[..., 1:]
        return value + advantages - advantages.mean(-1, keepdim=True)
