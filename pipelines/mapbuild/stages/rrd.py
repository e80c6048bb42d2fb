"""Stage ``rrd``: ``build.rrd``, the Rerun recording of what the build made (a subsample of the
frames, the trajectory, the mesh of ``rgbd`` bundles, the grid, the pose graph, the visibility
count), for a person to open in the viewer. The logging itself is `pipelines.viz.rerun_build`'s;
this stage reads the bundle's artefacts back and hands them over.

Keyed by the rrd config and the sha256 of the artefacts it shows. The recording id is a uuid5 of
the bundle's absolute path: every build of one bundle directory records under the same id.
"""

from __future__ import annotations

import dataclasses
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from common.atomic import atomic_path
from mapping.avd import AvdScene
from mapping.build_config import RrdConfig
from mapping.bundle import FILES, load_cameras_npz
from common.config import to_dict
from mapping.grid import LabelledGrid
from mapping.posegraph import PoseGraph
from mapping.visibility import VisibilityCache
from pipelines.mapbuild.cache import StageKey

NAME = "rrd"
OUTPUTS: tuple[str, ...] = (FILES["rrd"],)
#: What `pipelines.viz.rerun_build` shows; part of the key, so a changed recording layout rewrites build.rrd once.
LAYOUT = "2: world/map top-down camera, class legend, three-quarter eye, colour beside depth"


@dataclasses.dataclass(frozen=True, eq=False)
class RrdInputs:
    scene: AvdScene
    """The scene (its frames are logged)."""
    posegraph_sha: str
    """sha256 of the bundle's ``posegraph.npz`` (likewise the next three)."""
    cameras_sha: str
    grid_sha: str
    visibility_sha: str
    reconstruction_sha: str | None = None
    """sha256 of ``reconstruction.ply`` for an ``rgbd`` bundle (its mesh is logged); None for ``posegraph``."""


def cache_key(config: RrdConfig, inputs: RrdInputs) -> StageKey:
    # `mapping.bundle.FILES` keys, not file names as the other stages use: what existing manifests hold
    hashes = {"posegraph": inputs.posegraph_sha, "cameras": inputs.cameras_sha, "grid": inputs.grid_sha, "visibility": inputs.visibility_sha,
              "layout": LAYOUT}
    if inputs.reconstruction_sha is not None:
        hashes["reconstruction"] = inputs.reconstruction_sha
    return StageKey(to_dict(config), hashes)


def run(config: RrdConfig, inputs: RrdInputs, out_dir: Path) -> dict[str, Any]:
    """Write ``build.rrd`` (atomically); no info."""
    write_build_rrd(out_dir, inputs.scene, inputs.reconstruction_sha is not None, config)
    return {}


def write_build_rrd(bundle_dir: Path, scene: AvdScene, with_reconstruction: bool, config: RrdConfig) -> None:
    """build.rrd from the bundle's artefacts and a subsample of the scene's frames (atomic; logged
    in memory and written with plain file I/O, so a full disk is an OSError, not a hang:
    `pipelines.viz.rrd_file`)."""
    from pipelines.viz.rerun_build import RerunBuildLogger, open_recording

    graph = PoseGraph.load_npz(str(bundle_dir / FILES["posegraph"]))
    T, _, _ = load_cameras_npz(bundle_dir / FILES["cameras"])
    grid = LabelledGrid.load_npz(str(bundle_dir / FILES["grid"]))
    vis = VisibilityCache.load_npz(str(bundle_dir / FILES["visibility"]))
    with atomic_path(bundle_dir / FILES["rrd"]) as tmp:
        rid = str(uuid.uuid5(uuid.NAMESPACE_URL, str(bundle_dir.resolve())))
        recording = open_recording(recording_id=rid, spec=grid.spec, floor_z_m=scene.floor_z_m)
        log = RerunBuildLogger(recording.rec, scene.floor_z_m)
        n = len(scene.images)
        k = min(config.max_frames, n)
        if k > 0:
            frames = sorted(set(np.linspace(0, n - 1, k).round().astype(int).tolist()))
            log.log_frames(scene, frames, config.image_max_width, config.jpeg_quality)
        log.log_trajectory(T)
        if with_reconstruction:
            from mapping.reconstruct import load_mesh_ply

            v, t, c = load_mesh_ply(bundle_dir / FILES["reconstruction"])
            log.log_reconstruction(v, t, c, config.max_mesh_triangles)
        log.log_grid(grid)
        log.log_pose_graph(graph)
        log.log_visibility_count(grid, vis)
        recording.write(tmp)  # checked: the size on disk is what Rerun produced
