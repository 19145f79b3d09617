"""Polyak averaging of a loss's target parameters in one multi-tensor op per update."""

from __future__ import annotations

import torch
from torchrl.objectives import SoftUpdate

__all__ = ["PolyakUpdate"]


class PolyakUpdate(SoftUpdate):
    r"""TorchRL's :class:`~torchrl.objectives.SoftUpdate`, whose :meth:`step` moves all target
    parameters in one ``torch._foreach_lerp_``.

    The same update as TorchRL's, :math:`\theta_t \leftarrow \theta_t + (1 - \epsilon)(\theta -
    \theta_t)` by the same op (TorchRL's ``TensorDict.lerp_`` calls ``torch._foreach_lerp_`` with
    the same weight ``1 - eps``), so the target parameters are the same to the bit; without the
    tensordicts of ``.data`` that TorchRL's step builds for the targets and sources at every call,
    which cost ten times the lerp on the default networks (``benchmarks/learner_update.py``). The
    tensors are read from the loss's parameter tensordicts at each step, so a loss whose
    parameters were replaced (``load_state_dict``, ``.to``) is still updated.

    Args and keyword args: :class:`~torchrl.objectives.SoftUpdate`'s (``loss_module``, ``eps`` or
    ``tau``).

    Example:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from marl_manip.losses import IndependentQLoss
        >>> net = TensorDictModule(
        ...     torch.nn.Linear(3, 4), in_keys=["obs"], out_keys=[("agents", "action_value")])
        >>> loss = IndependentQLoss(net)
        >>> updater = PolyakUpdate(loss, tau=0.5)
        >>> with torch.no_grad():
        ...     _ = net.module.bias.fill_(1.0)
        ...     _ = loss.target_value_network_params["module", "0", "module", "bias"].fill_(0.0)
        >>> updater.step()
        >>> loss.target_value_network_params["module", "0", "module", "bias"]
        tensor([0.5000, 0.5000, 0.5000, 0.5000])
    """

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(
                f"{type(self).__name__} must be initialized ({type(self).__name__}.init_()) "
                "before calling step()"
            )
        keys, sources = self._sources._items_list(True, True)
        target_keys, targets = self._targets._items_list(True, True)
        paired = [("target_" + key[0], *key[1:]) for key in map(_as_tuple, keys)]
        if list(map(_as_tuple, target_keys)) != paired:  # pair them by key, as TorchRL does
            targets = self._targets._values_list(True, True, sorting_keys=paired)
        if any(target.requires_grad for target in targets):
            raise RuntimeError("the target parameter is part of a graph.")
        torch._foreach_lerp_(
            [target.data for target in targets], [source.data for source in sources], 1 - self.eps
        )


def _as_tuple(key: str | tuple[str, ...]) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else key
