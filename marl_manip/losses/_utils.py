"""Helpers shared by the multi-agent Q losses: done expansion, shape checks, reductions."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def expand_group_flag(
    tensordict: TensorDictBase,
    key: NestedKey,
    target_shape: torch.Size,
    *,
    fallback: NestedKey | None = None,
) -> None:
    """Writes ``("next", *key)`` expanded to ``target_shape`` (the per-agent reward shape).

    Done and terminated flags may sit at the root (``[*B, 1]``) or in the agent group
    (``[*B, n_agents, 1]``). The flag is read from ``("next", *key)``; where that entry is
    missing, from the root entry with the same leaf name; where that is missing too, from
    ``("next", *fallback)`` (terminated falls back on done, as in TorchRL's estimators).
    The expanded flag is written back at ``("next", *key)`` of ``tensordict``, which must be
    a (shallow) copy of the user's data.

    Raises:
        KeyError: if none of the candidate entries is present.
        ValueError: if the flag cannot be broadcast to ``target_shape``.
    """
    key = _as_tuple(key)
    candidates = [("next", *key), ("next", key[-1])]
    if fallback is not None:
        fallback = _as_tuple(fallback)
        candidates += [("next", *fallback), ("next", fallback[-1])]
    flag = None
    for candidate in candidates:
        flag = tensordict.get(candidate, default=None)
        if flag is not None:
            break
    if flag is None:
        raise KeyError(
            f"None of the entries {candidates} is present in the input tensordict; "
            "the loss needs a done/terminated flag at the root ([*B, 1]) or in the agent "
            "group ([*B, n_agents, 1])."
        )
    n_lead = len(target_shape) - 2  # [*B]
    if flag.ndim == n_lead + 1:  # root flag [*B, 1]: insert the agent dim
        flag = flag.unsqueeze(-2)
    try:
        flag = flag.expand(target_shape)
    except RuntimeError as err:
        raise ValueError(
            f"The flag {candidate} has shape {tuple(flag.shape)}, which cannot be expanded to "
            f"the per-agent reward shape {tuple(target_shape)} ([*B, n_agents, 1])."
        ) from err
    tensordict.set(("next", *key), flag)


def reduce_per_agent(loss_module, loss: torch.Tensor, tensordict: TensorDictBase):
    """Reduces ``loss [*B, n_agents]`` over the batch separately for each agent.

    Returns ``loss`` unchanged (``[*B, n_agents]``) when ``loss_module.reduction`` is
    ``"none"``, otherwise a ``[n_agents]`` tensor. Masks and priority weights are applied by
    :meth:`~torchrl.objectives.LossModule._reduce_loss`.
    """
    weights = loss_module._maybe_get_priority_weight(tensordict)
    if loss_module.reduction == "none":
        return loss_module._reduce_loss(loss, tensordict, weights=weights)
    return torch.stack(
        [
            loss_module._reduce_loss(loss[..., k], tensordict, weights=weights)
            for k in range(loss.shape[-1])
        ]
    )


def refresh_sequence_keys(sequence: TensorDictSequential) -> None:
    """Recomputes a ``TensorDictSequential``'s in/out keys after its stages changed keys."""
    in_keys, out_keys = sequence._compute_in_and_out_keys(list(sequence.module))
    sequence.in_keys = in_keys
    sequence.out_keys = out_keys


def check_action_range(action: torch.Tensor, n_actions, key) -> None:
    """Raises a ValueError if ``action [*B, n_agents]`` leaves ``[0, A_i)`` for some agent ``i``."""
    high = torch.tensor(tuple(n_actions), device=action.device)
    if ((action < 0) | (action >= high)).any():
        raise ValueError(
            f"The action {key!r} holds values outside [0, A_i) for n_actions={tuple(n_actions)}."
        )


def check_shape(name: str, tensor: torch.Tensor, expected: tuple, layout: str) -> None:
    """Raises a ValueError naming ``name`` if ``tensor.shape`` differs from ``expected``."""
    if tuple(tensor.shape) != tuple(expected):
        raise ValueError(
            f"{name} has shape {tuple(tensor.shape)}, expected {tuple(expected)} ({layout})."
        )


class GreedyStateValue(TensorDictModuleBase):
    """Writes ``max_a Q^k(s, a)`` of a per-agent Q ``[*B, n_agents, A]`` as ``[*B, n_agents, 1]``.

    The keys are read from the owning loss's ``tensor_keys`` at call time, so that
    ``set_keys`` on the loss rewires this stage too.
    """

    def __init__(self, tensor_keys) -> None:
        super().__init__()
        self._keys = tensor_keys

    @property
    def in_keys(self):
        return [self._keys.action_value]

    @property
    def out_keys(self):
        return [self._keys.value]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q = tensordict.get(self._keys.action_value)
        tensordict.set(self._keys.value, q.max(dim=-1, keepdim=True).values)
        return tensordict
