"""Multi-agent Q-learning losses: DA-RL (:class:`IndependentQLoss`) and GT-RL (:class:`NashQLoss`).

Both derive from :class:`GroupQLoss`, which holds the shared machinery (value stage, flags, checks,
loss terms); a new group Q loss subclasses it (see :mod:`marl_manip.losses.group_q`).
"""

from marl_manip.losses.group_q import GroupQLoss
from marl_manip.losses.independent_q import IndependentQLoss
from marl_manip.losses.nash_q import NashQLoss, NashStateValue

__all__ = ["GroupQLoss", "IndependentQLoss", "NashQLoss", "NashStateValue"]
