"""The base of the Nash-Q losses: a stage-game solving value stage and its ``nash/`` diagnostics.

:class:`~marl_manip.losses.NashQLoss` (joint-action Q) and
:class:`~marl_manip.losses.PairwiseNashQLoss` (pairwise Q) differ in their Q network's output and
their stage game; both bootstrap on the stage-game Nash value of the next state, offer
``double_nash`` and report the solver on the next states under ``"nash"``. :class:`NashStage` holds
the solving stage's bookkeeping (last solution, seconds spent solving, diagnostics) and
:class:`NashTargetLoss` the loss's part (the stage, ``double_nash``, the ``"nash"`` output).

:class:`NashStage` solves nothing itself: it is the keyed adapter between a loss's
``tensor_keys`` and the solvers (:mod:`marl_manip.nash.stage_game` for a joint Q,
:func:`~marl_manip.nash.solve_polymatrix` for a pairwise Q). It stays with the losses because
what it adds (keys read from the owning loss at call time, the solve timer, the ``"nash"``
diagnostics) is the loss's, and :mod:`marl_manip.nash` does not depend on the losses.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey

from marl_manip.losses.group_q import GroupQLoss

__all__ = ["NashStage", "NashTargetLoss"]


class NashStage(TensorDictModuleBase):
    """Value stage that solves stage games: writes ``tensor_keys.value`` ``[*B, N, 1]``.

    Keeps the last solution (``last_solution``, with ``pure``, ``converged`` and ``nash_gap``
    ``[*B]``) and the seconds spent solving since the last :meth:`reset` (``solve_time``). Keys
    are read from the owning loss's ``tensor_keys`` at call time. A subclass gives ``in_keys``,
    ``forward`` and a ``solve`` that calls :meth:`_timed_solve`.
    """

    def __init__(self, tensor_keys) -> None:
        super().__init__()
        self._keys = tensor_keys
        self.last_solution = None
        self.solve_time = 0.0

    @property
    def out_keys(self):
        return [self._keys.value]

    def reset(self) -> None:
        """Forgets the last solution and the solve time (at the start of a loss call)."""
        self.solve_time, self.last_solution = 0.0, None

    def _timed_solve(self, solve: Callable, *args):
        """Returns ``solve(*args)``, adding the seconds it took to ``solve_time``."""
        start = time.perf_counter()
        result = solve(*args)
        self.solve_time += time.perf_counter() - start
        return result

    def diagnostics(self) -> TensorDict:
        """``pure_frac``, ``converged_frac``, ``gap_mean``, ``gap_max`` and ``solve_time``."""
        solution = self.last_solution
        gap = solution.nash_gap.float()
        return TensorDict(
            {
                "pure_frac": solution.pure.float().mean(),
                "converged_frac": solution.converged.float().mean(),
                "gap_mean": gap.mean(),
                "gap_max": gap.max() if gap.numel() else gap.new_zeros(()),
                "solve_time": torch.tensor(self.solve_time),
            },
            [],
        )


class NashTargetLoss(GroupQLoss):
    """Base of the Nash-Q losses: a :class:`GroupQLoss` whose value stage is a :class:`NashStage`.

    Args:
        value_network (TensorDictModule): the Q network.
        make_stage: ``tensor_keys -> NashStage``, the value stage (built once the keys exist).

    Keyword Args:
        double_nash (bool): equilibrium from the online network, values from the target.
            Requires ``delay_value=True``.
        loss_function, reduction, delay_value, use_prioritized_weights: as in
            :class:`GroupQLoss`.

    A subclass adds its network's keys to ``_AcceptedKeys`` and gives
    :meth:`GroupQLoss._predicted_q` and :meth:`GroupQLoss._double_next_value`; ``forward`` adds
    the stage's diagnostics under ``"nash"`` to the TD loss terms.
    """

    @dataclass
    class _AcceptedKeys(GroupQLoss._AcceptedKeys):
        """The keys of :class:`GroupQLoss._AcceptedKeys`, and:

        Attributes:
            value (NestedKey): stage-game Nash value ``[*B, n_agents, 1]`` written by the
                :class:`NashStage` and read by the value estimator.
                Defaults to ``("agents", "nash_value")``.
        """

        value: NestedKey = ("agents", "nash_value")

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def __init__(
        self,
        value_network: TensorDictModule,
        make_stage: Callable[..., NashStage],
        *,
        double_nash: bool,
        loss_function: str,
        reduction: str,
        delay_value: bool,
        use_prioritized_weights: str | bool,
    ) -> None:
        super().__init__(
            loss_function=loss_function,
            reduction=reduction,
            delay_value=delay_value,
            use_prioritized_weights=use_prioritized_weights,
        )
        self._require_target("double_nash", double_nash)
        self.double_nash = double_nash
        stage = make_stage(self.tensor_keys)
        self.__dict__["nash_stage"] = stage  # not a registered submodule: it has no parameters
        self._set_value_network(value_network, stage)

    @property
    def _double_estimator(self) -> bool:
        return self.double_nash

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Computes the per-agent Nash-Q TD loss on ``tensordict`` (see the class docstring)."""
        self.nash_stage.reset()
        out = super().forward(tensordict)
        out.set("nash", self.nash_stage.diagnostics())  # the solver on the next states
        return out
