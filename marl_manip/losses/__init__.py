"""Multi-agent Q-learning losses: DA-RL (:class:`IndependentQLoss`), GT-RL (:class:`NashQLoss`)."""

from marl_manip.losses.independent_q import IndependentQLoss
from marl_manip.losses.nash_q import NashQLoss, NashStateValue

__all__ = ["IndependentQLoss", "NashQLoss", "NashStateValue"]
