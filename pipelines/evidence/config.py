"""``evidence.*``: the settings of the false-positive handling (`pipelines.evidence`).

Everything else it uses is derived: the detector's error rates come from the episode detector's
model (`pipelines.episode.detectors.model`), the exchange rate between a move and a success from
the planner's rewards (``planner.rewards``), the prior of a hypothesis from the map's candidate
cells, and the moves a search still needs from the episode's own coverage so far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class EvidenceConfig:
    """The false-positive handling (``evidence.*``)."""

    enabled: bool = True
    """False: the POMP paper's rule, the first localised detection ends the search and docking
    stops at its destination whatever it sees there."""
    agree_radius_m: float = 1.0
    """A hypothesis is the target standing within this x-y distance of its estimate; a detection
    localised from depth agrees with it when its point lies this close, metres (twice the 0.5 m
    spread of single-view depth localisations of one object on AVD)."""
    bearing_agree_radius_m: float = 0.5
    """The same for a detection without depth: its bearing-and-size point, or its bearing ray,
    passes within this x-y distance of the estimate, metres (tighter: a ray reaches far)."""
    view_margin: float = 0.15
    """A hypothesis is in a frame's view only when it projects at least this fraction of the image
    width inside either edge (a box cut by the edge is what detectors miss first), fraction of the
    width in [0, 0.5)."""
    view_miss_probability: float = 0.2
    """P(a frame whose view the map says holds a true hypothesis' estimate shows no box of the
    target), from the map and the estimate, not the detector: furniture the 2-D grid does not
    know, an estimate off by a bearing step. It weighs a silent view of a hypothesis, and it is
    the chance that a docking destination picked for a true estimate does not show the target.
    Measured, not tuned: `benchmarks/view_miss.py` on ../shared/avd's three scenes gives 0.21
    pooled (0.09 / 0.15 / 0.32 on Home_005_2 / Home_001_2 / Home_003_2); probability in (0, 1)."""

    def __post_init__(self) -> None:
        for name in ("agree_radius_m", "bearing_agree_radius_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"evidence.{name} must be finite and > 0, got {v}")
        if not 0 <= self.view_margin < 0.5:
            raise ValueError(f"evidence.view_margin must be in [0, 0.5), got {self.view_margin}")
        if not 0 < self.view_miss_probability < 1:
            raise ValueError(f"evidence.view_miss_probability must be in (0, 1), got {self.view_miss_probability}")
