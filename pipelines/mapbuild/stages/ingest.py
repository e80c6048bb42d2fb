"""Stage ``ingest``: the AVD scene as read by `mapping.avd.load_scene` → ``posegraph.npz`` (the
pose graph G) and ``cameras.npz`` (every image's ``T_world_cam``, the intrinsics, the image names).

Keyed by the sha256 of the scene's metadata files and, when the refine stage ran (source
``rgbd``), of its ``refined_poses.npz``, whose poses then replace the scene's in both files; the
frames themselves are the later stages' inputs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from common.atomic import atomic_path
from mapping.avd import AvdScene
from mapping.avd_files import metadata_files
from mapping.bundle import FILES, save_cameras_npz, sha256_file
from common.config import to_dict
from mapping.posegraph import PoseGraph
from pipelines.mapbuild.cache import StageKey

NAME = "ingest"
OUTPUTS: tuple[str, ...] = (FILES["posegraph"], FILES["cameras"])


@dataclasses.dataclass(frozen=True)
class IngestConfig:
    """Nothing to tune; the record names the reader, so a different reader is a different stage."""

    reader: str = "mapping.avd.load_scene"
    """Dotted name of the function that read the scene."""


@dataclasses.dataclass(frozen=True, eq=False)
class IngestInputs:
    scene: AvdScene
    """The scene, already read (the orchestrator needs it before any stage), with the refine
    stage's poses when it ran."""
    graph: PoseGraph
    """``scene.pose_graph()``, with the refine stage's poses when it ran."""
    read_seconds: float
    """Wall time of reading the scene, seconds (reported in the stage's info)."""
    refined_sha: str | None = None
    """sha256 of the bundle's ``refined_poses.npz`` when the refine stage ran (the poses `scene`
    and `graph` carry then); None: the scene's own poses."""


def images_without_colmap_pose(scene: AvdScene) -> int:
    """How many images have empty R/t, their pose taken from world_pos/direction."""
    return sum(not im.pose_from_colmap for im in scene.images)


def cache_key(config: IngestConfig, inputs: IngestInputs) -> StageKey:
    hashes = {name: sha256_file(path) for name, path in metadata_files(inputs.scene.root).items()}
    if inputs.refined_sha is not None:
        hashes[FILES["refined_poses"]] = inputs.refined_sha
    return StageKey(to_dict(config), hashes)


def run(config: IngestConfig, inputs: IngestInputs, out_dir: Path) -> dict[str, Any]:
    """Write ``posegraph.npz`` and ``cameras.npz`` (atomically); the stage's info."""
    scene, graph = inputs.scene, inputs.graph
    T_world_cam = np.stack([im.T_world_cam for im in scene.images])  # (N, 4, 4), scene image order
    with atomic_path(out_dir / FILES["posegraph"]) as tmp:
        graph.save_npz(str(tmp))
    with atomic_path(out_dir / FILES["cameras"]) as tmp:
        save_cameras_npz(tmp, T_world_cam, scene.intrinsics, graph.image_names)
    return {
        "n_poses": graph.n_poses,
        "n_positions": int(len(np.unique(graph.position_id))),
        "images_without_colmap_pose": images_without_colmap_pose(scene),
        "has_depth": scene.has_depth,
        "read_seconds": round(inputs.read_seconds, 4),
        "poses": "refined" if inputs.refined_sha is not None else "scene",
    }
