"""`EvidenceSearchThenDock`: ``pomp`` and ``partial-pomp`` with the false-positive handling
(``evidence.enabled``, the default).

The paper's policy (`pipelines.methods.search_then_dock.SearchThenDock`: POMCP search, then docking)
takes a detection as evidence for a target hypothesis (`pipelines.evidence.hypotheses`), weighs
every position's view of each hypothesis under the detector's model (`pipelines.evidence.model`),
and commits, stops, gives up or guesses by value (`pipelines.evidence.value`). The planner's belief
is conditioned on every frame through the same detector model, docking included, so the search
resumes where it should. The planner plans for the case that the target stands outside every
hypothesis (what resuming the search is worth, `pipelines.evidence.value`): a frame's detections
are the hypotheses' evidence, so the planner is told a detection only where one could not be
localised, and is conditioned on each frame once.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from docking.destination import target_column
from docking.estimates import bearing_ray_world, box_corners
from docking.localiser import TargetLocaliser
from docking.view_check import project_point
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection, detector_model
from pipelines.episode.policy import STOP, Decision
from pipelines.evidence.hypotheses import Hypotheses, Hypothesis, Probe
from pipelines.evidence.model import EvidenceModel
from pipelines.evidence.value import Outlook, after_silent_destination, dock_value, move_cost
from pipelines.methods.search_then_dock import SearchThenDock

#: The localiser's estimates that rest on the bearing alone (no depth reading).
BEARING_ONLY = ("triangulation", "box-height")


class EvidenceSearchThenDock(SearchThenDock):
    """`SearchThenDock` that survives false positives (the module docstring)."""

    def __init__(self, ctx: EpisodeContext, replan: bool) -> None:
        super().__init__(ctx, replan)
        self.cfg = ctx.evidence
        self.model = EvidenceModel.of(detector_model(ctx.detector, ctx.target_ids), self.cfg, ctx.scene, ctx.target_ids)
        b = ctx.bundle
        spec, vis = b.grid.spec, b.visibility
        positions = b.pose_graph.position_id
        self.hypotheses = Hypotheses(self.cfg, self.model, spec.cell_to_world(spec.unflatten(vis.candidate_cells)), positions,
                                     int(positions.max()) + 1 if positions.size else 1)  # fmt: skip
        rewards = ctx.planner.rewards
        self.move_cost = move_cost(rewards.found_reward, rewards.step_reward)
        self._localisers: dict[int, TargetLocaliser] = {}
        self._depth_read: set[int] = set()  # hypotheses whose estimate was read from depth
        self._shows: dict[int, float] = {}  # s_h per hypothesis (`pipelines.evidence.value`)
        self._history: list[tuple[int, str, np.ndarray]] = []  # (pose, image, T) of every frame so far
        self._committed: Hypothesis | None = None
        self._agreeing: set[int] = set()  # hypotheses this frame backs
        self._moved: set[int] = set()  # of them, those whose estimate this frame moved
        self._refined: set[int] = set()  # of them, those first read from depth in this frame
        self._event: str | None = None
        self._step = 0
        self._max_range_m = float(b.visibility_range_m[1])
        # the detector's report of a frame's other objects, where it has one
        self._detect_others = getattr(ctx.detector, "detect_others", None)
        self._others: dict[str, list[tuple[Probe | None, object]]] = {}  # `_other_objects`, per frame
        self._move: int | None = None  # the move that led to the frame perceive is given next
        self._visited: set[int] = set()
        det = ctx.planner.detector
        self._deterministic = det.miss_probability == 0 and det.false_positive_probability == 0

    # -- what a frame says --------------------------------------------------------------------------
    def perceive(self, step: int, pose: int, image: str, detections: list[Detection]) -> np.ndarray | None:
        self._event, self._step = None, step
        T = self.ctx.camera_pose(image)
        backed, opened = self._assign(step, pose, image, T, detections)
        unexplained = int(len(self._probes) < len(detections))  # a detection no hypothesis holds
        if self._move is None:
            self.planner.observe(unexplained)
        else:
            # a frame seen before adds nothing; under the deterministic model conditioning on it
            # again is a no-op, and is kept so that the search is the paper's move for move
            again = pose in self._visited and not self._deterministic
            self.planner.update(self._move, pose, unexplained, condition=not again)
        self._visited.add(pose)
        self._agreeing = {h.id for h in backed}
        for h in opened:  # what the frames before this one said of the new place
            for past_pose, past_image, past_T in self._history:
                self._judge(h, past_pose, past_image, past_T)
        for h in self.hypotheses.items:
            if h.id not in self._agreeing:
                self._judge(h, pose, image, T)
        self.hypotheses.viewed(pose, self.ctx.bundle.visibility.seen_from(pose), backed)
        self._history.append((pose, image, T))
        return self._commit(pose)

    def _assign(self, step: int, pose: int, image: str, T: np.ndarray, detections: list[Detection]) -> tuple[list[Hypothesis], list[Hypothesis]]:
        """Back with each localised detection the hypothesis it agrees with, or open one: the
        hypotheses backed, and of them those opened."""
        probes, boxes = [], []
        for det in detections:
            probe = self._probe(image, T, det.box)
            if probe is not None:
                probes.append(probe)
                boxes.append(det.box)
        self._probes = probes
        backed, opened = self.hypotheses.assign(probes, self._max_range_m)
        self._moved, self._refined = set(), set()
        for h, box in zip(backed, boxes):
            self.hypotheses.record(h, pose, "agree")
            if pose in h.support:
                continue  # a frame seen again adds nothing (AVD's frames are fixed): no re-localisation
            found = self._localisers.setdefault(h.id, self.new_localiser(fuse_depth=True)).localise(image, T, box)
            if found is not None and (found.from_depth or h.id not in self._depth_read):
                h.xyz_m = found.xyz_m
                self._moved.add(h.id)
                self._shows[h.id] = 1.0 - self.model.view_miss  # a new estimate: its destinations are a new bet
                if found.from_depth and h.id not in self._depth_read:  # read from depth once: a bearing guess no longer moves it
                    self._depth_read.add(h.id)
                    self._refined.add(h.id)
                    h.bearing_only = False
                    h.checkable = self._detect_others is not None
            h.support.add(pose)
            h.last_step = step
        for h in opened:
            self._shows.setdefault(h.id, 1.0 - self.model.view_miss)
        return backed, opened

    def _probe(self, image: str, T: np.ndarray, box) -> Probe | None:
        """A box localised from this view alone, as a `Probe`; None where it does not localise."""
        one = self.new_localiser().localise(image, T, box)
        if one is None:
            return None
        return Probe(one.xyz_m, T[:3, 3].copy(), bearing_ray_world(box, self.ctx.scene.intrinsics, T), one.estimate in BEARING_ONLY)

    def _judge(self, h: Hypothesis, pose: int, image: str, T: np.ndarray) -> None:
        """Record what a frame that does not back h says of it: nothing where it should not show
        h, else a contradiction (another object's box stands where h lies) or silence."""
        if pose in h.support or not self._should_see(h, pose, T):
            return
        if h.checkable:
            u = self._column(h, T)
            if any(self._covers(h, probe, box, u) for probe, box in self._other_objects(image, T)):
                self.hypotheses.record(h, pose, "contradict")
                return
        self.hypotheses.record(h, pose, "silent")

    def _other_objects(self, image: str, T: np.ndarray) -> list[tuple[Probe | None, object]]:
        """The frame's boxes of other instances (the detector's `detect_others`), each with its
        single-view `Probe` (None where it does not localise); once per frame (AVD's frames are fixed)."""
        if image not in self._others:
            self._others[image] = [(self._probe(image, T, d.box), d.box) for d in self._detect_others(image, self.ctx.target_ids)]
        return self._others[image]

    def _column(self, h: Hypothesis, T: np.ndarray) -> float | None:
        """The image column h projects to in a camera at `T`, pixels; None when h is behind it."""
        u, _, z = project_point(h.xyz_m, T, self.ctx.scene.intrinsics)
        return u if z > 0 else None

    def _covers(self, h: Hypothesis, probe: Probe | None, box, u: float | None) -> bool:
        """Whether another object's box stands where `h` lies: h's image column `u` lies inside the
        box's columns and the box's single-view depth point within the agree radius of h (x-y)."""
        if probe is None or probe.bearing_only or u is None:
            return False  # without depth, where the other object stands along its bearing is a guess
        x0, _, x1, _ = box_corners(box)
        # the point itself, not the ray: along a bearing every object in front of or behind h would qualify
        return x0 <= u <= x1 and float(np.hypot(*(probe.xyz_m[:2] - h.xyz_m[:2]))) <= self.hypotheses.radius_m(probe)

    def _should_see(self, h: Hypothesis, pose: int, T: np.ndarray) -> bool:
        """Whether the frame at `pose` should show `h`: it projects inside the middle of the image
        (`EvidenceConfig.view_margin`), in range, and the visibility cache sees its cell."""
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

    # -- decisions ----------------------------------------------------------------------------------
    def outlook(self) -> Outlook:
        """The search's prospects now (`pipelines.evidence.value.Outlook`)."""
        _, p_else, cells = self.hypotheses.belief()
        return Outlook(moves_left=self.ctx.spec.max_steps - self._step, p_elsewhere=p_else, effective_unexplored_cells=cells,
                       cells_per_move=float(np.count_nonzero(self.hypotheses.seen)) / max(self._step, 1),
                       move_cost=self.move_cost, miss=self.model.miss, view_miss=self.model.view_miss)  # fmt: skip

    def _best(self) -> tuple[Hypothesis | None, float]:
        """The hypothesis of highest P(h) s_h, and its P(h)."""
        if not self.hypotheses.items:
            return None, 0.0
        post, _ = self.hypotheses.posteriors()
        i = max(range(len(post)), key=lambda k: (post[k] * self._shows[k], -k))
        return self.hypotheses.items[i], float(post[i])

    def _commit(self, pose: int) -> np.ndarray | None:
        """Dock toward the best hypothesis while that is worth more than searching on (a new plan
        when it changes, a re-plan when a new view refined it); its estimate when (re-)planned."""
        h, p = self._best()
        if h is None:
            return self._give_up(None)
        search = self.outlook().search_value
        if p * self._shows[h.id] < search:
            return self._give_up(f"gave up {self._committed.id}" if self._committed is not None else None)
        if h is not self._committed:
            docker = self.new_docker(frozenset(h.tried))
            plan = docker.on_detection(h.xyz_m, pose)
            if plan is None or dock_value(p, self._shows[h.id], len(plan.steps), self.move_cost) < search:
                return self._give_up(None)
            self._committed, self._docker = h, docker
            self._event = f"docking to {h.id}"
            return h.xyz_m
        if h.id not in self._moved or not self._docker.accepts_detections:
            return None
        self._docker.on_detection(h.xyz_m, pose, refined=h.id in self._refined, fused=h.id in self._depth_read)
        return h.xyz_m

    def _give_up(self, event: str | None) -> None:
        if self._committed is not None:
            self._committed, self._docker = None, self.new_docker()
            self._event = event
        return None

    def decide(self, pose: int, at_end: bool) -> Decision:
        if self._docker.active:
            action = self._docker.next_action(pose)
            if action is not None:
                return STOP if at_end else Decision(action)
            if at_end or self._stops_here(pose):
                return STOP
            self._commit(pose)  # the destination did not show it: dock elsewhere, or search on
            if self._docker.active:
                action = self._docker.next_action(pose)
                if action is not None:
                    return Decision(action)
        return STOP if at_end else super().decide(pose, at_end)

    def _stops_here(self, pose: int) -> bool:
        """At the committed hypothesis' destination: stop when that is worth more than searching on;
        else the destination counts as tried and its silence lowers s_h."""
        h = self._committed
        assert h is not None
        post, _ = self.hypotheses.posteriors()
        p = float(post[h.id])
        if h.id in self._agreeing:
            shows = 1.0
        else:
            shows = self._shows[h.id] = after_silent_destination(self._shows[h.id], self.model.miss)
        if p * shows >= self.outlook().search_value:
            self._event = f"stopped at {h.id}"
            return True
        h.tried.add(pose)
        self._committed, self._docker = None, self.new_docker()
        self._event = f"not shown at {h.id}"
        return False

    def after_move(self, action: int, next_pose: int, next_observation: Callable[[], int]) -> None:
        self._move = action  # the planner is told at the next frame, once its detections are localised (`perceive`)

    def evidence(self) -> dict:
        h = self._committed
        summary = None
        if h is not None:
            post, _ = self.hypotheses.posteriors()
            summary = self.hypotheses.summary(h, float(post[h.id]))
        return {"event": self._event, "committed": summary, "n_hypotheses": len(self.hypotheses.items)}
