"""Multi-agent Q-learning losses: DA-RL (:class:`IndependentQLoss`), GT-RL (:class:`NashQLoss`,
:class:`PairwiseNashQLoss` for many agents).

All derive from :class:`GroupQLoss`, which holds the shared machinery (``forward``, value stage,
flags, checks, loss terms); a new group Q loss subclasses it (see :mod:`marl_manip.losses.group_q`).
The Nash-Q losses share :class:`~marl_manip.losses.nash_target.NashTargetLoss` (the solving value
stage, ``double_nash`` and the ``"nash"`` diagnostics). :class:`PolyakUpdate` is TorchRL's
``SoftUpdate`` of their target parameters in one multi-tensor op.
"""

from marl_manip.losses.group_q import GroupQLoss
from marl_manip.losses.independent_q import IndependentQLoss
from marl_manip.losses.nash_q import NashQLoss, NashStateValue
from marl_manip.losses.pairwise_nash_q import PairwiseNashQLoss, PolymatrixStateValue
from marl_manip.losses.soft_update import PolyakUpdate

__all__ = [
    "GroupQLoss",
    "IndependentQLoss",
    "NashQLoss",
    "NashStateValue",
    "PairwiseNashQLoss",
    "PolymatrixStateValue",
    "PolyakUpdate",
]
