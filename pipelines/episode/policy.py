"""What the episode loop asks of a method: the `Policy` interface and its `Decision`s.

The episode loop (`pipelines.episode.runner`) calls, every step: `Policy.perceive` with the frame's
detections, `Policy.decide` (an action, or None to end the episode), then after the move
`Policy.after_move`. Methods are registered in `pipelines.episode.registry`; the built-in ones are
the modules of `pipelines.methods`.

Blocked moves count as moves for every method, as in AVD's evaluator: POMCP may choose one (its
model allows every action; staying put is a revisit, which it penalises), docking never does (it
follows shortest paths), the random baseline often does. `tests/pipelines/test_aos.py` replays the
exported paths with AVD's rules and finds the same final images and lengths.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from pipelines.episode.detectors import Detection

if TYPE_CHECKING:
    from docking.docker import Docker


@dataclass(frozen=True)
class Decision:
    """What a policy does at a step.

    Attributes:
        action: action index to take, or None: the episode ends at this pose.
        value: the planner's value of the chosen action (search steps), else None.
        simulations: POMCP simulations run for it (0 when nothing was planned).
        planning_seconds: planner wall time, seconds (0.0 when nothing was planned).
        belief_entropy: belief entropy before the move (search steps), nats; None otherwise.
    """

    action: int | None
    value: float | None = None
    simulations: int = 0
    planning_seconds: float = 0.0
    belief_entropy: float | None = None


STOP = Decision(None)


class Policy(Protocol):
    """What the episode loop asks of a method."""

    def perceive(self, step: int, pose: int, image: str, detections: list[Detection]) -> np.ndarray | None:
        """Take in the frame at `pose`; the world (3,) target estimate it made, if any."""

    def phase(self) -> str:
        """``search``, ``dock`` or ``random``: what the next decision is about."""

    def decide(self, pose: int, at_end: bool) -> Decision:
        """The move from `pose` (`at_end`: the move budget is spent, so stop)."""

    def after_move(self, action: int, next_pose: int, next_observation: Callable[[], int]) -> None:
        """The move was made; `next_observation()` is the detector's 0/1 at the new pose."""

    def belief(self) -> np.ndarray | None:
        """float64 probabilities over the candidate cells, None for a policy without a belief."""

    def belief_entropy(self) -> float | None:
        """Entropy of the belief, nats; None for a policy without a belief."""

    def evidence(self) -> dict | None:
        """The false-positive handling's state after this step's frame (see `pipelines.evidence.policy.EvidenceSearchThenDock`), or None."""

    @property
    def docker(self) -> "Docker | None": ...


class WithoutBelief:
    """The parts of `Policy` a method without a belief, evidence or docking shares (the random
    walk, an outside agent): the next frame reaches it through `perceive`, so a move needs no
    update."""

    docker = None

    def after_move(self, action: int, next_pose: int, next_observation: Callable[[], int]) -> None:
        pass

    def belief(self) -> None:
        return None

    def belief_entropy(self) -> None:
        return None

    def evidence(self) -> None:
        return None
