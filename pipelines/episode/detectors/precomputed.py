"""Precomputed detections (``file:PATH``): the detections file's one reader and its detector."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapping.avd import AvdScene
from common.errors import DataError
from common.json_files import read_json_file
from pipelines.episode.detectors.base import Detection, check_rows, rows_to_detections
from pipelines.episode.detectors.model import DetectorModel
from pipelines.episode.detectors.model_file import ModelFile, file_model_for


def load_detections_file(path: str | Path, scene: AvdScene | None = None) -> dict[str, np.ndarray]:
    """Read a detections file: image name → float64 (N, 6) rows.

    Schema (JSON)::

        {"<image name>": [[xmin, ymin, xmax, ymax, instance_id, score], ...], ...}

    Coordinates are pixels of the full colour image (AVD's box format, corners inclusive), finite,
    ``xmin <= xmax``, ``ymin <= ymax``; ``instance_id`` a non-negative integer (AVD ids); ``score``
    any finite number (compared with the threshold). With `scene`, every image name must be an
    image of that scene. Any violation raises `DataError` naming the file and the entry.
    """
    path = Path(path)
    # A regular file of at most 64 MiB, bounded JSON (`common.json_files`): a FIFO or /dev/zero is
    # refused at once, not read for ever.
    data = read_json_file(path, DataError, "detections file")
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected an object {{image_name: [[xmin, ymin, xmax, ymax, instance_id, score], ...]}}, got {type(data).__name__}")
    out = {}
    for name, rows in data.items():
        if scene is not None and name not in scene.index:
            raise DataError(f"{path}: entry {name!r} is not an image of scene {scene.name}")
        out[name] = check_rows(rows, f"{path}: entry {name!r}")
    return out


@dataclass
class FileDetector:
    """Precomputed detections (``file:``)."""

    scene: AvdScene
    detections: dict[str, np.ndarray]
    threshold: float = 0.5
    spec: str = ""
    model_file: ModelFile | None = None
    """Its calibration (``model=M.json``), else None (`pipelines.episode.detectors.model.UNCALIBRATED`)."""

    @property
    def model(self) -> DetectorModel:
        """Its per-frame rates: the model file's pooled ones, else ``UNCALIBRATED``."""
        return file_model_for(self.model_file, self.scene, None)

    def model_for(self, target_ids: frozenset[int] | None) -> DetectorModel:
        """The model file's rates for a target (`ModelFile.model_for`), else `model`."""
        return file_model_for(self.model_file, self.scene, target_ids)

    def detect(self, image_name: str, target_ids: frozenset[int]) -> list[Detection]:
        self.scene.image(image_name)  # an unknown frame is an error, not "no detection"
        rows = self.detections.get(image_name)
        if rows is None:
            return []
        k = self.scene.intrinsics
        return rows_to_detections(rows, target_ids, self.threshold, k.width, k.height)

