"""Stage ``reconstruct`` (source ``rgbd`` only): TSDF integration of the RGB-D frames with their
camera poses → ``reconstruction.ply`` (the mesh, world frame, metres) and the floor height.

Keyed by the reconstruct config, ``cameras.npz``'s sha256 and a size/mtime fingerprint of every
frame file (`mapping.reconstruct.frame_fingerprint`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from common.atomic import atomic_path
from mapping.avd import AvdScene
from mapping.build_config import ReconstructConfig
from mapping.bundle import FILES
from common.config import to_dict
from pipelines.mapbuild.cache import StageKey
from pipelines.mapbuild.progress import Progress, no_progress

NAME = "reconstruct"
OUTPUTS: tuple[str, ...] = (FILES["reconstruction"],)
#: How many skipped frames the stage's info lists by name (all are counted).
LISTED_SKIPS = 50


@dataclasses.dataclass(frozen=True, eq=False)
class ReconstructInputs:
    scene: AvdScene
    image_names: tuple[str, ...]
    """The images in pose-graph order (``PoseGraph.image_names``)."""
    cameras_sha: str
    """sha256 of the bundle's ``cameras.npz``."""
    progress: Progress = no_progress
    """Wraps the frame loop (reporting only)."""


def cache_key(config: ReconstructConfig, inputs: ReconstructInputs) -> StageKey:
    from mapping.reconstruct import frame_fingerprint

    return StageKey(to_dict(config), {"cameras.npz": inputs.cameras_sha, "frames": frame_fingerprint(inputs.scene, inputs.image_names)})


def run(config: ReconstructConfig, inputs: ReconstructInputs, out_dir: Path) -> dict[str, Any]:
    """Write ``reconstruction.ply`` (atomically); the stage's info, ``floor_z_m`` among it."""
    from mapping.reconstruct import reconstruct, save_mesh_ply

    scene = inputs.scene
    total = len(range(0, len(scene.images), config.frame_stride))
    rec = reconstruct(scene, config, lambda it: inputs.progress(it, total, "integrate"))
    with atomic_path(out_dir / FILES["reconstruction"]) as tmp:
        save_mesh_ply(tmp, rec)
    return {
        "floor_z_m": rec.floor_z_m,
        "floor_source": rec.floor_source,
        "frames_integrated": len(rec.frames_integrated),
        "frames_skipped": len(rec.skipped),
        "skip_reasons": rec.skip_counts,
        "skipped_frames": dict(sorted(rec.skipped.items())[:LISTED_SKIPS]),
        "vertices": int(len(rec.vertices_m)),
        "triangles": int(len(rec.triangles)),
    }


def skip_warning(info: dict[str, Any]) -> str | None:
    """The build warning for frames the stage could not integrate, if any."""
    if not info["frames_skipped"]:
        return None
    reasons = ", ".join(f"{n} {r}" for r, n in sorted(info["skip_reasons"].items()))
    return f"{info['frames_skipped']} frames not integrated ({reasons})"
