"""Frozen result containers returned by the Nash solvers."""

from __future__ import annotations

from dataclasses import dataclass

import torch


class _Solution:
    """What every solver result offers beside its fields ``nash_gap`` and ``converged`` ``[*B]``."""

    nash_gap: torch.Tensor
    converged: torch.Tensor

    @property
    def residual(self) -> torch.Tensor:
        """Alias of :attr:`nash_gap` (the QuantEcon-style name)."""
        return self.nash_gap

    def converged_frac(self) -> float:
        """Fraction of games whose profile was verified (log it as ``nash/converged_frac``)."""
        if self.converged.numel() == 0:
            return 1.0
        return float(self.converged.double().mean())


@dataclass(frozen=True)
class BimatrixSolution(_Solution):
    """A verified strategy pair for each game of a batch ``[*B]``.

    Attributes:
        pi1: player 1's mixed strategy ``[*B, A1]`` (non-negative, sums to 1).
        pi2: player 2's mixed strategy ``[*B, A2]``.
        values: ``[*B, 2]``, ``values[..., k] = pi1ᵀ M^k pi2``.
        nash_gap: ``[*B]``, the larger regret of the two players,
            ``max(max_i (M¹ pi2)_i - pi1ᵀM¹pi2, max_j (pi1ᵀM²)_j - pi1ᵀM²pi2)``, in payoff units.
        converged: ``bool[*B]``, ``nash_gap <= tol * payoff range`` of that game. A ``False``
            entry is *not* an equilibrium: it is the best pair found, returned with its gap.
        pure: ``bool[*B]``, both strategies are one-hot.
        num_iter: ``int64[*B]``, Lemke–Howson pivots spent on the game (summed over the labels
            tried; 0 when a pure equilibrium or support enumeration settled it).
        method: the ``method`` argument that produced the batch.
        tol: the relative Nash-gap tolerance used for ``converged``.
        tie_tol: the relative tie tolerance of the best-response masks.
        pivot_tol: the Lemke–Howson pivot tolerance.
        max_pivots: the Lemke–Howson pivot cap per path.
    """

    pi1: torch.Tensor
    pi2: torch.Tensor
    values: torch.Tensor
    nash_gap: torch.Tensor
    converged: torch.Tensor
    pure: torch.Tensor
    num_iter: torch.Tensor
    method: str
    tol: float
    tie_tol: float
    pivot_tol: float
    max_pivots: int

    @property
    def batch_shape(self) -> torch.Size:
        """The batch shape ``[*B]``."""
        return self.nash_gap.shape


@dataclass(frozen=True)
class _ProfileSolution(_Solution):
    """The fields of an N-player result: a strategy profile per game of a batch ``[*B]``.

    ``strategies [*B, N, A]``, ``values [*B, N]``, ``nash_gap``, ``converged``, ``pure`` and
    ``num_iter`` ``[*B]``; each subclass documents them and adds its own after them.
    """

    strategies: torch.Tensor
    values: torch.Tensor
    nash_gap: torch.Tensor
    converged: torch.Tensor
    pure: torch.Tensor
    num_iter: torch.Tensor


@dataclass(frozen=True)
class NormalFormSolution(_ProfileSolution):
    """A strategy profile for each N-player game of a batch ``[*B]``.

    Attributes:
        strategies: ``[*B, N, A_max]`` with ``A_max = max_i A_i``; row ``i`` holds player ``i``'s
            mixed strategy over its ``A_i`` actions followed by zeros.
        values: ``[*B, N]`` expected payoff of each player.
        nash_gap: ``[*B]`` the largest regret over players, in payoff units.
        converged: ``bool[*B]``, ``nash_gap <= tol * payoff range``.
        pure: ``bool[*B]``, the profile is a pure equilibrium.
        num_iter: ``int64[*B]`` fictitious-play iteration of the returned profile (0 for pure
            equilibria).
        num_actions: ``(A_1, ..., A_N)``.
        tol: relative Nash-gap tolerance used for ``converged``.
        tie_tol: relative tie tolerance of the best-response masks.
    """

    num_actions: tuple[int, ...]
    tol: float
    tie_tol: float


@dataclass(frozen=True)
class PolymatrixSolution(_ProfileSolution):
    """A verified strategy profile for each polymatrix game of a batch ``[*B]``.

    Attributes:
        strategies: ``[*B, N, A]``, each player's mixed strategy (non-negative, sums to 1).
        values: ``[*B, N]``, each player's expected payoff under the profile.
        nash_gap: ``[*B]``, the largest regret over players (best-response value minus current
            value), in payoff units, computed from the payoffs by ``polymatrix_gap``.
        converged: ``bool[*B]``, every player's regret is at most ``tol`` times its payoff range.
            A ``False`` entry is *not* an equilibrium: it is the best profile found, with its gap.
        pure: ``bool[*B]``, the profile is a verified pure equilibrium (one-hot and converged;
            a least-regret pure profile returned without convergence is not flagged).
        num_iter: ``int64[*B]``, best-response rounds (pure search) or the fictitious-play
            iteration of the returned profile (0 when enumeration settled it).
        exhaustive: ``True`` when pure equilibria were enumerated exactly (``A^N`` at most
            ``enumerate_max``): then ``pure == False`` means the game has no pure equilibrium.
            ``False``: best-response dynamics searched, and a pure equilibrium may be missed.
        tol: relative Nash-gap tolerance used for ``converged``.
        tie_tol: relative tie tolerance of the best responses.
        max_iter: fictitious-play iteration cap.
    """

    exhaustive: bool
    tol: float
    tie_tol: float
    max_iter: int
