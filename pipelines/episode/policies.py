"""One policy object per method: what the agent does with what it sees, step by step.

- ``pomp``: POMCP explores until a detection localises the target; docking then picks a
  destination pose and follows the shortest path there, re-localising and re-planning on later
  detections (`docking.docker.Docker` holds the rule). By default (``verification.enabled``)
  `pipelines.episode.verified.VerifiedSearchThenDock`: a detection is evidence for a target hypothesis, and the agent stops
  only where a hypothesis is confirmed (`planning.config.VerificationConfig`); with it off,
  `SearchThenDock`, the paper's rule: the first detection ends the search.
- ``partial-pomp``: the same without replanning (each docking plan is followed to its end).
- ``random``: `RandomWalk`, AVD's random baseline: a uniformly random action each step (a blocked
  one leaves the agent where it is and counts as a move); it has no docking policy and stops at
  the first pose of the success set (the benchmark's oracle stop), so its success rate is an upper
  bound for a random walk.

Blocked moves count as moves for every method, as in AVD's evaluator: POMCP may choose one (its
model allows every action; staying put is a revisit, which it penalises), docking never does (it
follows shortest paths), the random baseline often does. `tests/pipelines/test_aos.py` replays the
exported paths with AVD's rules and finds the same final images and lengths.

The episode loop (`pipelines.episode.runner`) calls, every step: `perceive` with the frame's
detections, `decide` (an action, or None to end the episode), then after the move `after_move`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from docking.docker import Docker
from docking.localiser import TargetLocaliser
from docking.path import MoveGraph
from docking.view_check import depth_view_check
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection
from planning.planner import ActiveSearchPlanner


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
        """The false-positive handling's state after this step's frame (see `VerifiedSearchThenDock`), or None."""

    @property
    def docker(self) -> Docker | None: ...


class ExcludingMoves(MoveGraph):
    """A `MoveGraph` whose `reachable_from` leaves out some poses: docking's destination choice
    (`docking.docker.Docker`) then never picks them (the destinations already checked)."""

    def __init__(self, base: MoveGraph, excluded: frozenset[int]) -> None:
        self.__dict__.update(base.__dict__)  # the same graph, and its cached matrices
        self.excluded = np.fromiter(excluded, dtype=np.int64)

    def reachable_from(self, start: int) -> np.ndarray:
        out = super().reachable_from(start)
        keep = out.copy()
        keep[self.excluded] = False
        return keep if keep.any() else out


class RandomWalk:
    """``random``: AVD's random baseline, stopping on the success set (see the module)."""

    docker = None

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

    def after_move(self, action: int, next_pose: int, next_observation: Callable[[], int]) -> None:
        pass

    def belief(self) -> None:
        return None

    def belief_entropy(self) -> None:
        return None

    def evidence(self) -> None:
        return None


class SearchThenDock:
    """``pomp`` (`replan` True) and ``partial-pomp`` (False): POMCP search, then docking."""

    def __init__(self, ctx: EpisodeContext, replan: bool) -> None:
        self.ctx = ctx
        bundle, scene = ctx.bundle, ctx.scene
        graph = bundle.pose_graph
        self.planner = ActiveSearchPlanner(graph, bundle.visibility, ctx.planner, seed=ctx.spec.seed, start_pose=ctx.start)
        depth_of = ctx.depth_loader()
        view_check = None
        if depth_of is not None:
            names = graph.image_names
            view_check = depth_view_check(bundle.camera_poses, scene.intrinsics, lambda pose: depth_of(names[pose]))
        self.replan = replan
        self._docker_args = (graph, bundle.visibility, bundle.grid.spec, view_check)
        self._docker = self.new_docker()
        self._depth_of = depth_of
        self.localiser = self.new_localiser()

    def new_docker(self, excluded: frozenset[int] = frozenset()) -> Docker:
        """A docking controller with no plan yet, that never picks a destination in `excluded`."""
        graph, visibility, grid_spec, view_check = self._docker_args
        moves = ExcludingMoves(self.ctx.moves, excluded) if excluded else self.ctx.moves
        return Docker(graph, visibility, grid_spec, replan=self.replan, config=self.ctx.docking, move_graph=moves, view_check=view_check)

    def new_localiser(self, fuse_depth: bool = False) -> TargetLocaliser:
        """A target localiser with no detections yet (it keeps the bearings it is given; with
        `fuse_depth`, its depth readings too: for one object's detections only)."""
        b = self.ctx.bundle
        return TargetLocaliser(self.ctx.scene.intrinsics, b.grid, b.visibility_range_m[1], self._depth_of, fuse_depth=fuse_depth)

    def evidence(self) -> dict | None:
        """The false-positive handling's state at this step (None: the paper's rule has none)."""
        return None

    @property
    def docker(self) -> Docker:
        return self._docker

    def perceive(self, step: int, pose: int, image: str, detections: list[Detection]) -> np.ndarray | None:
        if step == 0 and not detections:
            self.planner.observe(0)  # what the start frame shows conditions the first plan
        if not detections or not self._docker.accepts_detections:
            return None
        best = max(detections, key=lambda d: d.score)
        found = self.localiser.localise(image, self.ctx.camera_pose(image), best.box)
        if found is None:
            return None
        self._docker.on_detection(found.xyz_m, pose)
        return found.xyz_m

    def phase(self) -> str:
        return "dock" if self._docker.active else "search"

    def decide(self, pose: int, at_end: bool) -> Decision:
        if self._docker.active:
            action = self._docker.next_action(pose)
            return STOP if action is None or at_end else Decision(action)
        if at_end:
            return STOP
        action, stats = self.planner.plan()
        return Decision(action, float(stats.value), int(stats.simulations), float(stats.seconds), self.planner.belief_entropy())

    def after_move(self, action: int, next_pose: int, next_observation: Callable[[], int]) -> None:
        if not self._docker.active:
            # The observation of the *next* pose drives the belief update, as in POMCP.
            self.planner.update(action, next_pose, next_observation())

    def belief(self) -> np.ndarray:
        return self.planner.belief()

    def belief_entropy(self) -> float:
        return self.planner.belief_entropy()


def make_policy(ctx: EpisodeContext) -> Policy:
    """The policy of the spec's method (with the false-positive handling unless ``verification.enabled`` is false)."""
    method = ctx.spec.method
    if method == "pomp-online":
        from pipelines.episode.online import OnlineSearchThenDock
        return OnlineSearchThenDock(ctx)
    if method == "random":
        return RandomWalk(ctx)
    if ctx.planner.verification.enabled:
        from pipelines.episode.verified import VerifiedSearchThenDock
        return VerifiedSearchThenDock(ctx, replan=method == "pomp")
    return SearchThenDock(ctx, replan=method == "pomp")
