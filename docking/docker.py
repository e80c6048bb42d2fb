"""Docking as a small state machine: localised target → destination → path → one move per step.

Behaviour (issue 5):

- ``replan=True`` (``pomp``): every detection on the way re-localises (the caller passes the new
  point); when the new point moved by `DestinationConfig.replan_min_shift_m` or more, the
  destination is re-picked and the path re-planned from the current pose. A *fused* point (the depth
  readings of one object so far, gated: `docking.localiser.TargetLocaliser`'s ``fuse_depth``, the
  false-positive handling's hypotheses) re-picks the destination at every reading instead, and
  keeps the plan's unless that no longer qualifies as well or the pick is
  `DestinationConfig.replan_closer_m` closer (`Docker.on_detection`).
- ``replan=False`` (``partial-pomp``): the first detection fixes the destination and the plan;
  later detections are ignored.
- A step without a detection (or whose localisation failed, ``xyz=None``) keeps the current plan.
- If the agent is not where the plan expects (it should not happen on AVD's deterministic graph),
  the path to the same destination is re-planned from where it is.

Destinations are restricted to poses reachable from the current pose, so a plan always exists, and
leave out the `excluded` poses (destinations already tried) while any other is reachable.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from docking.destination import RULES, DestinationChoice, DestinationConfig, choose_destination_detailed
from docking.path import MoveGraph
from docking.view_check import SEEN, UNKNOWN
from mapping.grid import GridSpec
from mapping.posegraph import POMP_ACTIONS, PoseGraph
from mapping.visibility import VisibilityCache


@dataclass(frozen=True)
class Plan:
    """One docking plan.

    Attributes:
        target_xyz: world (3,) localised target point, metres.
        destination: destination pose index.
        start: pose the path starts from.
        steps: ``[(action_index, pose_reached), ...]``; action indices index `Docker.actions`.
        choice: how the destination was chosen.
    """

    target_xyz: np.ndarray
    destination: int
    start: int
    steps: tuple[tuple[int, int], ...]
    choice: DestinationChoice

    @property
    def poses(self) -> tuple[int, ...]:
        """Poses along the plan, start included."""
        return (self.start,) + tuple(p for _, p in self.steps)


class Docker:
    """Docking controller for one episode.

    Usage per step: after the detector ran on the current frame, call
    ``on_detection(xyz, pose)`` if the target was detected and localised, then
    ``next_action(pose)``: an action index to execute, or None when the agent is at the
    destination (the episode ends).
    """

    def __init__(
        self,
        pose_graph: PoseGraph,
        visibility: VisibilityCache,
        grid_spec: GridSpec,
        replan: bool,
        actions: tuple[str, ...] = POMP_ACTIONS,
        config: DestinationConfig = DestinationConfig(),
        move_graph: MoveGraph | None = None,
        view_check: "Callable[[np.ndarray, np.ndarray], np.ndarray] | None" = None,
        excluded: frozenset[int] = frozenset(),
    ) -> None:
        self.pose_graph = pose_graph
        self.visibility = visibility
        self.grid_spec = grid_spec
        self.replan = bool(replan)
        self.config = config
        self.moves = move_graph if move_graph is not None else MoveGraph(pose_graph, actions)
        self.actions = self.moves.actions
        self.plan: Plan | None = None
        #: Every plan made, in order (the first is partial-pomp's only one).
        self.history: list[Plan] = []
        self._cursor = 0
        #: Optional (xyz, candidate poses) → what each candidate's frame says about xyz: int8
        #: `docking.view_check` states (SEEN, HIDDEN, UNKNOWN: a depth hole), or a bool mask (seen).
        self.view_check = view_check
        #: Poses never picked as destination (those already tried), while any other is reachable.
        self.excluded = np.fromiter(excluded, dtype=np.int64)

    @property
    def destination(self) -> int | None:
        """Destination pose of the plan in force, None before any plan."""
        return None if self.plan is None else self.plan.destination

    @property
    def destination_image(self) -> str | None:
        """Image name of the destination pose, None before any plan."""
        return None if self.plan is None else self.pose_graph.image_names[self.plan.destination]

    @property
    def target_xy_m(self) -> np.ndarray | None:
        """World (2,) x-y of the localised target of the plan in force, metres; None before any plan."""
        return None if self.plan is None else self.plan.target_xyz[:2].copy()

    @property
    def destination_xy_m(self) -> np.ndarray | None:
        """World (2,) x-y of the destination camera centre, metres; None before any plan."""
        return None if self.plan is None else self.pose_graph.position_xy_m[self.plan.destination].copy()

    def path_xy_m(self, pose: int) -> np.ndarray:
        """World float64 (M, 2) x-y of the poses still ahead on the plan from `pose` (included), metres.

        The plan's remainder if `pose` lies on it, else the straight segment to the destination;
        empty (0, 2) before any plan.
        """
        if self.plan is None:
            return np.zeros((0, 2))
        poses = self.plan.poses
        ahead = list(poses[poses.index(pose):]) if pose in poses else [int(pose), self.plan.destination]
        return self.pose_graph.position_xy_m[ahead].copy()

    @property
    def accepts_detections(self) -> bool:
        """Whether a new detection can change the plan, so is worth localising: before the first
        plan, and with replanning always (the replanning rule lives here, nowhere else)."""
        return self.plan is None or self.replan

    @property
    def active(self) -> bool:
        """True once a plan exists (the episode is docking, no longer exploring)."""
        return self.plan is not None

    def on_detection(self, xyz: np.ndarray | None, pose: int, refined: bool = False, fused: bool = False) -> Plan | None:
        """Handle a detection at `pose` localised at world `xyz` (None: localisation failed).

        `refined`: the point is a better kind of estimate than the plan's (a first depth reading
        after bearing-only guesses), so it re-plans (with replanning) however little it moved:
        `DestinationConfig.replan_min_shift_m` is there against the jitter of like estimates, and
        kept a destination picked from a box-height guess 0.2 m off.
        `fused`: the point fuses the readings so far (`docking.localiser.TargetLocaliser`'s
        ``fuse_depth``), so it has little single-view jitter to guard against, and a shift
        threshold would keep plans it invalidates: near the target a tenth of a metre is already
        a heading step (the best view turns from 8 to 22 degrees off the object at 0.5 m); far
        from it, a few centimetres of height move the closest pose with the object in the
        vertical field of view by a position (Kinect-like easy scene: a floor object's first
        reading 10 cm low docked 2.0 m away, outside the success ring at 1.7-1.8 m). So the
        destination is re-picked for the point, and kept unless it no longer qualifies as well
        as the new pick (`docking.destination.RULES`; its vertical test a little wider) or the
        new pick is `DestinationConfig.replan_closer_m` closer (`_keeps_destination`).
        Returns the plan in force afterwards (None if there is still none).
        """
        if xyz is None or not self.accepts_detections:
            return self.plan
        xyz = np.asarray(xyz, dtype=np.float64)
        if self.plan is not None and not refined:
            if fused:
                if self._keeps_destination(xyz, int(pose)):
                    return self.plan
            elif np.linalg.norm(xyz - self.plan.target_xyz) < self.config.replan_min_shift_m:
                return self.plan
        return self._make_plan(xyz, int(pose))

    def next_action(self, pose: int) -> int | None:
        """Action index to take at `pose`, or None when `pose` is the destination."""
        if self.plan is None:
            raise RuntimeError("next_action called before any detection gave a plan")
        pose = int(pose)
        if pose == self.plan.destination:
            return None
        poses = self.plan.poses
        if self._cursor >= len(poses) or poses[self._cursor] != pose:
            where = [i for i, p in enumerate(poses) if p == pose]
            if where:
                self._cursor = where[0]
            else:  # off the plan: same destination, new path
                steps = self.moves.path(pose, self.plan.destination)
                if steps is None:
                    self._make_plan(self.plan.target_xyz, pose)
                    if pose == self.plan.destination:
                        return None
                else:
                    self.plan = Plan(self.plan.target_xyz, self.plan.destination, pose, tuple(steps), self.plan.choice)
                    self.history.append(self.plan)
                self._cursor = 0
        action, _ = self.plan.steps[self._cursor]
        self._cursor += 1
        return action

    def _make_plan(self, xyz: np.ndarray, pose: int) -> Plan:
        choice = self._choose(xyz, pose)
        steps = self.moves.path(pose, choice.pose)
        assert steps is not None  # the destination was chosen among reachable poses
        self.plan = Plan(xyz, choice.pose, pose, tuple(steps), choice)
        self.history.append(self.plan)
        self._cursor = 0
        return self.plan

    def _keeps_destination(self, xyz: np.ndarray, pose: int) -> bool:
        """Whether the plan's destination stands for the fused point `xyz` (see `on_detection`):
        it is the pick, or it qualifies by as good a rule, with the vertical field-of-view test
        `DestinationConfig.keep_vertical_slack_rad` wider, and is less than
        `DestinationConfig.replan_closer_m` farther. Without the margin, readings a few
        centimetres apart swapped destinations 0.05-0.1 m apart for 90 moves (a low shelf at
        0.7 m, Kinect-like hard scene); without the slack, a floor object's point 2 cm nearer
        dropped a success-set view whose image shows it on its bottom rows for one farther out
        (ideal easy scene)."""
        pick = self._choose(xyz, pose)
        if pick.pose == self.plan.destination:
            return True
        if not self._admissible(pose)[self.plan.destination]:
            return False
        wider = replace(self.config, vertical_margin_rad=self.config.vertical_margin_rad - self.config.keep_vertical_slack_rad)
        held = self._choose(xyz, pose, among=self.plan.destination, config=wider)
        as_good = RULES.index(held.rule) <= RULES.index(pick.rule)
        return as_good and held.distance_m - pick.distance_m < self.config.replan_closer_m

    def _admissible(self, pose: int) -> np.ndarray:
        """bool (N,): the poses a destination may be, from `pose`: reachable, and not `excluded`
        unless every reachable pose is."""
        out = self.moves.reachable_from(pose)
        if self.excluded.size == 0:
            return out
        keep = out.copy()
        keep[self.excluded] = False
        return keep if keep.any() else out

    def _choose(
        self, xyz: np.ndarray, pose: int, among: int | None = None, config: DestinationConfig | None = None
    ) -> DestinationChoice:
        """The destination for world `xyz` among the poses reachable from `pose` (only pose `among`
        when given, and reachable: how well it qualifies), by this docker's rule (`config`'s when
        given)."""
        reachable = self._admissible(pose)
        if among is not None:
            reachable = reachable & (np.arange(self.pose_graph.n_poses) == among)
        confirmed = unknown = None
        if self.view_check is not None:
            # Only poses near the point are worth a look at their frames.
            dist = np.hypot(*(self.pose_graph.position_xy_m - xyz[None, :2]).T)
            near = np.flatnonzero(reachable & (dist <= self.config.view_check_radius_m))
            states = np.asarray(self.view_check(xyz, near))
            confirmed = np.zeros(self.pose_graph.n_poses, dtype=bool)
            unknown = np.zeros(self.pose_graph.n_poses, dtype=bool)
            if states.dtype == bool:  # a yes/no check has no "unknown"
                confirmed[near[states]] = True
            else:
                confirmed[near[states == SEEN]] = True
                unknown[near[states == UNKNOWN]] = True
        return choose_destination_detailed(
            xyz, self.pose_graph, self.visibility, self.grid_spec, config or self.config,
            admissible=reachable, confirmed=confirmed, unknown=unknown,
        )
