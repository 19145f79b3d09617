"""Multi-agent Q-learning losses: DA-RL (:class:`IndependentQLoss`), GT-RL (:class:`NashQLoss`,
:class:`PairwiseNashQLoss` for many agents).

Both derive from :class:`GroupQLoss`, which holds the shared machinery (value stage, flags, checks,
loss terms); a new group Q loss subclasses it (see :mod:`marl_manip.losses.group_q`).
"""

from marl_manip.losses.group_q import GroupQLoss
from marl_manip.losses.independent_q import IndependentQLoss
from marl_manip.losses.nash_q import NashQLoss, NashStateValue
from marl_manip.losses.pairwise_nash_q import PairwiseNashQLoss, PolymatrixStateValue

__all__ = [
    "GroupQLoss",
    "IndependentQLoss",
    "NashQLoss",
    "NashStateValue",
    "PairwiseNashQLoss",
    "PolymatrixStateValue",
]
