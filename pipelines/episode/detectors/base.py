"""What every detector returns (`Detection`), the `Detector` protocol, and the box helpers the
precomputed and model detectors share."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from mapping.avd_files import Box
from common.errors import DataError

#: AVD's instance id of "background": never relabelled as a false positive.
BACKGROUND_ID = 0


@dataclass(frozen=True)
class Detection:
    """One reported box.

    Attributes:
        box: pixel box (inclusive corners) with the *reported* instance id (a target id);
            `difficulty` is AVD's for ground truth, 0 otherwise.
        score: confidence (1.0 for ground truth).
        relabelled_from: for a `noisy` false positive, the true instance id of the box; else None.
    """

    box: Box
    score: float = 1.0
    relabelled_from: int | None = None

    @property
    def instance_id(self) -> int:
        return self.box.instance_id

    @property
    def box_xyxy(self) -> tuple[float, float, float, float]:
        return (float(self.box.xmin), float(self.box.ymin), float(self.box.xmax), float(self.box.ymax))

    def row(self) -> tuple[float, float, float, float, int, float]:
        """``(xmin, ymin, xmax, ymax, instance_id, score)``: the file schema's row."""
        return self.box_xyxy + (int(self.box.instance_id), float(self.score))


class Detector(Protocol):
    """What `parse_detector` returns. The built-in detectors also declare their per-frame error
    rates (``model``, ``model_for``); read them through
    `pipelines.episode.detectors.model.detector_model`, which gives a detector without them the
    stated default."""

    spec: str

    def detect(self, image_name: str, target_ids: frozenset[int]) -> list[Detection]: ...

def best_first(dets: list[Detection]) -> list[Detection]:
    """Score descending, then larger box, then position: the order every detector reports in."""
    return sorted(dets, key=lambda d: (-d.score, -d.box.area_px, d.box.ymin, d.box.xmin, d.box.instance_id))


def clip_box(row: tuple[float, ...], width: int, height: int, difficulty: int = 0) -> Box | None:
    xmin, ymin, xmax, ymax = (int(round(v)) for v in row[:4])
    xmin, xmax = max(0, xmin), min(width - 1, xmax)
    ymin, ymax = max(0, ymin), min(height - 1, ymax)
    if xmin > xmax or ymin > ymax:
        return None  # entirely outside the image
    return Box(xmin, ymin, xmax, ymax, int(row[4]), difficulty)


def rows_to_detections(rows: np.ndarray, target_ids: frozenset[int], threshold: float, width: int, height: int) -> list[Detection]:
    out = []
    for r in rows:
        if int(r[4]) in target_ids and r[5] >= threshold:
            box = clip_box(tuple(r), width, height)
            if box is not None:
                out.append(Detection(box, float(r[5])))
    return best_first(out)


def check_rows(rows: Any, where: str) -> np.ndarray:
    """Validate ``[[xmin, ymin, xmax, ymax, instance_id, score], ...]``; float64 (N, 6)."""
    if not isinstance(rows, list):
        raise DataError(f"{where}: expected a list of [xmin, ymin, xmax, ymax, instance_id, score], got {type(rows).__name__}")
    out = np.zeros((len(rows), 6))
    for k, r in enumerate(rows):
        if (
            not isinstance(r, list)
            or len(r) != 6
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in r)
        ):
            raise DataError(f"{where}: detection {k} is {r!r}, expected 6 finite numbers [xmin, ymin, xmax, ymax, instance_id, score]")
        if int(r[4]) != r[4] or r[4] < 0:
            raise DataError(f"{where}: detection {k} has instance_id {r[4]!r}, expected a non-negative integer")
        if r[0] > r[2] or r[1] > r[3]:
            raise DataError(f"{where}: detection {k} has corners {r[:4]} (need xmin <= xmax, ymin <= ymax)")
        out[k] = r
    return out
