"""The ``gt`` detector: the target's ground-truth boxes, and a frame's other objects as themselves
(the noisy detectors of `pipelines.episode.detectors.noisy` report those too)."""

from __future__ import annotations

from dataclasses import dataclass

from mapping.avd import AvdScene
from pipelines.episode.detectors.base import BACKGROUND_ID, Detection, best_first
from pipelines.episode.detectors.model import EXACT, DetectorModel


@dataclass
class GroundTruthDetector:
    """The target's ground-truth boxes (``gt``)."""

    scene: AvdScene
    spec: str = "gt"

    @property
    def model(self) -> DetectorModel:
        """Exact: never a miss, never a false positive."""
        return EXACT

    def model_for(self, target_ids: frozenset[int] | None) -> DetectorModel:
        return EXACT

    def detect(self, image_name: str, target_ids: frozenset[int]) -> list[Detection]:
        return best_first([Detection(b, 1.0) for b in self.scene.image(image_name).boxes if b.instance_id in target_ids])

    def detect_others(self, image_name: str, target_ids: frozenset[int]) -> list[Detection]:
        """The frame's boxes of other instances, as themselves (never background)."""
        return others_as_themselves(self.scene.image(image_name).boxes, target_ids)


def others_as_themselves(boxes, target_ids: frozenset[int], reported: frozenset[int] = frozenset()) -> list[Detection]:
    """Detections of a frame's boxes of other instances (not the target, not background), leaving
    out those at the indices `reported` (already reported as the target: relabelled false positives)."""
    return best_first([
        Detection(b, 1.0) for k, b in enumerate(boxes)
        if b.instance_id not in target_ids and b.instance_id != BACKGROUND_ID and k not in reported
    ])
