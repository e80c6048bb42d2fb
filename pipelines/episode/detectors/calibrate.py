"""Calibration of a detector (``pomp-data calibrate-detector``): its per-frame miss and
false-positive rates measured on scenes with ground-truth boxes, written as a model file
(`pipelines.episode.detectors.model_file`) that any detector spec takes (``model=M.json``).

For each scene and each of its present targets (`pipelines.episode.detectors.rates.present_targets`:
the instances the ``avdb`` protocol searches for), every annotated frame is one trial: a frame
whose ground truth has a box of the target is *missed* when the detector reports no box as the
target; a frame without one is a *false positive* when it reports at least one (the observation
of the POMDP; `pipelines.episode.detectors.model`). The rates are pooled: events and frames summed
over every (scene, target) pair, so a target seen in many frames weighs more; ``per-target``
also keeps each instance's own (summed over the scenes it is present in). Each rate carries its
frame counts and a 95 % Wilson interval.

The same ``DETECTOR`` spec is used for every scene; a ``{scene}`` in it is replaced by each scene
folder's name (``file:dets/{scene}.json``), since a detections file holds one scene's frames.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.errors import DataError
from mapping.avd import AvdScene, load_scene
from pipelines.episode.detectors.base import Detector
from pipelines.episode.detectors.model import DetectorModel, RateEstimate, measured_model
from pipelines.episode.detectors.model_file import read_model_file, write_model_file
from pipelines.episode.detectors.parse import parse_detector, parse_detector_spec
from pipelines.episode.detectors.rates import present_targets

#: What a miss and a false positive are, as the model file states it.
DEFINITION = ("per frame, every annotated frame of each scene once per present target: a miss is a frame with a ground-truth box of "
              "the target in which the detector reports no box as the target; a false positive is a frame without one in which it "
              "reports at least one")  # fmt: skip


@dataclass(frozen=True)
class SceneCalibration:
    """One scene's frame counts.

    Attributes:
        name: the scene folder's name.
        detector: the spec used on it (``{scene}`` replaced).
        fingerprint_sha256: sha256 of that spec's `DetectorSpec.fingerprint` (its content, not its paths).
        per_target: instance name → (miss, false positive) frame counts.
    """

    name: str
    detector: str
    fingerprint_sha256: str
    per_target: dict[str, tuple[RateEstimate, RateEstimate]]

    @property
    def miss(self) -> RateEstimate:
        return sum((m for m, _ in self.per_target.values()), RateEstimate(0, 0))

    @property
    def false_positive(self) -> RateEstimate:
        return sum((f for _, f in self.per_target.values()), RateEstimate(0, 0))


@dataclass(frozen=True)
class Calibration:
    """A detector's measured rates over some scenes (see the module docstring)."""

    detector: str
    """The spec as given (``{scene}`` kept)."""
    scenes: tuple[SceneCalibration, ...]
    """Each scene's counts, in the order given."""
    per_target: bool = False
    """Whether the model file keeps each instance's own rates too."""

    @property
    def pooled(self) -> DetectorModel:
        miss = sum((s.miss for s in self.scenes), RateEstimate(0, 0))
        fp = sum((s.false_positive for s in self.scenes), RateEstimate(0, 0))
        return measured_model(miss, fp, "calibrated")

    def target_models(self) -> dict[str, DetectorModel]:
        """Instance name → its rates, frames summed over the scenes it is present in."""
        sums: dict[str, tuple[RateEstimate, RateEstimate]] = {}
        for s in self.scenes:
            for name, (m, f) in s.per_target.items():
                a, b = sums.get(name, (RateEstimate(0, 0), RateEstimate(0, 0)))
                sums[name] = (a + m, b + f)
        return {name: measured_model(m, f, "calibrated") for name, (m, f) in sorted(sums.items())}

    def write(self, path: str | Path) -> Path:
        """The model file (atomically; `pipelines.episode.detectors.model_file`)."""
        scenes = [{"name": s.name, "detector": s.detector, "detector_fingerprint_sha256": s.fingerprint_sha256,
                   "miss": s.miss.to_json(), "false_positive": s.false_positive.to_json()} for s in self.scenes]  # fmt: skip
        per_target = self.target_models() if self.per_target else None
        fingerprints = sorted({s.fingerprint_sha256 for s in self.scenes})
        return write_model_file(path, self.pooled, per_target, detector=self.detector, scenes=scenes, definition=DEFINITION,
                                detector_fingerprint=fingerprints[0] if len(fingerprints) == 1 else fingerprints)  # fmt: skip


def measure(detector: Detector, scene: AvdScene, target_ids: frozenset[int]) -> tuple[RateEstimate, RateEstimate]:
    """(miss, false positive) frame counts of `detector` for one target over every frame of `scene`."""
    missed = shown = fired = quiet_frames = 0
    for im in scene.images:
        reported = bool(detector.detect(im.name, target_ids))
        if any(b.instance_id in target_ids for b in im.boxes):
            shown += 1
            missed += not reported
        else:
            quiet_frames += 1
            fired += reported
    return RateEstimate(missed, shown), RateEstimate(fired, quiet_frames)


def calibrate_scene(spec: str, scene_dir: str | Path) -> SceneCalibration:
    """One scene's counts for every present target (`measure`); `DataError` for a scene with none."""
    scene = load_scene(scene_dir)
    text = spec.replace("{scene}", scene.name)
    detector = parse_detector(text, scene)
    targets = present_targets(scene)
    if not targets:
        raise DataError(f"{scene.root}: no present instance has a ground-truth box, so there is nothing to calibrate on")
    fingerprint = hashlib.sha256(parse_detector_spec(text).fingerprint().encode()).hexdigest()
    return SceneCalibration(scene.name, text, fingerprint, {name: measure(detector, scene, ids) for name, ids in targets})


def calibrate_detector(spec: str, scene_dirs: Sequence[str | Path], per_target: bool = False) -> Calibration:
    """Measure a detector's per-frame rates on `scene_dirs` (the module docstring)."""
    if not scene_dirs:
        raise DataError("calibrate-detector needs at least one scene folder")
    d = parse_detector_spec(spec.replace("{scene}", "scene"))  # a bad spec or model file fails before any scene is read
    if d.model_path is not None and "{scene}" not in str(d.model_path):
        read_model_file(d.model_path)
    return Calibration(spec, tuple(calibrate_scene(spec, d) for d in scene_dirs), per_target)


def summary(cal: Calibration) -> dict[str, Any]:
    """The pooled rates, their samples and the scenes, as plain data (what the command prints)."""
    return {"detector": cal.detector, **cal.pooled.to_json(), "pooling": "per-target" if cal.per_target else "pooled",
            "scenes": [s.name for s in cal.scenes]}  # fmt: skip
