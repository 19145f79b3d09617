"""Equilibrium selection rules shared by the solvers.

- ``"welfare"``: the equilibrium with the largest ``v1 + v2`` (sum of the players' values). For a
  team game (``M¹ == M²``) among pure equilibria this is the best joint action.
- ``"first"``: the first equilibrium in the solver's own order (row-major joint action for pure
  equilibria, label order for Lemke–Howson, support size then lexicographic order for support
  enumeration).
- ``"player1"`` / ``"player2"`` (``"player{k}"`` for N players): the largest value of that player.

Ties are broken towards the first equilibrium in the solver's order, so results are deterministic.
"""

from __future__ import annotations

import torch

BIMATRIX_SELECTIONS: tuple[str, ...] = ("welfare", "first", "player1", "player2")


def selections_for(n_players: int) -> tuple[str, ...]:
    """The valid ``selection`` names for an ``n_players`` game."""
    return ("welfare", "first", *(f"player{k + 1}" for k in range(n_players)))


def selection_score(values: torch.Tensor, selection: str) -> torch.Tensor:
    """Score ``[...]`` to maximise for candidate values ``[..., n_players]``.

    ``"first"`` scores every candidate 0, so a first-max argmax picks the first valid one.
    """
    if selection == "welfare":
        return values.sum(-1)
    if selection == "first":
        return torch.zeros_like(values[..., 0])
    k = int(selection.removeprefix("player")) - 1
    return values[..., k]


def select_candidates(
    score: torch.Tensor, valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pick one valid candidate per game.

    Args:
        score: ``[G, K]`` higher is better.
        valid: ``bool[G, K]``.

    Returns:
        ``(index [G], found bool[G])``; ``index`` is the first valid maximiser (0 when none).
    """
    neg_inf = torch.tensor(float("-inf"), dtype=score.dtype, device=score.device)
    masked = torch.where(valid, score, neg_inf)
    best = masked.amax(-1, keepdim=True)
    hit = valid & (masked == best)
    index = hit.to(torch.uint8).argmax(-1)
    return index, valid.any(-1)
