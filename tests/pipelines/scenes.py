"""Hand-made AVD scene folders for the detector / destination tests (built on tests.avd_fixtures)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tests.avd_fixtures import INSTANCES, write_minimal_scene

COKE = INSTANCES["coca_cola_glass_bottle"]  # 5, present
TAPATIO = INSTANCES["tapatio_hot_sauce"]  # 19, in the id map but never boxed
SOFTSOAP = (22, 23, 24)  # an EAT equivalence group


def write_box_scene(root: Path, n_positions: int = 4, boxes_per_image=None, rgb_size: tuple[int, int] | None = None) -> Path:
    """A line-of-positions scene whose annotations carry the given boxes.

    `boxes_per_image(i, name) -> list[[xmin, ymin, xmax, ymax, id, difficulty]]` replaces the
    fixture's boxes; with `rgb_size` (w, h), small JPEG frames are written too.
    """
    write_minimal_scene(root, n_positions=n_positions)
    ann_path = root / "annotations.json"
    ann = json.loads(ann_path.read_text())
    names = sorted(ann)
    if boxes_per_image is not None:
        for i, name in enumerate(names):
            ann[name]["bounding_boxes"] = boxes_per_image(i, name)
    ann_path.write_text(json.dumps(ann))
    ids = (root / "instance_id_map.txt").read_text() + "".join(f"softsoap_{k} {k}\n" for k in SOFTSOAP)
    (root / "instance_id_map.txt").write_text(ids)
    if rgb_size is not None:
        import cv2

        (root / "jpg_rgb").mkdir(exist_ok=True)
        w, h = rgb_size
        for i, name in enumerate(names):
            img = np.full((h, w, 3), (i * 7) % 256, dtype=np.uint8)
            cv2.imwrite(str(root / "jpg_rgb" / name), img)
    return root


def planner_settings(overrides=()):
    """`EpisodeSettings` with planner overrides (``key=value`` texts of `planning.config.PlannerConfig`)."""
    from pipelines.episode.settings import episode_settings

    return episode_settings([f"planner.{o}" for o in overrides])
