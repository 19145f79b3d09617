"""Batched, verified Nash equilibria of stage games, in torch.

Public names:

- :func:`solve_bimatrix` — equilibria of ``[*B, A1, A2]`` bimatrix games (pure enumeration,
  batched Lemke–Howson, support enumeration), every pair verified.
- :func:`solve_normal_form` — N-player games ``[*B, N, A1, ..., AN]``: pure equilibria, else a
  fictitious-play ε-equilibrium with its gap.
- :func:`solve_polymatrix` — N-player polymatrix games (``utility [*B, N, A]`` plus
  ``pairwise [*B, N, N, A, A]``): pure equilibria (exact enumeration for small joint spaces,
  best-response dynamics otherwise), else a fictitious-play ε-equilibrium, every profile verified
  by :func:`polymatrix_gap`.
- :class:`NashValueOperator` — a no-grad TensorDict module mapping joint Q-values to Nash
  strategies and values (GT-RL, eq. 7 of the paper); :func:`solve_stage_games` (the strategies
  of a joint Q's stage games) and :func:`expected_payoffs` (each agent's payoff under them) are
  its steps, all in :mod:`marl_manip.nash.stage_game`.
- :class:`BimatrixSolution`, :class:`NormalFormSolution`, :class:`PolymatrixSolution` — frozen
  results.
- Tolerance constants: :data:`NASH_TOL`, :data:`DIST_TOL`, :data:`TIE_TOL`, :data:`PIVOT_TOL`,
  :data:`RATIO_TOL`,
  :data:`MAX_PIVOTS`.
"""

from .bimatrix import solve_bimatrix
from .normal_form import solve_normal_form
from .polymatrix import solve_polymatrix
from .polymatrix_game import polymatrix_gap, polymatrix_to_normal_form
from .pure import pure_equilibria
from .result import BimatrixSolution, NormalFormSolution, PolymatrixSolution
from .stage_game import NashValueOperator, expected_payoffs, solve_stage_games
from .tolerances import (
    DIST_TOL,
    FICTITIOUS_PLAY_ITERS,
    MAX_PIVOTS,
    NASH_TOL,
    PIVOT_TOL,
    RATIO_TOL,
    SUPPORT_ENUMERATION_MAX_PAIRS,
    TIE_TOL,
)

__all__ = [
    "solve_bimatrix",
    "solve_normal_form",
    "solve_polymatrix",
    "polymatrix_gap",
    "polymatrix_to_normal_form",
    "PolymatrixSolution",
    "NashValueOperator",
    "expected_payoffs",
    "solve_stage_games",
    "BimatrixSolution",
    "NormalFormSolution",
    "pure_equilibria",
    "NASH_TOL",
    "DIST_TOL",
    "TIE_TOL",
    "PIVOT_TOL",
    "RATIO_TOL",
    "MAX_PIVOTS",
    "SUPPORT_ENUMERATION_MAX_PAIRS",
    "FICTITIOUS_PLAY_ITERS",
]
