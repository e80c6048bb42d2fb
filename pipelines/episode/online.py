"""``pomp-online``: POMCP search without a prior map (the POMP++ setting), then docking.

The agent starts knowing its own pose and nothing of the grid. After every move it integrates what
the new frame observed (`mapping.online_map.OnlineMap.observe`: the simulated sensor on a
pose-graph bundle) and learns the moves out of the pose it stands on. The belief over the growing
state space and the per-step planner are `planning.online` (the rule is documented there). Docking
is `pomp`'s, on the map known so far: the localiser caps bearings at the known walls, destinations
are known poses judged by their predicted views, paths run over known moves, and the plan is
remade whenever the map has grown since it was made. A frame seen again is not localised again
(AVD's frames are fixed; re-reading two views of one object made docking oscillate between their
box-height guesses). A destination whose own frame does not show the target was judged on a map
that did not yet know the better views: the next one is tried, up to `DESTINATION_TRIES` in all.
Once a destination chosen on a depth estimate shows the target, a new plan (a new estimate, a grown
map) is taken only if it is worth its moves (`OnlineSearchThenDock._redock_if_worth`).

The localiser reads a box's depth with `docking.localise.localise_in_box_core`'s occluder rule
(`OCCLUDER_LAYER_M`): a nearer depth layer holding under half the box core's readings is taken for
an occluder's edge, not the object. With the full map, docking's view check reads every pose's depth
frame and sees that such a point is furniture; online the agent has only its own frames, and a floor
object half hidden under an armchair was localised on the seat, 0.7 m off, and docked at its view.

A target detected from afar usually has no good destination among the known poses yet, so docking
first *explores toward it* (`OnlineSearchThenDock._approach`): until the destination is within
`ACCEPT_SLACK_M` (`BEARING_ACCEPT_SLACK_M` for an estimate without depth) of the nearest distance
the target stays in view from, the agent walks to the
frontier pose (known, not yet stood on) that is cheapest by moves plus geodesic distance, on its own
map, to the target's viewing region (`docking.frontier`: free-space assumption, furniture and
walls impassable; learning moves found blocked as obstacles is available, off by default); then it
still approaches known poses nearer the target than the destination before it docks.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from docking.destination import camera_heights_m, view_geometry
from docking.docker import Docker
from docking.frontier import blocked_move_cells, frontier_cost, geodesic_from_target
from docking.localiser import TargetLocaliser
from docking.path import MoveGraph
from mapping.frame_slice import frame_slicer
from mapping.grid import Label
from mapping.online_map import OnlineMap
from mapping.posegraph import ACTION_NAMES, BLOCKED
from mapping.visibility import VisibilityCache
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection
from pipelines.episode.policies import STOP, Decision, ExcludingMoves
from planning.online import GrowingBelief, plan_known, revive_mass


#: A known pose must be this much nearer the target than a near-enough docking destination to be worth approaching, metres.
APPROACH_GAIN_M = 0.1
#: Each move toward a nearer view must gain this much distance to the target (turning round costs six moves), metres.
NEAR_GAIN_PER_MOVE_M = 0.03
#: Views nearer the target than this are not sought, even where the vertical field of view would allow them (the
#: furniture the target stands on keeps the robot about this far; nearer, the approach only wanders), metres.
NEAREST_VIEW_M = 0.4
#: A docking destination at most this farther from the target than its vertical-view limit is good enough: stop exploring, metres.
ACCEPT_SLACK_M = 0.5
#: The same for an estimate from bearings alone (no depth reading: box-height guesses are tens of per cent off, so a
#: destination this near is as good as the estimate can tell), metres.
BEARING_ACCEPT_SLACK_M = 1.5
#: Each move toward a frontier pose counts as this much distance to the target, metres.
EXPLORE_MOVE_COST_M = 0.3
#: Moves spent exploring toward a detected target in one episode, at most.
EXPLORE_BUDGET_MOVES = 60
#: The forward-move length assumed before the robot has made or seen one, metres (AVD's lattice).
DEFAULT_STEP_M = 0.3
#: Depth-layer thickness of the localiser's occluder rule (`docking.localise.localise_in_box_core`), metres: an
#: object's own readings in its box core lie within this of its nearest one (AVD's objects are 0.05-0.3 m across,
#: the core is the box's middle half), and the furniture it hides behind stands farther in front (the medium
#: preset's armchair seat: 0.6 m).
OCCLUDER_LAYER_M = 0.15
#: Docking destinations tried in one episode, at most: one whose own frame does not show the target
#: (judged on a map that did not yet know the better views) gives way to the next, count.
DESTINATION_TRIES = 3


class OnlineSearchThenDock:
    """``pomp-online`` (see the module); the `pipelines.episode.policies.Policy` interface."""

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
                             footprint_radius_m=float(b.config.get("slice", {}).get("footprint_radius_m", 0.15)))  # fmt: skip
        det = ctx.planner.detector
        self.growing = GrowingBelief(b.grid.spec.n_cells, det.miss_probability, det.false_positive_probability)
        self.localiser = TargetLocaliser(ctx.scene.intrinsics, self.map.grid, b.visibility_range_m[1], ctx.depth_loader(),
                                         occluder_layer_m=OCCLUDER_LAYER_M)  # fmt: skip
        self._docker: Docker | None = None
        self._docked_version = -1
        self._estimate: np.ndarray | None = None
        self._estimate_from_depth = False
        self._explore_moves = 0
        self._geo_key: tuple | None = None
        self._geo = np.zeros(0)
        self._goal: int | None = None  # a known pose being approached after docking stopped short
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
    def _known_visibility(self) -> VisibilityCache:
        """Predicted views of the known poses over the bundle's candidate columns (other poses see nothing)."""
        cand = self.ctx.bundle.visibility.candidate_cells
        n = self.ctx.bundle.pose_graph.n_poses
        counts = np.zeros(n, dtype=np.int64)
        parts = []
        known = np.flatnonzero(self.map.known)
        for p, view in zip(known.tolist(), self.map.predicted_views(known)):
            j = np.searchsorted(cand, view)
            cols = j[(j < cand.size) & (cand[np.minimum(j, cand.size - 1)] == view)].astype(np.int32)
            parts.append(cols)
            counts[p] = cols.size
        indptr = np.concatenate(([0], np.cumsum(counts)))
        parts.append(np.zeros(0, dtype=np.int32))
        return VisibilityCache(cand, indptr, np.concatenate(parts))

    def _new_docker(self) -> Docker:
        graph = self.map.known_graph()
        self._docked_version = self.map.version
        moves = MoveGraph(graph, self.ctx.actions)
        if self._tried:
            moves = ExcludingMoves(moves, frozenset(self._tried))
        return Docker(graph, self._known_visibility(), self.ctx.bundle.grid.spec, replan=True, config=self.ctx.docking,
                      move_graph=moves)  # fmt: skip

    def _approach(self, pose: int) -> int | None:
        """Approach the target before docking, on the map known so far (the module's rule).

        The target's *floor* is the nearest distance it stays in the vertical field of view from,
        at least `NEAREST_VIEW_M`.
        The candidates are frontier poses (known, not yet stood on, reachable by known moves).
        While the docking destination is farther than floor + `ACCEPT_SLACK_M` from the target,
        the agent explores: the chosen candidate has the least ``EXPLORE_MOVE_COST_M * moves +
        cost-to-go``, the cost-to-go being `docking.frontier.frontier_cost` on the geodesic field
        to the target's viewing region (passable cells within floor + `ACCEPT_SLACK_M`); once the
        agent stands in the region, or for candidates in it, only candidates that may see the
        target nearer (below) count. Once the destination is
        that near, only candidates that may see the target nearer than the destination by
        `APPROACH_GAIN_M` plus `NEAR_GAIN_PER_MOVE_M` per move (yet not nearer than their floor) count — the pose itself, or the point
        its unknown forward move would reach (standing on it reveals the move) — ranked by
        ``distance + EXPLORE_MOVE_COST_M * moves``. Returns the first move of a known path to the
        chosen pose (kept as the goal until reached; docking re-plans as the map grows on the way),
        or None: follow the docking plan. At most `EXPLORE_BUDGET_MOVES` moves per episode go to
        approaching."""
        g = self.ctx.bundle.pose_graph
        plan = self._docker.plan
        if plan is None or self._explore_moves >= EXPLORE_BUDGET_MOVES:
            return None
        dist = np.hypot(*(g.position_xy_m - plan.target_xyz[None, :2]).T)
        half = 0.5 * self.ctx.docking.vertical_fov_rad
        # nearer than this the target leaves the vertical field of view: no use approaching closer
        in_view = np.abs(camera_heights_m(g, self.ctx.docking) - plan.target_xyz[2]) / np.tan(half) if half > 0 else np.zeros_like(dist)
        floor = np.maximum(np.maximum(in_view, self.ctx.docking.min_distance_m), NEAREST_VIEW_M)
        dest = plan.destination
        hops = self._docker.moves.distances_from(pose)
        front = np.flatnonzero(self.map.known & ~self.map.visited & (hops > 0))  # UNREACHABLE is -1
        # a known pose, or the one a step ahead of it, that may see the target nearer than the destination
        near = self._step_ahead_distance(front, plan.target_xyz[:2], dist)
        # worth its moves: each one must buy NEAR_GAIN_PER_MOVE_M of distance beyond APPROACH_GAIN_M
        nearer = (near < dist[dest] - APPROACH_GAIN_M - NEAR_GAIN_PER_MOVE_M * hops[front]) & (near >= floor[front])
        slack = ACCEPT_SLACK_M if self._estimate_from_depth else BEARING_ACCEPT_SLACK_M
        if dist[dest] > floor[dest] + slack:  # far: explore toward the viewing region
            geo = self._geodesic(plan.target_xyz, float(floor[dest]) + slack)
            to_go = frontier_cost(geo, self.map.truth.spec, g.position_xy_m[front], g.heading_rad[front], self._step_m())
            # from inside the region (the agent's own cell, or the frontier pose's), only a nearer view is worth the moves
            spec = self.map.truth.spec
            inside = geo[spec.flat_index(spec.world_to_cell(g.position_xy_m[pose]))] == 0
            score = np.where(((to_go > 0) & ~inside) | nearer, to_go + EXPLORE_MOVE_COST_M * hops[front], np.inf)
        else:  # near enough to stop, but a nearer view may be a few moves away
            score = np.where(nearer, near + EXPLORE_MOVE_COST_M * hops[front], np.inf)
        if not np.isfinite(score).any():
            return None  # nothing to approach on the map known so far
        f = int(front[np.argmin(score)])
        steps = self._docker.moves.path(pose, f)
        self._goal = f if steps else None
        self._explore_moves += int(bool(steps))
        return int(steps[0][0]) if steps else None

    def _redock(self, pose: int) -> None:
        """A docking plan from `pose` toward the current estimate, made afresh on the map known now."""
        self._docker = self._new_docker()
        self._docker.on_detection(self._estimate, pose)

    def _arrived(self, pose: int) -> bool:
        """Whether docking has reached a view of the target at `pose`: it is the plan's
        destination, its frame shows the target, the estimate comes from depth, and `pose` still
        faces it with it in the vertical field of view (`docking.destination.view_geometry`).
        An estimate from bearings alone does not count: a box-height guess is tens of per cent
        off, each new view refines it, and stopping at the first destination that showed the
        target lost episodes on the real scenes (EAT, Home_003_2: SR 0.61 to 0.57)."""
        plan = None if self._docker is None else self._docker.plan
        if plan is None or pose != plan.destination or not self._sees_target or self._estimate is None or not self._estimate_from_depth:
            return False
        _, _, facing, in_view = view_geometry(self._estimate, self.ctx.bundle.pose_graph, self.ctx.docking)
        return bool(facing[pose] and in_view[pose])

    def _redock_if_worth(self, pose: int) -> None:
        """`_redock` from a destination that shows the target (`_arrived`), kept only when its
        destination is worth the moves: another view of the same spot (turning to face the target
        better), or nearer the estimate than `pose` by `APPROACH_GAIN_M` plus `NEAR_GAIN_PER_MOVE_M`
        per move of its path (`_approach`'s price of a nearer view); else the plan in force stays.
        The destination rule ranks views by distance alone, and on a map that keeps growing it sent
        the agent from a view of the target to a pose 20 moves away that looked 0.05 m nearer
        (medium preset), while a nearer view one move on is still taken."""
        old = self._docker
        self._redock(pose)
        plan = self._docker.plan
        g = self.ctx.bundle.pose_graph
        dist = np.hypot(*(g.position_xy_m[[pose, plan.destination]] - self._estimate[None, :2]).T)
        turn = g.position_id[pose] == g.position_id[plan.destination]  # a better-facing view of this spot
        if not (turn or dist[1] < dist[0] - APPROACH_GAIN_M - NEAR_GAIN_PER_MOVE_M * len(plan.steps)):
            self._docker = old

    def _dock_action(self, pose: int) -> int | None:
        """The next docking move: approaching the target (`_approach`), else the plan's; None at its destination."""
        action = self._approach(pose)
        return self._docker.next_action(pose) if action is None else action

    def _step_ahead_distance(self, front: np.ndarray, target_xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """float64 (F,) for frontier poses: the nearer to the target (metres) of the pose and the
        point one forward move ahead of it, the latter only where the agent's map says a robot
        may stand there (EMPTY or UNKNOWN): standing on the pose reveals whether that move exists."""
        g = self.ctx.bundle.pose_graph
        spec = self.map.truth.spec
        h = g.heading_rad[front]
        ahead = g.position_xy_m[front] + self._step_m() * np.stack([np.cos(h), np.sin(h)], axis=-1)
        rc = spec.world_to_cell(ahead)
        inside = spec.contains(rc)
        lab = np.full(front.size, np.uint8(Label.OCCLUSION))
        lab[inside] = self.map.labels.ravel()[spec.flat_index(rc[inside])]
        free = (lab == Label.EMPTY) | (lab == Label.UNKNOWN)
        return np.where(free, np.minimum(dist[front], np.hypot(*(ahead - target_xy[None, :]).T)), dist[front])

    def _geodesic(self, target_xyz: np.ndarray, reach_m: float) -> np.ndarray:
        """`docking.frontier.geodesic_from_target` on the agent's map, cached per map version, target and reach."""
        key = (self.map.version, tuple(np.round(target_xyz, 6)), round(reach_m, 6))
        if self._geo_key != key:
            blocked = self._blocked_cells() if self.learn_blocked_moves else None
            self._geo = geodesic_from_target(self.map.labels, self.map.truth.spec, target_xyz, reach_m, blocked)
            self._geo_key = key
        return self._geo

    def _blocked_cells(self) -> np.ndarray:
        """Flat cells ahead of the forward and backward moves found blocked (`docking.frontier.blocked_move_cells`)."""
        g = self.ctx.bundle.pose_graph
        src = np.flatnonzero(self.map.visited)
        parts = []
        for name, turn in (("forward", 0.0), ("backward", np.pi)):
            dst = g.next_pose[src, ACTION_NAMES.index(name)]
            stuck = src[(dst == BLOCKED) | (dst == src)]
            parts.append(blocked_move_cells(self.map.truth.spec, g.position_xy_m[stuck], g.heading_rad[stuck] + turn, self._step_m()))
        return np.concatenate(parts)

    def _step_m(self) -> float:
        """The robot's forward-move length, metres: the median of the forward moves it has made or
        knows (out of the poses stood on), `DEFAULT_STEP_M` before it knows one."""
        g = self.ctx.bundle.pose_graph
        fwd = ACTION_NAMES.index("forward")
        src = np.flatnonzero(self.map.visited)
        dst = g.next_pose[src, fwd]
        ok = (dst != BLOCKED) & (dst != src)
        if not ok.any():
            return DEFAULT_STEP_M
        return float(np.median(np.hypot(*(g.position_xy_m[dst[ok]] - g.position_xy_m[src[ok]]).T)))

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
            if self._goal is not None:  # exploring toward the target: keep going to the frontier pose
                steps = None if pose == self._goal else self._docker.moves.path(pose, self._goal)
                if steps:
                    return STOP if at_end else Decision(int(steps[0][0]))
                self._goal = None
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
