"""Where AVD data lives, what a scene contains in summary, and whether a download is complete."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from data_manifests import load_manifest
from mapping.avd import AvdScene
from mapping.avd_files import read_annotations
from common.errors import DataError
from common.json_files import file_kind

REPO_ROOT = Path(__file__).resolve().parents[1]


def default_avd_root() -> Path:
    """`POMP_AVD_ROOT` if set, else ``../shared/avd`` beside the repository."""
    env = os.environ.get("POMP_AVD_ROOT")
    return Path(env) if env else (REPO_ROOT.parent / "shared" / "avd")


def summarize_scene(scene: AvdScene) -> dict[str, Any]:
    """The facts `pomp-data inspect` prints: counts, step length, depth, boxes, instances."""
    graph = scene.pose_graph()
    _, per_position = np.unique(graph.position_id, return_counts=True)
    forward = graph.next_pose[:, 0]
    moved = forward >= 0
    steps = np.linalg.norm(graph.position_xy_m[forward[moved]] - graph.position_xy_m[moved], axis=1)
    return {
        "scene": scene.name,
        "n_images": len(scene.images),
        "n_positions": int(per_position.size),
        "views_per_position": sorted({int(c) for c in per_position}),
        "mean_forward_step_m": round(float(steps.mean()), 4) if steps.size else None,
        "median_forward_step_m": round(float(np.median(steps)), 4) if steps.size else None,
        "has_depth": scene.has_depth,
        "has_rgb": scene.has_rgb,
        "n_boxes": int(sum(len(im.boxes) for im in scene.images)),
        "instances": list(scene.present_instances),
        "intrinsics_source": scene.intrinsics_source,
        "poses_from_world_pos": int(sum(not im.pose_from_colmap for im in scene.images)),
    }


@dataclass
class VerifyReport:
    """What `verify_download` found. `problems` empty means the download is complete."""

    root: Path
    scenes_found: list[str] = field(default_factory=list)
    scenes_missing: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def verify_download(root: Path, scenes: list[str] | None = None, check_images: bool = True) -> VerifyReport:
    """Check an AVD download against ``data_manifests/avd_scenes.json``.

    Each expected scene folder must hold the manifest's scene files, and, with `check_images`, an RGB
    and a depth file for every annotated image; image counts are compared where the manifest knows
    them. Besides annotations.json (read with its reader, for the image names), only structure is
    checked here; `mapping.avd.load_scene` checks the other files' contents.
    """
    manifest = load_manifest("avd_scenes")
    report = VerifyReport(root)
    if not root.is_dir():
        report.problems.append(f"{root}: folder not found")
        return report
    if not (root / "instance_id_map.txt").is_file():
        report.problems.append(f"{root}: instance_id_map.txt missing")
    wanted = scenes or list(manifest["scenes"])
    for name in wanted:
        info = manifest["scenes"].get(name)
        if info is None:
            report.problems.append(f"{name}: not an AVD scene known to data_manifests/avd_scenes.json")
            continue
        d = root / name
        if not d.is_dir():
            report.scenes_missing.append(name)
            report.problems.append(f"{d}: scene folder missing")
            continue
        report.scenes_found.append(name)
        for f in manifest["layout"]["scene_files"]:
            p = d / f
            if p.is_file():
                continue
            if p.exists():  # a FIFO or a folder there is no scene file either
                report.problems.append(f"{p}: the scene file is {file_kind(p.stat().st_mode)}, not a regular file")
            else:
                report.problems.append(f"{p}: missing")
        ann = d / "annotations.json"
        if not ann.is_file():
            continue
        try:
            names = sorted(read_annotations(ann))
        except DataError as exc:
            report.problems.append(str(exc))
            continue
        if "n_images" in info and len(names) != info["n_images"]:
            report.problems.append(f"{ann}: {len(names)} images, expected {info['n_images']}")
        if check_images:
            missing_rgb = [n for n in names if not (d / "jpg_rgb" / n).is_file()]
            missing_depth = [n for n in names if not (d / "high_res_depth" / (n[:13] + "03.png")).is_file()]
            if missing_rgb:
                report.problems.append(f"{d / 'jpg_rgb'}: {len(missing_rgb)} of {len(names)} RGB images missing, e.g. {missing_rgb[0]}")
            if missing_depth:
                report.problems.append(f"{d / 'high_res_depth'}: {len(missing_depth)} of {len(names)} depth images missing")
    return report
