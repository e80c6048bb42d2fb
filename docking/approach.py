"""Docking without a prior map: approaching a detected target on the map known so far, and
when a view of it is reached (the ``pomp-online`` method, `pipelines.methods.pomp_online`).

A target detected from afar usually has no good destination among the known poses yet, so docking
first *explores toward it* (`TargetApproach.explore_action`): until the destination is within
`ACCEPT_SLACK_M` (`BEARING_ACCEPT_SLACK_M` for an estimate without depth) of the nearest distance
the target stays in view from, the agent walks to the frontier pose (known, not yet stood on) that
is cheapest by moves plus geodesic distance, on its own map, to the target's viewing region
(`docking.frontier`: free-space assumption, furniture and walls impassable; learning moves found
blocked as obstacles is available, off by default); then it still approaches known poses nearer
the target than the destination before it docks. Docking has arrived (`TargetApproach.arrived`)
at a destination that shows the target from a depth estimate, and a new plan from there is taken
only when it is worth its moves (`TargetApproach.worth_redocking`).

Frames and units: world frame (z up), metres; poses index the bundle's pose graph.
"""

from __future__ import annotations

import numpy as np

from docking.destination import DestinationConfig, camera_heights_m, view_geometry
from docking.docker import Docker, Plan
from docking.frontier import blocked_move_cells, frontier_cost, geodesic_from_target
from mapping.grid import Label
from mapping.online_map import OnlineMap
from mapping.posegraph import ACTION_NAMES, BLOCKED, PoseGraph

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


class TargetApproach:
    """The approach and arrival rules of docking on a growing map, for one episode.

    Attributes:
        map: the agent's map (`mapping.online_map.OnlineMap`), read, never changed here.
        graph: the bundle's pose graph (positions and headings of every pose; only known poses
            are ever chosen).
        config: docking's destination settings (vertical field of view, camera height, minimum
            distance).
        learn_blocked_moves: mark the cell ahead of a move found blocked as impassable in the
            geodesic field (`docking.frontier`); off by default.
        goal: the known pose being approached, None when none is.
        explore_moves: moves spent approaching so far (at most `EXPLORE_BUDGET_MOVES`).
    """

    def __init__(self, known_map: OnlineMap, graph: PoseGraph, config: DestinationConfig, learn_blocked_moves: bool = False) -> None:
        self.map = known_map
        self.graph = graph
        self.config = config
        self.learn_blocked_moves = learn_blocked_moves
        self.goal: int | None = None
        self.explore_moves = 0
        self._geo_key: tuple | None = None
        self._geo = np.zeros(0)

    def explore_action(self, docker: Docker, pose: int, from_depth: bool) -> int | None:
        """Approach the target before docking with `docker`'s plan, on the map known so far (the
        module's rule); `from_depth`: the plan's estimate comes from a depth reading.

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
        g = self.graph
        plan = docker.plan
        if plan is None or self.explore_moves >= EXPLORE_BUDGET_MOVES:
            return None
        dist = np.hypot(*(g.position_xy_m - plan.target_xyz[None, :2]).T)
        half = 0.5 * self.config.vertical_fov_rad
        # nearer than this the target leaves the vertical field of view: no use approaching closer
        in_view = np.abs(camera_heights_m(g, self.config) - plan.target_xyz[2]) / np.tan(half) if half > 0 else np.zeros_like(dist)
        floor = np.maximum(np.maximum(in_view, self.config.min_distance_m), NEAREST_VIEW_M)
        dest = plan.destination
        hops = docker.moves.distances_from(pose)
        front = np.flatnonzero(self.map.known & ~self.map.visited & (hops > 0))  # UNREACHABLE is -1
        # a known pose, or the one a step ahead of it, that may see the target nearer than the destination
        near = self._step_ahead_distance(front, plan.target_xyz[:2], dist)
        # worth its moves: each one must buy NEAR_GAIN_PER_MOVE_M of distance beyond APPROACH_GAIN_M
        nearer = (near < dist[dest] - APPROACH_GAIN_M - NEAR_GAIN_PER_MOVE_M * hops[front]) & (near >= floor[front])
        slack = ACCEPT_SLACK_M if from_depth else BEARING_ACCEPT_SLACK_M
        if dist[dest] > floor[dest] + slack:  # far: explore toward the viewing region
            geo = self._geodesic(plan.target_xyz, float(floor[dest]) + slack)
            to_go = frontier_cost(geo, self.map.truth.spec, g.position_xy_m[front], g.heading_rad[front], self.step_m())
            # from inside the region (the agent's own cell, or the frontier pose's), only a nearer view is worth the moves
            spec = self.map.truth.spec
            inside = geo[spec.flat_index(spec.world_to_cell(g.position_xy_m[pose]))] == 0
            score = np.where(((to_go > 0) & ~inside) | nearer, to_go + EXPLORE_MOVE_COST_M * hops[front], np.inf)
        else:  # near enough to stop, but a nearer view may be a few moves away
            score = np.where(nearer, near + EXPLORE_MOVE_COST_M * hops[front], np.inf)
        if not np.isfinite(score).any():
            return None  # nothing to approach on the map known so far
        f = int(front[np.argmin(score)])
        steps = docker.moves.path(pose, f)
        self.goal = f if steps else None
        self.explore_moves += int(bool(steps))
        return int(steps[0][0]) if steps else None

    def arrived(self, plan: Plan | None, pose: int, sees_target: bool, estimate: np.ndarray | None, from_depth: bool) -> bool:
        """Whether docking with `plan` has reached a view of the target at `pose`: it is the plan's
        destination, its frame shows the target (`sees_target`), the world (3,) `estimate` comes
        from depth (`from_depth`), and `pose` still
        faces it with it in the vertical field of view (`docking.destination.view_geometry`).
        An estimate from bearings alone does not count: a box-height guess is tens of per cent
        off, each new view refines it, and stopping at the first destination that showed the
        target lost episodes on the real scenes (EAT, Home_003_2: SR 0.61 to 0.57)."""
        if plan is None or pose != plan.destination or not sees_target or estimate is None or not from_depth:
            return False
        _, _, facing, in_view = view_geometry(estimate, self.graph, self.config)
        return bool(facing[pose] and in_view[pose])

    def worth_redocking(self, plan: Plan, pose: int, estimate: np.ndarray) -> bool:
        """Whether a new docking `plan` made at `pose`, a destination that shows the target
        (`arrived`), is worth its moves toward the world (3,) `estimate`: its destination is another
        view of the same spot (turning to face the target better), or nearer the estimate than
        `pose` by `APPROACH_GAIN_M` plus `NEAR_GAIN_PER_MOVE_M` per move of its path
        (`explore_action`'s price of a nearer view); else the plan in force should stay. The
        destination rule ranks views by distance alone, and on a map that keeps growing it sent the
        agent from a view of the target to a pose 20 moves away that looked 0.05 m nearer (medium
        preset), while a nearer view one move on is still taken."""
        g = self.graph
        dist = np.hypot(*(g.position_xy_m[[pose, plan.destination]] - estimate[None, :2]).T)
        turn = g.position_id[pose] == g.position_id[plan.destination]  # a better-facing view of this spot
        return bool(turn or dist[1] < dist[0] - APPROACH_GAIN_M - NEAR_GAIN_PER_MOVE_M * len(plan.steps))

    def _step_ahead_distance(self, front: np.ndarray, target_xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """float64 (F,) for frontier poses: the nearer to the target (metres) of the pose and the
        point one forward move ahead of it, the latter only where the agent's map says a robot
        may stand there (EMPTY or UNKNOWN): standing on the pose reveals whether that move exists."""
        g = self.graph
        spec = self.map.truth.spec
        h = g.heading_rad[front]
        ahead = g.position_xy_m[front] + self.step_m() * np.stack([np.cos(h), np.sin(h)], axis=-1)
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
        g = self.graph
        src = np.flatnonzero(self.map.visited)
        parts = []
        for name, turn in (("forward", 0.0), ("backward", np.pi)):
            dst = g.next_pose[src, ACTION_NAMES.index(name)]
            stuck = src[(dst == BLOCKED) | (dst == src)]
            parts.append(blocked_move_cells(self.map.truth.spec, g.position_xy_m[stuck], g.heading_rad[stuck] + turn, self.step_m()))
        return np.concatenate(parts)

    def step_m(self) -> float:
        """The robot's forward-move length, metres: the median of the forward moves it has made or
        knows (out of the poses stood on), `DEFAULT_STEP_M` before it knows one."""
        g = self.graph
        fwd = ACTION_NAMES.index("forward")
        src = np.flatnonzero(self.map.visited)
        dst = g.next_pose[src, fwd]
        ok = (dst != BLOCKED) & (dst != src)
        if not ok.any():
            return DEFAULT_STEP_M
        return float(np.median(np.hypot(*(g.position_xy_m[dst[ok]] - g.position_xy_m[src[ok]]).T)))
