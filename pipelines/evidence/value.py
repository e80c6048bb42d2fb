"""Decisions from value: commit to docking, stop, give up and resume the search, last guess.

Every decision compares expected values in units of one success (the episode's reward), with a
move costing c = -step_reward / found_reward of the planner's rewards (``planner.rewards``: a
success is worth 1000 moves by default):

- docking to hypothesis h and stopping at its destination, d moves away:
  ``V_dock = P(h) s_h - c d``, with s_h = P(h's destinations show the target | h true);
- stopping here: ``V_stop = P(h) s``, s = 1 when this frame agrees with h, else s_h after the
  silence (`after_silent_destination`);
- resuming the search: ``V_search = P(elsewhere) (1 - m) (1 - g) σ - c min(B, τ)``: the target
  stands elsewhere, the search sees it within the B moves left (σ = min(1, B / τ)), the detector
  reports it (1 - m) and docking reaches a view of it (1 - g); τ = the moves the search needs to
  view the rest of the map, its effective unexplored cells (`pipelines.evidence.hypotheses`'s
  E N: a cell silent from k positions counts m_e^k) over the cells this episode has viewed per
  move so far.

Docking commits to the hypothesis of highest P(h) s_h when V_dock >= V_search and goes on while
that holds (a hypothesis whose views on the way fall silent is given up); at the destination the
agent stops when V_stop >= V_search, else the search resumes. Near the end of the budget σ falls
and V_search with it, so the likeliest hypothesis becomes the last guess without a rule of its own.

s_h treats a hypothesis' destinations as one bet on its estimate (they view the same estimate):
s_h = 1 - g until a destination of it is silent, then P(estimate right | silent) =
s m / (s m + 1 - s) (zero for a detector that never misses); a new localisation of h resets it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Outlook:
    """What the search has left (the module docstring).

    Attributes:
        moves_left: B, moves.
        p_elsewhere: P(the target stands outside every hypothesis), probability.
        effective_unexplored_cells: E N, cells.
        cells_per_move: candidate cells viewed so far per move made (at least one move), cells.
        move_cost: c, successes per move.
        miss: the detector's per-frame miss probability m.
        view_miss: g.
    """

    moves_left: int
    p_elsewhere: float
    effective_unexplored_cells: float
    cells_per_move: float
    move_cost: float
    miss: float
    view_miss: float

    @property
    def moves_to_explore(self) -> float:
        """τ, moves."""
        return self.effective_unexplored_cells / max(self.cells_per_move, 1e-9)

    @property
    def search_value(self) -> float:
        """V_search, successes."""
        tau = self.moves_to_explore
        sigma = 1.0 if tau <= 0 else min(1.0, self.moves_left / tau)
        return self.p_elsewhere * (1.0 - self.miss) * (1.0 - self.view_miss) * sigma - self.move_cost * min(self.moves_left, tau)


def dock_value(posterior: float, shows: float, moves: int, move_cost: float) -> float:
    """V_dock, successes: `posterior` P(h), `shows` s_h, `moves` d."""
    return posterior * shows - move_cost * moves


def after_silent_destination(shows: float, miss: float) -> float:
    """s_h after a destination of h was silent: P(estimate right | silent) = s m / (s m + 1 - s)."""
    num = shows * miss
    den = num + 1.0 - shows
    return num / den if den > 0 else 0.0


def move_cost(found_reward: float, step_reward: float) -> float:
    """c, successes per move, from the planner's rewards (a move's cost over a success's reward)."""
    if found_reward <= 0:
        raise ValueError(f"planner.rewards.found_reward must be > 0 for the evidence rule's exchange rate, got {found_reward}")
    return max(-step_reward, 0.0) / found_reward
