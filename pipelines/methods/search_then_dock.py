"""POMCP search, then docking: the policy of ``pomp`` (with replanning) and ``partial-pomp``
(without), under the paper's rule (the first detection ends the search; ``evidence.enabled``
false). With ``evidence.enabled`` (the default) both methods use its subclass
`pipelines.evidence.policy.EvidenceSearchThenDock`, which survives false positives (the choice:
`pipelines.methods.pomp.search_then_dock`).

POMCP explores until a detection localises the target; docking (`docking.docker.Docker`) then
picks a destination pose and follows the shortest path there, re-localising and re-planning on
later detections when it replans.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from docking.docker import Docker
from docking.localiser import TargetLocaliser
from docking.view_check import depth_view_check
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection
from pipelines.episode.policy import STOP, Decision
from planning.planner import ActiveSearchPlanner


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
        return Docker(graph, visibility, grid_spec, replan=self.replan, config=self.ctx.docking, move_graph=self.ctx.moves,
                      view_check=view_check, excluded=excluded)  # fmt: skip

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

