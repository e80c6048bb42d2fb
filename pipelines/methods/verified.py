"""``pomp`` and ``partial-pomp`` with the false-positive handling (``verification.enabled``, the
default): `VerifiedSearchThenDock`, the `pipelines.methods.search_then_dock.SearchThenDock` that takes a
detection as evidence for a target hypothesis (`planning.hypotheses`) and stops only where one is
confirmed; the rule is `planning.config.VerificationConfig`'s.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from docking.destination import target_column
from docking.estimates import bearing_ray_world, box_corners
from docking.localiser import TargetLocaliser
from docking.view_check import project_point
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection
from pipelines.episode.policy import STOP, Decision
from pipelines.methods.search_then_dock import SearchThenDock
from planning.hypotheses import Hypotheses, Hypothesis, Probe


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
        self.hypotheses = Hypotheses(self.cfg, position_of=ctx.bundle.pose_graph.position_id)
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
        self._seen = np.zeros(vis.n_candidates, dtype=bool)  # candidate cells some frame so far has seen
        # the detector's report of a frame's other objects, when contradictions are looked for and it has one
        self._detect_others = getattr(ctx.detector, "detect_others", None) if self.cfg.other_objects_contradict else None

    def perceive(self, step: int, pose: int, image: str, detections: list[Detection]) -> np.ndarray | None:
        self._event, self._step = None, step
        if step == 0:
            self.planner.observe(int(bool(detections)))
        T = self.ctx.camera_pose(image)
        self._seen[self.ctx.bundle.visibility.seen_from(pose)] = True
        hyps = self.hypotheses
        was_live = {h.id for h in hyps.items if hyps.live(h)}
        self._agreeing = self._assign(step, pose, image, T, detections)
        others: list[tuple[Probe, object]] | None = None  # the frame's other objects, localised when first needed
        for h in hyps.items:
            if h.id not in self._agreeing and pose not in h.support and self._should_see(h, pose, T):
                h.unseen.add(pose)
                if h.checkable:
                    others = self._other_objects(image, T) if others is None else others
                    u = self._column(h, T)
                    if any(self._covers(h, probe, box, u) for probe, box in others):
                        h.contradicted.add(pose)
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
            found = self._localisers.setdefault(h.id, self.new_localiser(fuse_depth=self.cfg.fuse_depth)).localise(image, T, box)
            if found is not None and (found.from_depth or h.id not in self._depth_read):
                h.xyz_m = found.xyz_m
                if found.from_depth and h.id not in self._depth_read:
                    self._depth_read.add(h.id)
                    self._refined.add(h.id)
                    h.checkable = self._detect_others is not None
            h.support.add(pose)
            h.unseen.discard(pose)
            h.last_step = step
            self._fresh.add(h.id)
        return backed

    def _other_objects(self, image: str, T: np.ndarray) -> list[tuple[Probe, object]]:
        """The frame's boxes of other instances (the detector's `detect_others`), each localised on
        its own as a `Probe`, with its box (asked only for checkable hypotheses, which need it)."""
        intrinsics = self.ctx.scene.intrinsics
        out = []
        for det in self._detect_others(image, self.ctx.target_ids):
            one = self.new_localiser().localise(image, T, det.box)
            if one is not None:
                out.append((Probe(one.xyz_m, T[:3, 3].copy(), bearing_ray_world(det.box, intrinsics, T), one.estimate in BEARING_ONLY), det.box))
        return out

    def _column(self, h: Hypothesis, T: np.ndarray) -> float | None:
        """The image column h projects to in a camera at `T`, pixels; None when h is behind it."""
        u, _, z = project_point(h.xyz_m, T, self.ctx.scene.intrinsics)
        return u if z > 0 else None

    @staticmethod
    def _spans(box, u: float | None) -> bool:
        """Whether `box`'s columns hold image column `u` (None: never)."""
        x0, _, x1, _ = box_corners(box)
        return u is not None and x0 <= u <= x1

    def _covers(self, h: Hypothesis, probe: Probe, box, u: float | None) -> bool:
        """Whether another object's box stands where `h` lies: h's image column `u` (`_column`) lies
        inside the box's columns and the box's single-view point lies within the probe's agree
        radius of h (x-y)."""
        if probe.bearing_only or not self._spans(box, u):
            return False  # without depth, where the other object stands along its bearing is a guess
        # the point itself, not the ray: along a bearing every object in front of or behind h would qualify
        return float(np.hypot(*(probe.xyz_m[:2] - h.xyz_m[:2]))) <= self.hypotheses.radius_m(probe)

    def _other_object_over(self, h: Hypothesis, pose: int) -> bool:
        """Whether the frame at `pose` shows another object (the detector's `detect_others`) whose
        box spans the image column h projects to: where h is the target's box-height guess along a
        bearing, that is what a false detection of the object would have been. False when the
        detector does not report other objects."""
        if self._detect_others is None:
            return False
        image = self.ctx.image_of(pose)
        u = self._column(h, self.ctx.camera_pose(image))
        return u is not None and any(self._spans(d.box, u) for d in self._detect_others(image, self.ctx.target_ids))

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
        if best is None and self._docks_on(self._committed):
            best = self._committed
        if best is None:
            if self._committed is not None:
                self._committed, self._docker = None, self.new_docker()
            return None
        if best is not self._committed:
            self._committed, self._docker = best, self.new_docker(frozenset(best.tried))
        elif best.id not in self._fresh or not self._docker.accepts_detections:
            return None
        fused = self.cfg.fuse_depth and best.id in self._depth_read
        self._docker.on_detection(best.xyz_m, pose, refined=best.id in self._refined, fused=fused)
        return best.xyz_m

    def _docks_on(self, h: Hypothesis | None) -> bool:
        """Whether docking goes on toward `h`, though not live, to its destination
        (`VerificationConfig.lone_docks_to_destination`): h is the only hypothesis, no frame can
        contradict it (a checkable one has the contradiction rule), docking is under way and has
        not reached a destination of h that failed to confirm it."""
        return (self.cfg.lone_docks_to_destination and h is not None and not h.checkable and self.hypotheses.lone()
                and self._docker.active and len(h.support) > h.hold)  # fmt: skip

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
        has `VerificationConfig.stop_views` views, or `lone_stop_positions` positions while it is
        the only hypothesis and cannot be contradicted); else try the next destination for it, up
        to `destination_tries` in all; then it waits for one more agreeing view, and if this frame did
        not even show it, its detections are retracted from the belief and its cells lowered."""
        h, hyps, cfg = self._committed, self.hypotheses, self.cfg
        assert h is not None
        in_view = h.id in self._agreeing
        # agreeing views from different places, and no false detection in the episode: a silent
        # frame here is likelier a miss than the coincidence of two false detections, unless it
        # shows another object where h lies, which a false detection of it would have been (a
        # checkable hypothesis has its own silent-destination rule, after the second look)
        lone_placed = (cfg.lone_stop_positions is not None and hyps.lone() and not h.checkable
                       and hyps.positions(h) >= cfg.lone_stop_positions and not self._other_object_over(h, pose))  # fmt: skip
        if hyps.confirmed(h) and (in_view or len(h.support) >= cfg.stop_views or lone_placed):
            self._event = f"verified {h.id}"
            return True
        h.tried.add(pose)
        if len(h.tried) < self.cfg.destination_tries and hyps.eligible(h):
            docker = self.new_docker(frozenset(h.tried))
            plan = docker.on_detection(h.xyz_m, pose)
            near = self.cfg.look_again_max_moves
            if plan is not None and (near is None or len(plan.steps) <= near):
                self._docker = docker
                self._event = f"looking again at {h.id}"
                return False
        if h.checkable and pose in h.unseen and not h.contradicted and hyps.live(h):
            self._event = f"silent at {h.id}: a miss"  # its destinations show nothing else there
            return True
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
        """Dock to the likeliest hypothesis (to any destination of it, tried or not, when no frame
        can contradict it: `VerificationConfig.last_guess_any_destination`) and stop whatever is
        in view (a guess beats running out of moves, or searching a map with nothing left in it):
        once the search has seen all but `VerificationConfig.guess_unexplored_fraction` of the
        candidate cells, or when the moves left are no more than the docking path there plus
        `last_guess_margin_moves` (weighed in the last `LAST_GUESS_WINDOW` moves)."""
        margin = self.cfg.last_guess_margin_moves
        left = self.ctx.spec.max_steps - self._step
        h = self.hypotheses.likeliest()
        if h is None:
            return False
        explored = self._explored(h)
        if not explored and (margin is None or left > LAST_GUESS_WINDOW):
            return False
        # a guess stops whatever is in view: the destinations already tried are the best for the
        # estimate, and where detections are missed their silence says little (a checkable
        # hypothesis' silent destinations already stopped the agent: `_verified`)
        anywhere = self.cfg.last_guess_any_destination and not h.checkable
        docker = self.new_docker(frozenset() if anywhere else frozenset(h.tried))
        plan = docker.on_detection(h.xyz_m, pose)
        if plan is None or (not explored and len(plan.steps) + (margin or 0) < left):
            return False
        self._committed, self._docker, self._final = h, docker, True
        self._event = f"last guess {h.id}"
        return True

    def _explored(self, h: Hypothesis) -> bool:
        """Whether the frames so far have seen all but `guess_unexplored_fraction` of the candidate
        cells, those within `agree_radius_m` of `h` not counted."""
        frac = self.cfg.guess_unexplored_fraction
        if frac is None:
            return False
        far = np.hypot(*(self._centres_xy - h.xyz_m[None, :2]).T) > self.cfg.agree_radius_m
        return int(np.count_nonzero(far & ~self._seen)) <= frac * self._seen.shape[0]

    def after_move(self, action: int, next_pose: int, next_observation: Callable[[], int]) -> None:
        self.planner.update(action, next_pose, next_observation())

    def evidence(self) -> dict:
        h = self._committed
        return {"event": self._event, "committed": None if h is None else self.hypotheses.summary(h), "n_hypotheses": len(self.hypotheses.items)}
