"""Named tolerances and caps of the Nash solvers.

Every solver in :mod:`marl_manip.nash` reads its defaults from here and lets each call override
them. All tolerances are *relative*: payoffs are first mapped to ``[0, 1]`` per game
(``(M - min) / range``, see :func:`marl_manip.nash.verify.payoff_scale`), so one number means the
same thing for rewards in metres and in thousands.

Values:

- ``NASH_TOL = 1e-6``: a pair is accepted as an equilibrium when its Nash gap (largest regret of the
  two players) is at most ``NASH_TOL`` times the game's payoff range.
- ``DIST_TOL = 1e-6``: a strategy counts as a probability distribution when every entry is at least
  ``-DIST_TOL`` and its entries sum to 1 within ``DIST_TOL`` (absolute; computed in float64, so a
  float32 strategy rounded from an exact one passes). Verification requires it of every returned
  strategy: regrets alone would accept all-zero "strategies" with gap 0.
- ``TIE_TOL = 1e-9``: two payoffs closer than ``TIE_TOL`` times the range count as tied when
  building best-response masks for pure equilibria.
- ``PIVOT_TOL = 1e-10``: a tableau entry must exceed this to be eligible as a Lemke–Howson pivot
  (same value as QuantEcon's ``TOL_PIV``).
- ``RATIO_TOL = 1e-13``: two minimum-ratio candidates closer than this are tied and go to the
  lexicographic tie break (QuantEcon uses ``1e-15``; payoffs here live in ``[1, 2]``).
- ``MAX_PIVOTS = 2000``: pivot cap per Lemke–Howson path.
- ``SUPPORT_ENUMERATION_MAX_PAIRS = 70_000``: support enumeration refuses games with more support
  pairs than this (``(2**A1 - 1) * (2**A2 - 1)``; 8×8 games have 65,025).
- ``FALLBACK_SUPPORT_ENUMERATION_MAX_ACTIONS = 6``: ``solve_bimatrix`` retries a game that failed
  verification with support enumeration only when both players have at most this many actions.
- ``FICTITIOUS_PLAY_ITERS = 2000``: iterations of the N-player fictitious-play fallback.
- ``POLYMATRIX_ENUMERATE_MAX = 4096``: ``solve_polymatrix`` enumerates pure equilibria exactly
  when the joint space ``A^N`` has at most this many actions (3 x 15 actions: 3,375), else it runs
  best-response dynamics.
- ``POLYMATRIX_RANDOM_STARTS = 8``: random starts of those best-response dynamics (beside two
  deterministic ones).
- ``POLYMATRIX_BR_ROUNDS = 10``: best-response rounds per start. Starts are worth more than
  rounds: a start that settles does so within a few rounds, further rounds mostly iterate
  cycling starts, and more starts find more equilibria. The verified fraction and the solve's
  cost of (starts, rounds) pairs on the learner's stage games are in BENCHMARKS.md, section
  "GT-RL pairwise" (``benchmarks/polymatrix_solver.py``).
"""

from __future__ import annotations

NASH_TOL: float = 1e-6
DIST_TOL: float = 1e-6
TIE_TOL: float = 1e-9
PIVOT_TOL: float = 1e-10
RATIO_TOL: float = 1e-13
MAX_PIVOTS: int = 2000
SUPPORT_ENUMERATION_MAX_PAIRS: int = 70_000
FALLBACK_SUPPORT_ENUMERATION_MAX_ACTIONS: int = 6
FICTITIOUS_PLAY_ITERS: int = 2000
POLYMATRIX_ENUMERATE_MAX: int = 4096
POLYMATRIX_RANDOM_STARTS: int = 8
POLYMATRIX_BR_ROUNDS: int = 10

__all__ = [
    "NASH_TOL",
    "DIST_TOL",
    "TIE_TOL",
    "PIVOT_TOL",
    "RATIO_TOL",
    "MAX_PIVOTS",
    "SUPPORT_ENUMERATION_MAX_PAIRS",
    "FALLBACK_SUPPORT_ENUMERATION_MAX_ACTIONS",
    "FICTITIOUS_PLAY_ITERS",
    "POLYMATRIX_ENUMERATE_MAX",
    "POLYMATRIX_RANDOM_STARTS",
    "POLYMATRIX_BR_ROUNDS",
]
