"""Target hypotheses: where localised detections say the target is, and how well the frames since
back each place (the false-positive handling's evidence; the rule is `planning.config.VerificationConfig`).

A *hypothesis* is a world point (the target estimate of the detections that agree with it) with
two sets of poses: its *support*, the poses whose frames reported a detection that agrees with it,
and its *unseen* set, the poses whose frames should have shown it (the caller decides, from the
visibility cache and the camera) and reported nothing that agrees. Poses are counted once: AVD's
frames are fixed, so seeing one again adds nothing. Its *positions* are the distinct places
(`mapping.posegraph.PoseGraph.position_id`) of its support. With ``k = unseen_per_view``, or
``lone_unseen_per_view`` while it is the episode's only hypothesis (there is nothing else to
pursue, and the detector has shown no false positive yet), raised to
``triangulated_unseen_per_view`` once it has two positions (independent support: a silent view
then weighs less):

    live       ⇔  |unseen| < k · |support|
                  (|contradicted| < |support| instead, for a *checkable* hypothesis)
    eligible   ⇔  live and |support| > hold          (docking may head for it)
    confirmed  ⇔  eligible and |support| >= confirm_views

The *contradicted* set holds the unseen poses whose frames showed another object where the
hypothesis lies (`VerificationConfig.other_objects_contradict`); a hypothesis is *checkable* once it
was localised from depth and the detector reports other objects (only then can a frame tell "another
object stands there" from "nothing was detected there").
`hold` is raised to the current support when the docking destination of the hypothesis did not
confirm it (`Hypotheses.hold`): it is eligible again only once one more view agrees.

Frames: world x-y plane, metres. Nothing here reads a frame or a detector; the episode's policy
(`pipelines.methods.verified`) localises and projects, and reports here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planning.config import VerificationConfig


@dataclass
class Hypothesis:
    """One candidate location of the target.

    Attributes:
        id: its index in `Hypotheses.items` (order of creation).
        xyz_m: world (3,) estimate, metres (the localiser's latest for its detections).
        support: poses whose detections agree with it.
        unseen: poses that should have shown it and did not.
        last_step: the episode step of its latest agreeing detection.
        hold: docking waits until the support exceeds this (`Hypotheses.hold`).
        tried: docking destinations already reached for it that did not verify it (poses).
        contradicted: poses of `unseen` whose frames showed another object where it lies.
        checkable: its frames can contradict it (localised from depth, the detector reports other objects).
    """

    id: int
    xyz_m: np.ndarray
    support: set[int] = field(default_factory=set)
    unseen: set[int] = field(default_factory=set)
    last_step: int = 0
    hold: int = 0
    tried: set[int] = field(default_factory=set)
    contradicted: set[int] = field(default_factory=set)
    checkable: bool = False


@dataclass(frozen=True)
class Probe:
    """One detection as the hypotheses see it.

    Attributes:
        xyz_m: world (3,) single-view localisation of the detection, metres.
        origin_m: world (3,) camera centre of the frame, metres.
        direction: world (3,) unit bearing of the box centre.
        bearing_only: the point comes from the bearing alone (no depth), so the ray counts too.
    """

    xyz_m: np.ndarray
    origin_m: np.ndarray
    direction: np.ndarray
    bearing_only: bool


def ray_point_distance_m(origin: np.ndarray, direction: np.ndarray, point: np.ndarray, max_range_m: float) -> float:
    """x-y distance from `point` to the ray's horizontal line, where the point lies ahead of the
    camera within `max_range_m`; infinity behind the camera or beyond that range."""
    d = np.asarray(direction, dtype=np.float64)[:2]
    n = float(np.hypot(*d))
    if n < 1e-9:
        return float("inf")
    u = d / n
    w = np.asarray(point, dtype=np.float64)[:2] - np.asarray(origin, dtype=np.float64)[:2]
    t = float(w @ u)
    if t <= 0 or t > max_range_m:
        return float("inf")
    return float(abs(w[0] * u[1] - w[1] * u[0]))


@dataclass
class Hypotheses:
    """The hypotheses of one episode, and the rule that ranks them (`VerificationConfig`)."""

    config: VerificationConfig
    items: list[Hypothesis] = field(default_factory=list)
    position_of: np.ndarray | None = None
    """(n_poses,) int position id of each pose (`mapping.posegraph.PoseGraph.position_id`); None:
    every pose is a position of its own."""

    # -- the rule ---------------------------------------------------------------------------------
    def live(self, h: Hypothesis) -> bool:
        c = self.config
        k = c.lone_unseen_per_view if self.lone() else c.unseen_per_view
        if c.other_objects_contradict and h.checkable:
            return len(h.contradicted) < len(h.support)
        if self.positions(h) >= 2:
            k = max(k, c.triangulated_unseen_per_view)
        return len(h.unseen) < k * len(h.support)

    def lone(self) -> bool:
        """Whether the episode has one hypothesis only (every detection so far agreed with it)."""
        return len(self.items) == 1

    def positions(self, h: Hypothesis) -> int:
        """The distinct positions of h's support, count (its poses when `position_of` is None)."""
        if self.position_of is None:
            return len(h.support)
        return len({int(self.position_of[p]) for p in h.support})

    def eligible(self, h: Hypothesis) -> bool:
        return self.live(h) and len(h.support) > h.hold

    def confirmed(self, h: Hypothesis) -> bool:
        return self.eligible(h) and len(h.support) >= self.config.confirm_views

    def hold(self, h: Hypothesis) -> None:
        """Its docking destination did not confirm it: not eligible until one more view agrees."""
        h.hold = len(h.support)

    def best(self) -> Hypothesis | None:
        """The eligible hypothesis to dock toward: confirmed first, then most support, then most
        recently seen, then the first opened; None if none is eligible."""
        ok = [h for h in self.items if self.eligible(h)]
        if not ok:
            return None
        return max(ok, key=lambda h: (self.confirmed(h), len(h.support), h.last_step, -h.id))

    def likeliest(self) -> Hypothesis | None:
        """The best-supported hypothesis, eligible or not (most support, then fewest unseen, then
        most recently seen): the last guess when the moves run out."""
        if not self.items:
            return None
        return max(self.items, key=lambda h: (len(h.support), -len(h.unseen), h.last_step, -h.id))

    def summary(self, h: Hypothesis) -> dict:
        """As episode.json's steps record it."""
        return {"id": h.id, "support": len(h.support), "positions": self.positions(h), "unseen": len(h.unseen),
                "contradicted": len(h.contradicted), "live": self.live(h), "confirmed": self.confirmed(h)}  # fmt: skip

    # -- association ------------------------------------------------------------------------------
    def distance_m(self, h: Hypothesis, probe: Probe, max_range_m: float) -> float:
        """How far a detection's `probe` lies from `h`, metres (x-y plane): the distance of its
        single-view point to h's estimate, or for a bearing-only probe the smaller of that and the
        distance of its ray to the estimate."""
        d = float(np.hypot(*(probe.xyz_m[:2] - h.xyz_m[:2])))
        if probe.bearing_only:
            d = min(d, ray_point_distance_m(probe.origin_m, probe.direction, h.xyz_m, max_range_m))
        return d

    def radius_m(self, probe: Probe) -> float:
        """How near a probe must come to agree: `bearing_agree_radius_m` without depth, else `agree_radius_m`."""
        return self.config.bearing_agree_radius_m if probe.bearing_only else self.config.agree_radius_m

    def assign(self, probes: list[Probe], max_range_m: float) -> list[Hypothesis]:
        """The hypothesis each of a frame's detections backs: the closest (detection, hypothesis)
        pairs within the probe's radius first, each hypothesis taking at most one detection of the
        frame (its boxes are different objects); a detection left over opens a new hypothesis."""
        pairs = sorted((self.distance_m(h, p, max_range_m), i, h.id) for i, p in enumerate(probes) for h in self.items)
        out: list[Hypothesis | None] = [None] * len(probes)
        taken: set[int] = set()
        for d, i, hid in pairs:
            if d <= self.radius_m(probes[i]) and out[i] is None and hid not in taken:
                out[i] = self.items[hid]
                taken.add(hid)
        return [h if h is not None else self.open(p.xyz_m) for h, p in zip(out, probes)]

    def open(self, xyz_m: np.ndarray) -> Hypothesis:
        h = Hypothesis(len(self.items), np.asarray(xyz_m, dtype=np.float64).copy())
        self.items.append(h)
        return h
