"""Target hypotheses: where localised detections say the target is, and the posterior of each place.

A *hypothesis* is a world point (the target estimate of the detections that agree with it) with the
outcome of every position's view of it (`pipelines.evidence.model`: agree, contradict, silent; a
position counts once, with its most telling frame). The episode's belief is over "the target
stands at hypothesis h" for each h, and "it stands elsewhere":

    P(h | views) ∝ π_h Λ_h,    P(elsewhere | views) ∝ E,

- π_h = the share of the map's candidate cells within the agree radius of h (the planner's uniform prior);
- Λ_h = exp(Σ over positions of the log-likelihood ratio of their outcome) (`EvidenceModel`);
- E = Σ over the candidate cells outside every hypothesis of m_e^k / N, k the positions whose frames
  viewed the cell without a detection localised there (a silent view of a place weighs m_e, the
  chance it hides the target), N the candidate cells.

The hypotheses' likelihoods are ratios against "h false", which every other explanation shares, so
the normalisation above is exact for disjoint places; overlapping radii are counted twice (the
ranking is unchanged, the posteriors a little low). Nothing here reads a frame or a detector: the
policy (`pipelines.evidence.policy`) localises and projects, and reports here. Frames: world x-y
plane, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pipelines.evidence.config import EvidenceConfig
from pipelines.evidence.model import OUTCOMES, EvidenceModel


@dataclass
class Hypothesis:
    """One candidate location of the target.

    Attributes:
        id: its index in `Hypotheses.items` (order of creation).
        xyz_m: world (3,) estimate, metres (the localiser's latest for its detections).
        support: poses whose detections agree with it.
        outcomes: position id → the most telling outcome of that position's views (`OUTCOMES`).
        last_step: the episode step of its latest agreeing detection.
        tried: docking destinations reached for it whose frames did not show it (poses).
        checkable: its frames can contradict it (estimate read from depth, the detector reports other objects).
        bearing_only: its estimate rests on bearings alone (no depth reading yet).
    """

    id: int
    xyz_m: np.ndarray
    support: set[int] = field(default_factory=set)
    outcomes: dict[int, str] = field(default_factory=dict)
    last_step: int = 0
    tried: set[int] = field(default_factory=set)
    checkable: bool = False
    bearing_only: bool = True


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


class Hypotheses:
    """The hypotheses of one episode and the belief over them (the module docstring).

    Args:
        config: the ``evidence.*`` settings.
        model: the likelihoods of a position's view.
        cell_xy_m: float (N, 2) world x-y centres of the map's candidate cells, metres.
        position_of: (n_poses,) int position id of each pose (`mapping.posegraph.PoseGraph.position_id`).
        n_positions: how many positions there are (position ids lie in [0, n_positions)).
    """

    def __init__(self, config: EvidenceConfig, model: EvidenceModel, cell_xy_m: np.ndarray, position_of: np.ndarray, n_positions: int):
        self.config, self.model = config, model
        self.items: list[Hypothesis] = []
        self.position_of = np.asarray(position_of)
        self._cell_xy = np.asarray(cell_xy_m, dtype=np.float64).reshape(-1, 2)
        # positions that viewed each cell without a detection localised there: (n_positions, N)
        self._silent_at = np.zeros((max(int(n_positions), 1), self._cell_xy.shape[0]), dtype=bool)
        self.seen = np.zeros(self._cell_xy.shape[0], dtype=bool)  # candidate cells some frame has viewed
        self._silent_version = 0  # counts the writes to _silent_at
        # (state token, belief) of the last `belief`: a step asks for it several times
        self._belief_memo: tuple[tuple, tuple[np.ndarray, float, float]] | None = None

    # -- the belief -------------------------------------------------------------------------------
    def disc(self, h: Hypothesis) -> np.ndarray:
        """bool (N,) the candidate cells within `EvidenceConfig.agree_radius_m` of h's estimate: the
        place h stands for, whatever its kind of estimate (the tighter bearing radius is an
        association gate against far-reaching rays, not a smaller place)."""
        return np.hypot(*(self._cell_xy - h.xyz_m[None, :2]).T) <= self.config.agree_radius_m

    def log_evidence(self, h: Hypothesis) -> float:
        """log Λ_h, nats: the sum over its positions of their outcome's log-likelihood ratio."""
        return sum(self.model.log_likelihood_ratio(o, h.checkable) for o in h.outcomes.values())

    def log_weights(self) -> tuple[np.ndarray, float, np.ndarray]:
        """(log π_h Λ_h per hypothesis, log E, bool (N,) the cells outside every hypothesis)."""
        n = self._cell_xy.shape[0]
        outside = np.ones(n, dtype=bool)
        logs = np.empty(len(self.items))
        for i, h in enumerate(self.items):
            d = self.disc(h)
            outside &= ~d
            logs[i] = math.log(max(int(d.sum()), 1) / n) + self.log_evidence(h)
        k = self._silent_at[:, outside].sum(axis=0)
        me = self.model.silent_given_true
        mass = float(np.sum(me ** k)) / n if k.size else 0.0
        return logs, (math.log(mass) if mass > 0 else -math.inf), outside

    def posteriors(self) -> tuple[np.ndarray, float]:
        """(P(h | views) per hypothesis, P(elsewhere | views)), probabilities summing to 1."""
        post, p_else, _ = self.belief()
        return post, p_else

    def belief(self) -> tuple[np.ndarray, float, float]:
        """`posteriors`, and E N: the effective unexplored cells outside every hypothesis (a cell
        silent from k positions counts m_e^k), cells. Computed once per state of the evidence
        (the silent views, and each hypothesis' estimate, outcomes and checkability)."""
        token = (self._silent_version, tuple((h.xyz_m.tobytes(), h.checkable, tuple(sorted(h.outcomes.items()))) for h in self.items))
        if self._belief_memo is None or self._belief_memo[0] != token:
            self._belief_memo = (token, self._belief())
        post, p_else, cells = self._belief_memo[1]
        return post.copy(), p_else, cells

    def _belief(self) -> tuple[np.ndarray, float, float]:
        logs, log_e, _ = self.log_weights()
        top = max([log_e, *logs.tolist()])
        w = np.exp(logs - top)
        e = math.exp(log_e - top) if math.isfinite(log_e) else 0.0
        z = float(w.sum()) + e
        cells = math.exp(log_e) * self._cell_xy.shape[0] if math.isfinite(log_e) else 0.0
        return w / z, e / z, cells

    # -- what a position's views say ---------------------------------------------------------------
    def record(self, h: Hypothesis, pose: int, outcome: str) -> None:
        """The outcome of a frame at `pose` for h; its position keeps its most telling one."""
        pos = int(self.position_of[pose])
        old = h.outcomes.get(pos)
        if old is None or OUTCOMES.index(outcome) < OUTCOMES.index(old):
            h.outcomes[pos] = outcome

    def viewed(self, pose: int, cells: np.ndarray, backed: list[Hypothesis]) -> None:
        """A frame at `pose` viewed candidate cells `cells` (indices into the N cells); those within
        the hypotheses it backed had a detection, the others were silent."""
        cells = np.asarray(cells, dtype=np.int64)
        self.seen[cells] = True
        keep = np.ones(cells.shape[0], dtype=bool)
        for h in backed:
            keep &= np.hypot(*(self._cell_xy[cells] - h.xyz_m[None, :2]).T) > self.config.agree_radius_m
        self._silent_at[int(self.position_of[pose]), cells[keep]] = True
        self._silent_version += 1

    def summary(self, h: Hypothesis, posterior: float) -> dict:
        """As episode.json's steps record it."""
        counts = {o: sum(1 for v in h.outcomes.values() if v == o) for o in OUTCOMES}
        return {"id": h.id, "support": len(h.support), "positions": counts, "posterior": round(float(posterior), 4)}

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

    def assign(self, probes: list[Probe], max_range_m: float) -> tuple[list[Hypothesis], list[Hypothesis]]:
        """The hypothesis each of a frame's detections backs, and those opened for it: the closest
        (detection, hypothesis) pairs within the probe's radius first, each hypothesis taking at most
        one detection of the frame (its boxes are different objects); a detection left over opens a
        new hypothesis."""
        if self.model.certain and probes:
            # a detector that never fires falsely reports one object, the target: every detection is
            # its, and the estimates that disagree are localisation error, which its one localiser
            # (fed every bearing) resolves, as the paper's rule does
            opened = [] if self.items else [self.open(probes[0].xyz_m, probes[0].bearing_only)]
            return [self.items[0]] * len(probes), opened
        pairs = sorted((self.distance_m(h, p, max_range_m), i, h.id) for i, p in enumerate(probes) for h in self.items)
        out: list[Hypothesis | None] = [None] * len(probes)
        taken: set[int] = set()
        for d, i, hid in pairs:
            if d <= self.radius_m(probes[i]) and out[i] is None and hid not in taken:
                out[i] = self.items[hid]
                taken.add(hid)
        opened = []
        for i, p in enumerate(probes):
            if out[i] is None:
                out[i] = self.open(p.xyz_m, p.bearing_only)
                opened.append(out[i])
        return out, opened  # type: ignore[return-value]

    def open(self, xyz_m: np.ndarray, bearing_only: bool) -> Hypothesis:
        h = Hypothesis(len(self.items), np.asarray(xyz_m, dtype=np.float64).copy(), bearing_only=bearing_only)
        self.items.append(h)
        return h
