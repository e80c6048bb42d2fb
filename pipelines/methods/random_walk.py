"""``random``: AVD's random baseline, a uniformly random action each step (a blocked one leaves
the agent where it is and counts as a move). It has no docking policy and stops at the first pose
of the success set (the benchmark's oracle stop), so its success rate is an upper bound for a
random walk."""

from __future__ import annotations

import numpy as np

from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection
from pipelines.episode.policy import STOP, Decision, WithoutBelief
from pipelines.episode.registry import Method, register


class RandomWalk(WithoutBelief):
    """AVD's random baseline, stopping on the success set (see the module)."""

    def __init__(self, ctx: EpisodeContext) -> None:
        self.ctx = ctx
        self.rng = np.random.default_rng(ctx.spec.seed)

    def perceive(self, step: int, pose: int, image: str, detections: list[Detection]) -> None:
        return None

    def phase(self) -> str:
        return "random"

    def decide(self, pose: int, at_end: bool) -> Decision:
        if pose in self.ctx.success_poses or at_end:
            return STOP
        # AVD's random baseline samples every action uniformly; a blocked one leaves the agent
        # where it is and still counts as a move.
        return Decision(int(self.rng.integers(len(self.ctx.actions))))


register(Method("random", "Random walk", (120, 120, 120), settings=(), make_policy=RandomWalk, order=0))
