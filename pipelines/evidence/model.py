"""The episode detector's model as the likelihoods of what one position shows of a hypothesis.

A *hypothesis* h is "the target stands within the agree radius of h's estimate". What the frames of
one position (`mapping.posegraph.PoseGraph.position_id`: AVD's 12 headings of one spot) that should
show h report about it is one of three outcomes, taken once per position:

- ``agree``: a detection of the target localised at h;
- ``contradict``: no such detection, and another object's box stands where h lies (detectors that
  report other objects, ``detect_others``, for estimates read from depth);
- ``silent``: neither.

Views from one position are not independent (one viewpoint, one lighting, one confuser seen
twice), so a position counts once, with the outcome of its most telling frame (agree, then
contradict, then silent): a detector that fires on a confuser from one spot fires on it from every
heading of that spot.

With the detector's per-frame rates m (miss) and f (false positive, `DetectorModel`), the view
miss g (`EvidenceConfig.view_miss_probability`: the map said the frame views h's estimate, it does
not show what stands there), and the clutter n (mean boxes of other objects in a frame that does
not show the target, from the scene's annotations):

    m_e = g + (1 - g) m            P(no agreeing detection | h true)
    q   = 1 - (1 - f)^(1/n)        P(a given other object is reported as the target in a frame)
    c                              P(another object's box over h's place | h true, none agrees)

A false hypothesis is a confuser taken for the target once: its other views report the target
only by repeating the error (q, per object, not the frame's rate f), and otherwise show the
confuser as itself, as surely as a frame shows what stands at a place (1 - g). Where that shows
(a *checkable* hypothesis: its estimate read from depth, a detector that reports other objects),

    outcome       P(. | h true)    P(. | h false)
    agree         1 - m_e          q
    contradict    m_e c            (1 - q)(1 - g)
    silent        m_e (1 - c)      (1 - q) g

and elsewhere ``agree`` as above and ``silent`` m_e against 1 - q. q is exact for
``noisy:model=per-box`` (there f = 1 - (1 - Q)^n per frame), the mean for the counts model and the
best guess for a calibrated detector, whose false positives nobody has tied to objects. A detector
with f = 0 (``gt``, an uncalibrated one) makes a detection certain: q is then
`MIN_PLACE_FALSE_POSITIVE`: every detection is then the target's (one hypothesis, localised from
all of them, as the paper's rule does), and the rule differs from the paper's only where a
destination's frame does not show it. c is the detector model's
``contradiction_likelihood`` where it has one, else measured on the scene's annotations
(`contradiction_likelihood`).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from docking.estimates import box_corners
from mapping.avd import AvdScene
from pipelines.episode.detectors.base import BACKGROUND_ID
from pipelines.episode.detectors.model import DetectorModel
from pipelines.evidence.config import EvidenceConfig

#: The floor of q, probability: a detector that declares no false positives is taken at its word
#: (a detection then weighs 1/q, about e^14, against any prior), without dividing by zero.
MIN_PLACE_FALSE_POSITIVE = 1e-6
#: The outcomes of one position's view of a hypothesis (the module docstring), most telling first.
OUTCOMES = ("agree", "contradict", "silent")


#: id(scene) -> (a weak reference to it, {target ids: (clutter, contradiction likelihood)}): every
#: episode of a target in a scene asks the same, and walking AVD's ~1500 frames of boxes took
#: ~28 ms an episode. Keyed by id because a scene (a dataclass of arrays) is not hashable; the weak
#: reference tells a live scene from a new one that reuses a freed scene's id.
_SCENE_STATISTICS: dict[int, tuple[weakref.ref, dict[frozenset[int], tuple[float, float]]]] = {}


def scene_statistics(scene: AvdScene, target_ids: frozenset[int]) -> tuple[float, float]:
    """(`clutter`, `contradiction_likelihood`) of the target `target_ids` in `scene`, computed once per scene and target."""
    held = _SCENE_STATISTICS.get(id(scene))
    if held is None or held[0]() is not scene:
        held = (weakref.ref(scene, lambda _, key=id(scene): _SCENE_STATISTICS.pop(key, None)), {})
        _SCENE_STATISTICS[id(scene)] = held
    key = frozenset(target_ids)
    if key not in held[1]:
        held[1][key] = (clutter(scene, key), contradiction_likelihood(scene, key))
    return held[1][key]


def clutter(scene: AvdScene, target_ids: frozenset[int]) -> float:
    """Mean boxes of other instances (background excluded) in the scene's frames that do not show
    the target, count (1 where the scene has no such frame or no such box)."""
    counts = [sum(1 for b in im.boxes if b.instance_id != BACKGROUND_ID and b.instance_id not in target_ids)
              for im in scene.images if not any(b.instance_id in target_ids for b in im.boxes)]  # fmt: skip
    mean = float(np.mean(counts)) if counts else 0.0
    return mean if mean > 0 else 1.0


def contradiction_likelihood(scene: AvdScene, target_ids: frozenset[int]) -> float:
    """P(another object's box spans the image column of the target's box centre | the frame shows
    the target), over the scene's annotated frames: an upper bound of the contradiction likelihood
    (the rule also needs that object localised within the agree radius), probability."""
    shown = covered = 0
    for im in scene.images:
        targets = [b for b in im.boxes if b.instance_id in target_ids]
        if not targets:
            continue
        shown += 1
        x0, _, x1, _ = box_corners(targets[0])
        u = 0.5 * (x0 + x1)
        others = (box_corners(b) for b in im.boxes if b.instance_id != BACKGROUND_ID and b.instance_id not in target_ids)
        covered += any(o[0] <= u <= o[2] for o in others)
    return covered / shown if shown else 0.0


@dataclass(frozen=True)
class EvidenceModel:
    """The likelihoods of the module docstring, for one target in one scene.

    Attributes:
        miss: m, the detector's per-frame miss probability.
        view_miss: g (`EvidenceConfig.view_miss_probability`).
        place_false_positive: q, probability.
        contradiction: c, probability.
    """

    miss: float
    view_miss: float
    place_false_positive: float
    contradiction: float

    @classmethod
    def of(cls, detector_model: DetectorModel, config: EvidenceConfig, scene: AvdScene, target_ids: frozenset[int]) -> "EvidenceModel":
        f = detector_model.false_positive_probability
        boxes_per_frame, scene_contradiction = scene_statistics(scene, target_ids)
        q = 1.0 - (1.0 - f) ** (1.0 / boxes_per_frame)
        c = detector_model.contradiction_likelihood
        if c is None:
            c = scene_contradiction
        return cls(detector_model.miss_probability, config.view_miss_probability, max(q, MIN_PLACE_FALSE_POSITIVE), float(c))

    @property
    def certain(self) -> bool:
        """Whether a detection is certain (the detector declares no false positives: q at its floor)."""
        return self.place_false_positive <= MIN_PLACE_FALSE_POSITIVE

    @property
    def silent_given_true(self) -> float:
        """m_e = g + (1 - g) m: P(no agreeing detection | h true, the map says the frame views it)."""
        return self.view_miss + (1.0 - self.view_miss) * self.miss

    def log_likelihood_ratio(self, outcome: str, checkable: bool) -> float:
        """log P(outcome | h true) / P(outcome | h false) of one position's view, nats (the table
        of the module docstring; `OUTCOMES`)."""
        me, q, g = self.silent_given_true, self.place_false_positive, self.view_miss
        c = min(max(self.contradiction, 1e-6), 1 - 1e-6)
        if outcome == "agree":
            return math.log((1.0 - me) / q)
        if outcome == "silent":
            return math.log(me * (1.0 - c) / ((1.0 - q) * g)) if checkable else math.log(me / (1.0 - q))
        if outcome == "contradict" and checkable:
            return math.log(me * c / ((1.0 - q) * (1.0 - g)))
        raise ValueError(f"outcome {outcome!r} of a {'checkable' if checkable else 'plain'} hypothesis; valid: {', '.join(OUTCOMES)}")

    def in_view_after_silence(self) -> float:
        """P(the target is in this frame's view | h true, the frame silent): (1 - g) m / m_e, the
        chance that stopping at a silent destination of a true hypothesis still faces it."""
        me = self.silent_given_true
        return (1.0 - self.view_miss) * self.miss / me if me > 0 else 0.0
