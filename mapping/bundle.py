"""The map bundle: the directory `pomp-build-map` writes and planning/docking read, and its one reader.

Layout (file names are `FILES`' values)::

    <bundle>/
      manifest.json       schema version, scene, source, conventions/units, label meanings,
                          per stage: resolved config + hash, input hashes, outputs (sha256, bytes),
                          seconds, status; ``complete`` is true only once every stage finished
      config.json         the whole resolved build config (canonical JSON)
      posegraph.npz       `PoseGraph` (mapping.posegraph)
      cameras.npz         ``T_world_cam`` float64 (N, 4, 4) camera→world per pose (pose order),
                          ``intrinsics`` float64 (6,) = width, height, fx, fy, cx, cy (pixels),
                          ``image_names`` (N,) str (must equal the pose graph's); for source
                          ``rgbd`` the refined poses (`mapping.pose_refine`) when they were applied
      refined_poses.npz   source ``rgbd`` only: the refine stage's ``T_world_cam`` (N, 4, 4) (the
                          scene's poses when not applied), ``correction`` (P, 4, 4) per position,
                          ``applied`` bool, ``image_names`` (N,) str; the ingest stage reads it
      reconstruction.ply  TSDF mesh, world frame, metres (source ``rgbd`` only)
      grid.npz            `LabelledGrid`: ``labels`` uint8 (rows, cols), ``origin_xy_m``, ``cell_size_m``
      visibility.npz      `VisibilityCache` (CSR rows = poses, columns = candidate cells)
      build.rrd           Rerun recording for people (absent with ``--no-rrd``); nothing reads it

Writes are atomic: every artefact goes to a temporary name in the bundle directory and is renamed
into place; the manifest is rewritten after each stage that runs (never when nothing changed: an
up-to-date bundle may sit on a read-only mount), and a stage's record is removed before the stage
starts rewriting its outputs, so an interrupted build is never mistaken for a complete one.
`load_bundle` accepts only a complete manifest of this `SCHEMA_VERSION` whose recorded outputs
exist with the recorded size and sha256.

A bundle is also checked against the scene it was built from (`check_scene_files`): the manifest
records the scene folder (``scene.dir``), the sha256 of its metadata files (the ingest stage's
``inputs``, `mapping.avd_files.metadata_files`) and their sizes and mtimes (``scene.files``,
``{name: {bytes, mtime_ns}}``), and size, mtime and sha256 of every frame an episode may read
(``scene.frames``: depth and colour, `mapping.scene_files`). `load_bundle` stats those files,
hashes only those whose size or mtime differ (all metadata files for a bundle without
``scene.files``), and refuses a bundle whose scene changed, lost or gained a file or is gone,
unless told otherwise (``check_scene=False`` skips the check,
``allow_stale_scene=True`` turns the refusal into a `StaleSceneWarning`).
"""

from __future__ import annotations

import errno
import hashlib
import os
import stat
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mapping.avd_files import METADATA_FILES, metadata_files
from common.errors import BundleError, DataError
from common.json_files import file_kind, read_json_file, read_json_object
from mapping.grid import LabelledGrid
from mapping.intrinsics import CameraIntrinsics
from mapping.posegraph import PoseGraph
from mapping.scene_files import FILES_KEY, check_frames, compare_files, file_stats, frame_records
from mapping.visibility import VisibilityCache

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
FILES = {
    "config": "config.json",
    "posegraph": "posegraph.npz",
    "cameras": "cameras.npz",
    "refined_poses": "refined_poses.npz",
    "reconstruction": "reconstruction.ply",
    "grid": "grid.npz",
    "visibility": "visibility.npz",
    "rrd": "build.rrd",
}
#: Stages every complete bundle has; ``reconstruct`` only for source ``rgbd``.
REQUIRED_STAGES = ("ingest", "slice", "visibility")
#: Outputs checked by size only (large, and no stage reads them).
SIZE_ONLY = {FILES["rrd"]}


@dataclass(frozen=True)
class MapBundle:
    """A complete map bundle, read.

    Attributes:
        path: the bundle directory.
        manifest: manifest.json as parsed JSON.
        source: ``rgbd`` (reconstructed from depth) or ``posegraph`` (viewpoints only).
        scene_name: AVD scene name.
        scene_dir: the scene folder the bundle was built from (as recorded; checked to exist and
            match unless loaded with ``check_scene=False`` or ``allow_stale_scene=True``).
        grid: labelled grid.
        pose_graph: pose graph (pose order = rows of `visibility` and `camera_poses`).
        visibility: visibility cache.
        intrinsics: colour-camera intrinsics (depth is registered to colour).
        camera_poses: float64 (N, 4, 4) ``T_world_cam`` per pose, metres.
        floor_z_m: world z of the floor, metres.
        hfov_rad: horizontal field of view the visibility cache used, radians.
        visibility_range_m: (min, max) range the visibility cache used, metres.
        reconstruction_path: the mesh (PLY, world frame), or None for a pose-graph bundle.
        rrd_path: build.rrd, or None when it was not written.
        quality: metrics against synthetic ground truth, or None.
        config: the resolved build config as plain data (config.json).
        scene_warning: why the scene no longer matches the bundle, when loaded with
            ``allow_stale_scene=True`` despite that; None otherwise (also when not checked).
    """

    path: Path
    manifest: dict[str, Any]
    source: str
    scene_name: str
    scene_dir: Path
    grid: LabelledGrid
    pose_graph: PoseGraph
    visibility: VisibilityCache
    intrinsics: CameraIntrinsics
    camera_poses: np.ndarray
    floor_z_m: float
    hfov_rad: float
    visibility_range_m: tuple[float, float]
    reconstruction_path: Path | None
    rrd_path: Path | None
    quality: dict[str, Any] | None
    config: dict[str, Any]
    scene_warning: str | None = None

    @property
    def footprint_radius_m(self) -> float:
        """The robot's footprint radius the grid's EMPTY cells were grown by, metres (the slice
        stage's setting as built; `mapping.build_config.SliceConfig`'s default for a bundle whose
        config does not record it)."""
        from mapping.build_config import SliceConfig

        return float(self.config.get("slice", {}).get("footprint_radius_m", SliceConfig().footprint_radius_m))


class StaleSceneWarning(UserWarning):
    """A bundle was loaded with ``allow_stale_scene=True`` although its scene changed or is gone."""


# ---------------------------------------------------------------------------------------------
# Hashes (atomic writes live in common.atomic).


def sha256_file(path: str | Path) -> str:
    """sha256 (hex) of a regular file's bytes. OSError for anything else: the file is opened
    non-blocking and checked first, so a FIFO or a device (``/dev/zero``) is refused at once
    instead of blocking or being read for ever."""
    h = hashlib.sha256()
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "rb") as f:
        mode = os.fstat(f.fileno()).st_mode
        if not stat.S_ISREG(mode):
            raise OSError(errno.EINVAL, f"not a regular file ({file_kind(mode)})", str(path))
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_record(path: str | Path) -> dict[str, Any]:
    """``{"sha256", "bytes"}`` of a file (sha256 left empty for size-only outputs)."""
    path = Path(path)
    return {"sha256": "" if path.name in SIZE_ONLY else sha256_file(path), "bytes": path.stat().st_size}


def output_matches(bundle_dir: Path, name: str, record: dict[str, Any]) -> bool:
    """Whether `name` in the bundle still has the recorded size (and hash)."""
    p = bundle_dir / name
    try:
        if p.stat().st_size != record.get("bytes"):
            return False
    except OSError:
        return False
    return name in SIZE_ONLY or sha256_file(p) == record.get("sha256")


def save_cameras_npz(path: str | Path, T_world_cam: np.ndarray, intrinsics: CameraIntrinsics, image_names: tuple[str, ...]) -> None:
    """cameras.npz (not atomic: callers use `atomic_path`)."""
    i = intrinsics
    with open(path, "wb") as f:
        np.savez_compressed(
            f,
            T_world_cam=np.asarray(T_world_cam, dtype=np.float64),
            intrinsics=np.array([i.width, i.height, i.fx, i.fy, i.cx, i.cy], dtype=np.float64),
            image_names=np.asarray(image_names, dtype=np.str_),
        )


def load_cameras_npz(path: str | Path) -> tuple[np.ndarray, CameraIntrinsics, tuple[str, ...]]:
    try:
        with np.load(path, allow_pickle=False) as z:
            T = np.asarray(z["T_world_cam"], dtype=np.float64)
            k = np.asarray(z["intrinsics"], dtype=np.float64)
            names = tuple(str(n) for n in z["image_names"])
    except (KeyError, ValueError, OSError) as exc:
        raise ValueError(f"{path}: not a cameras file ({exc})") from None
    if T.ndim != 3 or T.shape[1:] != (4, 4) or k.shape != (6,) or len(names) != T.shape[0]:
        raise ValueError(f"{path}: cameras arrays have wrong shapes")
    return T, CameraIntrinsics(int(k[0]), int(k[1]), float(k[2]), float(k[3]), float(k[4]), float(k[5])), names


def read_manifest(bundle_dir: str | Path) -> dict[str, Any] | None:
    """The manifest of a directory, None if it has none; BundleError if it is not valid JSON."""
    return read_json_object(Path(bundle_dir) / MANIFEST, BundleError, "manifest")


def check_schema(manifest: dict[str, Any], where: Path) -> None:
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise BundleError(
            f"{where}: bundle schema version {version!r}, this toolkit reads version {SCHEMA_VERSION}; "
            "rebuild it with pomp-build-map --force"
        )


# ---------------------------------------------------------------------------------------------
# The scene a bundle was built from.


def scene_file_stats(paths: dict[str, Path]) -> dict[str, dict[str, int]]:
    """``{name: {"bytes", "mtime_ns"}}`` of the scene's metadata files (`metadata_files`), the
    fingerprint `check_scene_files` compares before hashing (`mapping.scene_files.file_stats`)."""
    return file_stats(paths)


def scene_frame_records(scene_dir: Path, image_names: tuple[str, ...], previous: dict[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    """``scene.frames`` of a build (`mapping.scene_files.frame_records`, hashed with `sha256_file`)."""
    return frame_records(scene_dir, image_names, sha256_file, previous)


def _current_metadata_files(scene_dir: Path) -> dict[str, Path]:
    try:
        return metadata_files(scene_dir)
    except DataError:  # instance_id_map.txt gone: the others still count
        return {n: scene_dir / n for n in METADATA_FILES if (scene_dir / n).is_file()}


def check_scene_files(manifest: dict[str, Any], where: Path, image_names: tuple[str, ...] = ()) -> str | None:
    """Why the scene recorded in `manifest` no longer matches it (one line), or None if it does:
    its metadata files, then the frames of `image_names` (`mapping.scene_files`).

    Sizes and mtimes first; a file whose size or mtime differ (or that has none recorded) is hashed
    and compared with the recorded sha256, so a touched but unchanged file passes."""
    scene = manifest.get("scene") or {}
    raw_dir = scene.get("dir")
    scene_dir = Path(raw_dir) if raw_dir else None
    if scene_dir is None or not scene_dir.is_dir():
        return (
            f"{where}: the scene folder it was built from ({raw_dir or 'not recorded'}) is gone (moved or deleted); "
            "rebuild with pomp-build-map, or load it without the scene check"
        )
    hashes = ((manifest.get("stages") or {}).get("ingest") or {}).get("inputs") or {}
    # The ingest stage also keys on a bundle file (the refine stage's poses): not a scene file.
    hashes = {k: v for k, v in hashes.items() if k not in FILES.values()}
    stats = scene.get(FILES_KEY) or {}
    recorded = {name: (sha, stats.get(name) or {}) for name, sha in hashes.items()}
    why = compare_files(recorded, _current_metadata_files(scene_dir), sha256_file, where, scene_dir)
    return why or check_frames(scene, scene_dir, image_names, sha256_file, where)


# ---------------------------------------------------------------------------------------------
# The reader.


def load_bundle(path: str | Path, *, check_scene: bool = True, allow_stale_scene: bool = False) -> MapBundle:
    """Read a complete map bundle; BundleError (one line) if it is missing, partial or another
    version, or if the scene it was built from changed or is gone.

    Args:
        path: the bundle directory.
        check_scene: compare the scene's metadata files with the manifest (`check_scene_files`).
            False skips it (a bundle used without its scene folder at hand).
        allow_stale_scene: with the check on, a changed or missing scene gives a
            `StaleSceneWarning` and `MapBundle.scene_warning` instead of a BundleError.
    """
    root = Path(path)
    if not root.is_dir():
        raise BundleError(f"{root}: bundle directory not found")
    manifest = read_manifest(root)
    if manifest is None:
        raise BundleError(f"{root}: not a map bundle (no {MANIFEST})")
    check_schema(manifest, root)
    if not manifest.get("complete"):
        raise BundleError(f"{root}: bundle is incomplete (an interrupted build?); rerun pomp-build-map to finish it")
    source = manifest.get("source")
    stages = manifest.get("stages", {})
    required = REQUIRED_STAGES + (("reconstruct",) if source == "rgbd" else ())
    for name in required:
        st = stages.get(name)
        if not isinstance(st, dict) or st.get("status") != "complete":
            raise BundleError(f"{root}: stage {name!r} is not complete; rerun pomp-build-map to finish it")
    for name, st in stages.items():
        for out, rec in (st.get("outputs") or {}).items():
            if not output_matches(root, out, rec):
                raise BundleError(f"{root}: {out} is missing or differs from the manifest (stage {name!r}); rerun pomp-build-map")
    try:
        grid = LabelledGrid.load_npz(str(root / FILES["grid"]))
        graph = PoseGraph.load_npz(str(root / FILES["posegraph"]))
        vis = VisibilityCache.load_npz(str(root / FILES["visibility"]))
        T, intrinsics, names = load_cameras_npz(root / FILES["cameras"])
        config = read_json_file(root / FILES["config"], BundleError, "bundle's config")
    except (ValueError, OSError) as exc:
        raise BundleError(f"{root}: {exc}".splitlines()[0]) from None
    if vis.n_poses != graph.n_poses or T.shape[0] != graph.n_poses or names != graph.image_names:
        raise BundleError(f"{root}: pose graph, cameras and visibility disagree on the poses")
    if not np.array_equal(vis.candidate_cells, grid.candidate_cells):
        raise BundleError(f"{root}: visibility columns are not the grid's candidate cells")
    scene_warning = check_scene_files(manifest, root, graph.image_names) if check_scene else None
    if scene_warning is not None:
        if not allow_stale_scene:
            raise BundleError(scene_warning)
        warnings.warn(scene_warning, StaleSceneWarning, stacklevel=2)
    vinfo = stages["visibility"].get("info", {})
    recon = root / FILES["reconstruction"] if source == "rgbd" else None
    rrd = root / FILES["rrd"] if "rrd" in stages and (root / FILES["rrd"]).is_file() else None
    return MapBundle(
        path=root,
        manifest=manifest,
        source=str(source),
        scene_name=str(manifest.get("scene", {}).get("name", "")),
        scene_dir=Path(manifest.get("scene", {}).get("dir", "")),
        grid=grid,
        pose_graph=graph,
        visibility=vis,
        intrinsics=intrinsics,
        camera_poses=T,
        floor_z_m=float(manifest.get("floor_z_m", 0.0)),
        hfov_rad=float(vinfo.get("hfov_rad", 0.0)),
        visibility_range_m=tuple(float(v) for v in vinfo.get("range_m", (0.0, 0.0))),  # type: ignore[arg-type]
        reconstruction_path=recon,
        rrd_path=rrd,
        quality=manifest.get("quality"),
        config=config,
        scene_warning=scene_warning,
    )
