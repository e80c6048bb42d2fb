"""One policy object per method: what the agent does with what it sees, step by step.

- ``pomp``: POMCP explores until a detection localises the target; docking then picks a
  destination pose and follows the shortest path there, re-localising and re-planning on later
  detections (`docking.docker.Docker` holds the rule). By default (``verification.enabled``)
  `VerifiedSearchThenDock`: a detection is evidence for a target hypothesis, and the agent stops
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

from docking.destination import target_column
from docking.docker import Docker
from docking.localise import bearing_ray_world
from docking.localiser import TargetLocaliser
from docking.path import MoveGraph
from docking.view_check import depth_view_check, project_point
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection
from planning.hypotheses import Hypotheses, Hypothesis, Probe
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

    def new_localiser(self) -> TargetLocaliser:
        """A target localiser with no detections yet (it keeps the bearings it is given)."""
        b = self.ctx.bundle
        return TargetLocaliser(self.ctx.scene.intrinsics, b.grid, b.visibility_range_m[1], self._depth_of)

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
        found = self.localiser.localise(image, self.ctx.scene.image(image).T_world_cam, best.box)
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


#: The localiser's estimates that rest on the bearing alone (no depth reading).
BEARING_ONLY = ("triangulation", "box-height")
#: The last moves of the budget in which `VerifiedSearchThenDock` weighs a last guess, moves.
LAST_GUESS_WINDOW = 40


class VerifiedSearchThenDock(SearchThenDock):
    """`SearchThenDock` that survives false positives (``verification.enabled``, the default): a
    detection is evidence for a target hypothesis (`planning.hypotheses`); docking heads for the
    best live one and stops only where it is confirmed (the rule: `planning.config.VerificationConfig`).
    Every frame conditions the planner's belief through its detector model, docking included, so
    the search resumes where it should.
    """

    def __init__(self, ctx: EpisodeContext, replan: bool) -> None:
        super().__init__(ctx, replan)
        self.cfg = ctx.planner.verification
        self.hypotheses = Hypotheses(self.cfg)
        self._localisers: dict[int, TargetLocaliser] = {}
        self._depth_read: set[int] = set()  # read from depth once: a bearing-only guess no longer moves them
        self._refined: set[int] = set()  # of them, those first read from depth in this frame
        self._committed: Hypothesis | None = None
        self._agreeing: set[int] = set()  # hypotheses this frame backs
        self._fresh: set[int] = set()  # of them, those this frame added support to
        self._event: str | None = None
        self._step = 0
        self._final = False  # docking toward the last guess: stop at its destination whatever is there
        self._max_range_m = float(ctx.bundle.visibility_range_m[1])
        spec, vis = ctx.bundle.grid.spec, ctx.bundle.visibility
        self._centres_xy = spec.cell_to_world(spec.unflatten(vis.candidate_cells))

    def perceive(self, step: int, pose: int, image: str, detections: list[Detection]) -> np.ndarray | None:
        self._event, self._step = None, step
        if step == 0:
            self.planner.observe(int(bool(detections)))
        T = self.ctx.scene.image(image).T_world_cam
        hyps = self.hypotheses
        was_live = {h.id for h in hyps.items if hyps.live(h)}
        self._agreeing = self._assign(step, pose, image, T, detections)
        for h in hyps.items:
            if h.id not in self._agreeing and pose not in h.support and self._should_see(h, pose, T):
                h.unseen.add(pose)
        dropped = [h.id for h in hyps.items if h.id in was_live and not hyps.live(h)]
        if dropped:
            self._event = "dropped " + ",".join(map(str, dropped))
        return self._commit(pose)

    def _assign(self, step: int, pose: int, image: str, T: np.ndarray, detections: list[Detection]) -> set[int]:
        """Back with each localised detection the hypothesis it agrees with, or open one; the ids backed."""
        intrinsics = self.ctx.scene.intrinsics
        probes, boxes = [], []
        for det in detections:
            one = self.new_localiser().localise(image, T, det.box)  # this view alone
            if one is not None:
                probes.append(Probe(one.xyz_m, T[:3, 3].copy(), bearing_ray_world(det.box, intrinsics, T), one.estimate in BEARING_ONLY))
                boxes.append(det.box)
        backed: set[int] = set()
        self._fresh, self._refined = set(), set()
        for h, box in zip(self.hypotheses.assign(probes, self._max_range_m), boxes):
            backed.add(h.id)
            if pose in h.support:
                continue  # a frame seen again adds nothing (AVD's frames are fixed): no re-localisation
            found = self._localisers.setdefault(h.id, self.new_localiser()).localise(image, T, box)
            if found is not None and (found.from_depth or h.id not in self._depth_read):
                h.xyz_m = found.xyz_m
                if found.from_depth and h.id not in self._depth_read:
                    self._depth_read.add(h.id)
                    self._refined.add(h.id)
            h.support.add(pose)
            h.unseen.discard(pose)
            h.last_step = step
            self._fresh.add(h.id)
        return backed

    def _should_see(self, h: Hypothesis, pose: int, T: np.ndarray) -> bool:
        """Whether the frame at `pose` should show `h`: it projects inside the middle of the image
        (`VerificationConfig.view_margin`), in range, and the visibility cache sees its cell."""
        width = self.ctx.scene.intrinsics.width
        u, _, z = project_point(h.xyz_m, T, self.ctx.scene.intrinsics)
        margin = self.cfg.view_margin * width
        if not (0 < z <= self._max_range_m and margin <= u <= width - margin):
            return False
        vis = self.ctx.bundle.visibility
        col = target_column(h.xyz_m[:2], vis, self.ctx.bundle.grid.spec, self.ctx.docking.snap_radius_m)
        seen = vis.seen_from(pose)
        j = int(np.searchsorted(seen, col))
        return col >= 0 and j < seen.shape[0] and int(seen[j]) == col

    def _commit(self, pose: int) -> np.ndarray | None:
        """Dock toward the best eligible hypothesis (a new plan when it changes, a re-plan when a new
        view refined it); its estimate when (re-)planned, else None."""
        best = self._committed if self._final else self.hypotheses.best()
        if best is None:
            if self._committed is not None:
                self._committed, self._docker = None, self.new_docker()
            return None
        if best is not self._committed:
            self._committed, self._docker = best, self.new_docker(frozenset(best.tried))
        elif best.id not in self._fresh or not self._docker.accepts_detections:
            return None
        self._docker.on_detection(best.xyz_m, pose, refined=best.id in self._refined)
        return best.xyz_m

    def decide(self, pose: int, at_end: bool) -> Decision:
        for _ in range(len(self.hypotheses.items) + 1):  # each pass holds one hypothesis back
            if not self._docker.active:
                break
            action = self._docker.next_action(pose)
            if action is not None:
                return STOP if at_end else Decision(action)
            if at_end or self._final or self._verified(pose):
                return STOP
            if not self._docker.active:
                self._commit(pose)
        if at_end:
            return STOP
        if self._last_guess(pose):
            return self.decide(pose, at_end)
        return super().decide(pose, at_end)

    def _verified(self, pose: int) -> bool:
        """At the destination: stop if the hypothesis is confirmed and the frame shows it (or it
        has `VerificationConfig.stop_views` views); else try the next destination for it, up to
        `destination_tries` in all; then it waits for one more agreeing view, and if this frame did
        not even show it, its detections are retracted from the belief and its cells lowered."""
        h, hyps = self._committed, self.hypotheses
        assert h is not None
        in_view = h.id in self._agreeing
        if hyps.confirmed(h) and (in_view or len(h.support) >= self.cfg.stop_views):
            self._event = f"verified {h.id}"
            return True
        h.tried.add(pose)
        if len(h.tried) < self.cfg.destination_tries and hyps.eligible(h):
            self._docker = self.new_docker(frozenset(h.tried))
            self._docker.on_detection(h.xyz_m, pose)
            self._event = f"looking again at {h.id}"
            return False
        hyps.hold(h)
        if in_view:
            self._event = f"needs another view {h.id}"
        else:
            near = np.flatnonzero(np.hypot(*(self._centres_xy - h.xyz_m[None, :2]).T) <= self.cfg.agree_radius_m)
            others = set().union(*(g.support for g in hyps.items if g is not h and hyps.live(g)))
            self.planner.retract(h.support - others, near, self.cfg.lower_factor)
            self._event = f"not in view {h.id}"
        self._committed, self._docker = None, self.new_docker()
        return False

    def _last_guess(self, pose: int) -> bool:
        """With the moves left no more than the docking path to the likeliest hypothesis plus
        `VerificationConfig.last_guess_margin_moves`, dock there and stop whatever is in view (a
        guess beats running out of moves); weighed in the last `LAST_GUESS_WINDOW` moves."""
        margin = self.cfg.last_guess_margin_moves
        left = self.ctx.spec.max_steps - self._step
        h = self.hypotheses.likeliest()
        if margin is None or h is None or left > LAST_GUESS_WINDOW:
            return False
        docker = self.new_docker()
        plan = docker.on_detection(h.xyz_m, pose)
        if plan is None or len(plan.steps) + margin < left:
            return False
        self._committed, self._docker, self._final = h, docker, True
        self._event = f"last guess {h.id}"
        return True

    def after_move(self, action: int, next_pose: int, next_observation: Callable[[], int]) -> None:
        self.planner.update(action, next_pose, next_observation())

    def evidence(self) -> dict:
        h = self._committed
        return {"event": self._event, "committed": None if h is None else self.hypotheses.summary(h), "n_hypotheses": len(self.hypotheses.items)}


def make_policy(ctx: EpisodeContext) -> Policy:
    """The policy of the spec's method (with the false-positive handling unless ``verification.enabled`` is false)."""
    method = ctx.spec.method
    if method == "pomp-online":
        from pipelines.episode.online import OnlineSearchThenDock
        return OnlineSearchThenDock(ctx)
    if method == "random":
        return RandomWalk(ctx)
    cls = VerifiedSearchThenDock if ctx.planner.verification.enabled else SearchThenDock
    return cls(ctx, replan=method == "pomp")
