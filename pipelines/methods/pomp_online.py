"""``pomp-online``: POMCP search without a prior map (the POMP++ setting), then docking.

The agent starts knowing its own pose and nothing of the grid. After every move it integrates what
the new frame observed (`mapping.online_map.OnlineMap.observe`: the simulated sensor on a
pose-graph bundle) and learns the moves out of the pose it stands on. The belief over the growing
state space and the per-step planner are `planning.growing_belief` (the rule is documented there). Docking
is `pomp`'s, on the map known so far: the localiser caps bearings at the known walls, destinations
are known poses judged by their predicted views, paths run over known moves, and the plan is
remade whenever the map has grown since it was made. A frame seen again is not localised again
(AVD's frames are fixed; re-reading two views of one object made docking oscillate between their
box-height guesses). A destination whose own frame does not show the target was judged on a map
that did not yet know the better views: the next one is tried, up to `DESTINATION_TRIES` in all.
Once a destination chosen on a depth estimate shows the target, a new plan (a new estimate, a grown
map) is taken only if it is worth its moves (`docking.approach.TargetApproach.worth_redocking`).

The localiser reads a box's depth with `docking.estimates.localise_in_box_core`'s occluder rule
(`OCCLUDER_LAYER_M`): a nearer depth layer holding under half the box core's readings is taken for
an occluder's edge, not the object. With the full map, docking's view check reads every pose's depth
frame and sees that such a point is furniture; online the agent has only its own frames, and a floor
object half hidden under an armchair was localised on the seat, 0.7 m off, and docked at its view.

Docking's approach toward a target detected from afar, and its arrival rule, are
`docking.approach.TargetApproach`'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from docking.approach import TargetApproach
from docking.docker import Docker
from docking.localiser import TargetLocaliser
from docking.path import MoveGraph
from mapping.frame_zband import frame_slicer
from mapping.online_map import OnlineMap
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection
from pipelines.episode.policy import STOP, Decision
from pipelines.episode.registry import Method, register
from planning.growing_belief import GrowingBelief, plan_known, revive_mass


#: Depth-layer thickness of the localiser's occluder rule (`docking.estimates.localise_in_box_core`), metres: an
#: object's own readings in its box core lie within this of its nearest one (AVD's objects are 0.05-0.3 m across,
#: the core is the box's middle half), and the furniture it hides behind stands farther in front (the medium
#: preset's armchair seat: 0.6 m).
OCCLUDER_LAYER_M = 0.15
#: Docking destinations tried in one episode, at most: one whose own frame does not show the target
#: (judged on a map that did not yet know the better views) gives way to the next, count.
DESTINATION_TRIES = 3


class OnlineSearchThenDock:
    """``pomp-online`` (see the module); the `pipelines.episode.policy.Policy` interface."""

    #: Mark the cell ahead of a move found blocked as impassable in the geodesic field (`docking.frontier`).
    learn_blocked_moves = False

    #: Slice depth frames by the z-band where the scene has them (False: the simulated ray sensor everywhere).
    #: Off by default: measured (seed 0, gt detector, AVDB, 40 episodes; tiny 30) sliced vs ray sensor, SR
    #: tiny 0.90 vs 0.77, easy 0.95 vs 0.95, medium 0.75 vs 0.85, hard 0.80 vs 0.95 (hard: mostly docking
    #: failures after a detection), and the frame's slicing costs ~15-40 ms a step against ~6 ms.
    slice_frames = False

    def __init__(self, ctx: EpisodeContext) -> None:
        self.ctx = ctx
        b = ctx.bundle
        depth_of = ctx.depth_loader()
        # with depth frames, slice them by the z-band; without (AVD's metadata), the ray sensor
        frames = frame_slicer(b, depth_of) if depth_of is not None and self.slice_frames else None
        self.map = OnlineMap(b.grid, b.pose_graph, float(b.hfov_rad), tuple(b.visibility_range_m), frames=frames,
                             footprint_radius_m=b.footprint_radius_m)
        det = ctx.planner.detector
        self.growing = GrowingBelief(b.grid.spec.n_cells, det.miss_probability, det.false_positive_probability)
        self.localiser = TargetLocaliser(ctx.scene.intrinsics, self.map.grid, b.visibility_range_m[1], ctx.depth_loader(),
                                         occluder_layer_m=OCCLUDER_LAYER_M)  # fmt: skip
        self._docker: Docker | None = None
        self._docked_version = -1
        self._estimate: np.ndarray | None = None
        self._estimate_from_depth = False
        self.approach = TargetApproach(self.map, b.pose_graph, ctx.docking, self.learn_blocked_moves)
        self._localised: set[str] = set()  # frames whose detections were localised already
        self._sees_target = False  # the latest frame has a detection
        self._tried: set[int] = set()  # destinations reached whose frame did not show the target
        self._step = 0
        self._observe(ctx.start, None)

    # -- map and belief --------------------------------------------------------------------------
    def _observe(self, pose: int, observation: int | None) -> None:
        """Integrate the frame at `pose` into the map; condition the belief if `observation` is given."""
        t0 = time.perf_counter()
        _, seen = self.map.observe(pose)
        self._seen = seen
        if observation is not None:
            self.growing.update(self.map.hypothesis_mask(), seen, observation)
        self._map_seconds = time.perf_counter() - t0

    def known_labels(self) -> np.ndarray:
        """uint8 (rows, cols) the agent's map (for run.rrd; UNKNOWN where unobserved)."""
        return self.map.labels

    @property
    def n_known_cells(self) -> int:
        """Cells of the agent's map with a known label, count (recorded per step)."""
        return self.map.n_known_cells

    # -- docking on the known map ----------------------------------------------------------------
    def _new_docker(self) -> Docker:
        graph = self.map.known_graph()
        self._docked_version = self.map.version
        return Docker(graph, self.map.known_visibility(self.ctx.bundle.visibility.candidate_cells), self.ctx.bundle.grid.spec,
                      replan=True, config=self.ctx.docking, move_graph=MoveGraph(graph, self.ctx.actions),
                      excluded=frozenset(self._tried))  # fmt: skip

    def _redock(self, pose: int) -> None:
        """A docking plan from `pose` toward the current estimate, made afresh on the map known now."""
        self._docker = self._new_docker()
        self._docker.on_detection(self._estimate, pose)

    def _arrived(self, pose: int) -> bool:
        """Whether docking has reached a view of the target at `pose` (`TargetApproach.arrived`)."""
        plan = None if self._docker is None else self._docker.plan
        return self.approach.arrived(plan, pose, self._sees_target, self._estimate, self._estimate_from_depth)

    def _redock_if_worth(self, pose: int) -> None:
        """`_redock` from a destination that shows the target (`_arrived`), kept only when its plan
        is worth the moves (`TargetApproach.worth_redocking`); else the plan in force stays."""
        old = self._docker
        self._redock(pose)
        if not self.approach.worth_redocking(self._docker.plan, pose, self._estimate):
            self._docker = old

    def _dock_action(self, pose: int) -> int | None:
        """The next docking move: approaching the target (`TargetApproach.explore_action`), else
        the plan's; None at its destination."""
        action = self.approach.explore_action(self._docker, pose, self._estimate_from_depth)
        return self._docker.next_action(pose) if action is None else action

    @property
    def docker(self) -> Docker | None:
        return self._docker

    def perceive(self, step: int, pose: int, image: str, detections: list[Detection]) -> np.ndarray | None:
        self._step = step
        self._sees_target = bool(detections)
        if step == 0:
            self.growing.update(self.map.hypothesis_mask(), self._seen, int(bool(detections)))
        if not detections or image in self._localised:
            return None  # AVD's frames are fixed: one seen again adds nothing (re-localising it made docking oscillate)
        self._localised.add(image)
        best = max(detections, key=lambda d: d.score)
        found = self.localiser.localise(image, self.ctx.camera_pose(image), best.box)
        if found is None:
            return None
        self._estimate, self._estimate_from_depth = found.xyz_m, found.from_depth
        if self._arrived(pose):
            self._redock_if_worth(pose)
            return found.xyz_m
        if self._docker is None or self._docked_version != self.map.version:
            self._docker = self._new_docker()  # the map grew: plan on what is known now
        self._docker.on_detection(found.xyz_m, pose)
        return found.xyz_m

    def phase(self) -> str:
        return "dock" if self._docker is not None and self._docker.active else "search"

    def decide(self, pose: int, at_end: bool) -> Decision:
        if self._docker is not None and self._docker.active:
            goal = self.approach.goal
            if goal is not None:  # exploring toward the target: keep going to the frontier pose
                steps = None if pose == goal else self._docker.moves.path(pose, goal)
                if steps:
                    return STOP if at_end else Decision(int(steps[0][0]))
                self.approach.goal = None
            if self._docked_version != self.map.version and self._estimate is not None:
                self._redock_if_worth(pose) if self._arrived(pose) else self._redock(pose)
            action = self._dock_action(pose)
            if action is None and not at_end and not self._sees_target and len(self._tried) < DESTINATION_TRIES - 1:
                # arrived, but this frame does not show the target: the next destination on the map known now
                self._tried.add(pose)
                self._redock(pose)
                action = self._dock_action(pose)
            return STOP if action is None or at_end else Decision(action)
        if at_end:
            return STOP
        t0 = time.perf_counter()
        known = np.flatnonzero(self.map.known)
        views = dict(zip(known.tolist(), self.map.predicted_views(known)))
        visible = np.zeros(self.growing.probs.shape[0], dtype=bool)
        if views:
            visible[np.concatenate(list(views.values()))] = True
        self.growing.revive(visible, self.map.hypothesis_mask(), revive_mass(self.ctx.planner))
        seed = (int(self.ctx.spec.seed) * 1_000_003 + self._step) % (2**31 - 1)
        st = plan_known(self.map.known_graph(), self.map.known, self.map.visited, views, self.growing.probs, pose, self.ctx.planner, seed)
        # the step's planning time: the predicted views, the belief and this planning, and the map
        # and belief update of the frame that led here
        seconds = time.perf_counter() - t0 + self._map_seconds
        return Decision(st.action, st.value, st.simulations, seconds, self.growing.entropy())

    def after_move(self, action: int, next_pose: int, next_observation: Callable[[], int]) -> None:
        self._observe(next_pose, None if self.phase() == "dock" else next_observation())
        self._step += 1

    def belief(self) -> np.ndarray:
        """Probabilities over the bundle's candidate cells (mass on other cells dropped, for logging)."""
        return self.growing.probs[self.ctx.bundle.visibility.candidate_cells].copy()

    def belief_entropy(self) -> float:
        return self.growing.entropy()

    def evidence(self) -> None:
        return None


register(Method("pomp-online", "POMP, online map", (44, 160, 44), settings=("planner", "docking"), make_policy=OnlineSearchThenDock, order=3))
