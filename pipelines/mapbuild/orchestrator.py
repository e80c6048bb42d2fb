"""Orchestration of `pomp-build-map`: AVD scene → map bundle, stage by stage, through the stage cache.

Stages, in order (one module each in `pipelines.mapbuild`; each records its resolved config and
hash, input hashes, outputs, seconds and info in the manifest):

0. ``refine``      source ``rgbd`` (``refine.enabled``): RGB-D frames + scene poses → refined_poses.npz
1. ``ingest``      scene files (+ refined_poses.npz) → posegraph.npz, cameras.npz
2. ``reconstruct`` RGB-D frames → reconstruction.ply + floor (source ``rgbd`` only)
3. ``slice``       reconstruction (or pose graph) → grid.npz
4. ``visibility``  grid + poses → visibility.npz
5. ``quality``     synthetic scenes only: metrics against ``ground_truth/`` (no files)
6. ``rrd``         build.rrd (unless ``rrd=False``)

This module reads the scene, resolves the source, checks the memory the stages would allocate
against the budget (`pipelines.mapbuild.budget`) before anything is written, wires each stage's
inputs from the outputs of the stages before it, drops the stages that do not apply, and finally
writes ``config.json`` and marks the manifest complete (neither is rewritten when unchanged).
What is skipped and when is `pipelines.mapbuild.cache`'s.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from pathlib import Path
from typing import Any

from mapping.avd import AvdScene, load_scene
from mapping.avd_files import metadata_files
from mapping.build_config import BuildConfig
from mapping.bundle import FILES, SCHEMA_VERSION, MapBundle, file_record, load_bundle, read_manifest, scene_file_stats, scene_frame_records
from common.config import to_dict
from common.prefetch import import_ahead
from common.errors import BundleError, DataError
from mapping.grid import LABEL_MEANINGS
from mapping.memory import memory_budget_bytes
from mapping.posegraph import PoseGraph
from pipelines.mapbuild.stages import ingest, quality, reconstruct, refine, visibility
from pipelines.mapbuild.stages import rrd as rrd_stage  # `rrd` is build_map's flag
from pipelines.mapbuild.stages import slice as slice_stage  # not the builtin
from pipelines.mapbuild.budget import check_build_memory
from pipelines.mapbuild.cache import StageCache, StageResult
from pipelines.mapbuild.progress import Progress, no_progress, tqdm_progress

SOURCES = ("auto", "rgbd", "posegraph")
#: Imported while the reconstruct stage integrates (`common.prefetch.import_ahead`): the slice
#: stage's trimesh and the visibility stage's torch, ~5 s of imports on these machines.
LATER_STAGE_LIBRARIES = ("trimesh", "torch")

@dataclasses.dataclass
class BuildReport:
    """What one `build_map` call did."""

    bundle: MapBundle
    stages: list[StageResult]
    warnings: list[str]
    written: bool = True
    """Whether the build wrote anything into the bundle directory (False: it was up to date)."""

    def table(self) -> str:
        lines = [f"{'stage':<12} {'status':<8} {'seconds':>8}"]
        for s in self.stages:
            lines.append(f"{s.name:<12} {'skipped' if s.skipped else 'ran':<8} {s.seconds:>8.2f}")
        return "\n".join(lines)


def default_bundle_dir(scene_dir: str | Path) -> Path:
    """``bundles/<scene name>`` under the current directory."""
    return Path("bundles") / Path(scene_dir).resolve().name


def resolve_source(scene: AvdScene, source: str) -> str:
    if source not in SOURCES:
        raise DataError(f"source {source!r} is not one of {list(SOURCES)}")
    if source == "auto":
        return "rgbd" if scene.has_depth else "posegraph"
    if source == "rgbd" and not scene.has_depth:
        raise DataError(f"{scene.root}: no depth images (high_res_depth/*.png); use --source posegraph")
    return source


def _manifest_header(scene: AvdScene, scene_dir: Path, source: str, files: dict[str, dict[str, int]],
                     frames: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The manifest's keys that describe the bundle as a whole, known before any stage runs;
    `files` is `scene_file_stats` of the scene's metadata files and `frames` the records of its
    frames (`scene_frame_records`), both compared by `mapping.bundle.check_scene_files`."""
    return {
        "schema_version": SCHEMA_VERSION,
        "scene": {
            "name": scene.name,
            "dir": str(scene_dir.resolve()),
            "n_images": len(scene.images),
            "intrinsics_source": scene.intrinsics_source,
            "files": files,
            "frames": frames,
        },
        "source": source,
        "source_note": "grid from the pose graph alone: free space around the viewpoints, a candidate band, the rest occluding; no reconstruction"
        if source == "posegraph"
        else "grid from a TSDF reconstruction of the RGB-D frames",
        "conventions": {
            "world_frame": "z up, metres; AVD's frame scaled to metres and levelled (mapping.avd)",
            "camera_frame": "OpenCV: x right, y down, z forward; T_world_cam maps camera to world",
            "grid": "cell (row, col) covers x in [ox + col*s, ox + (col+1)*s), y in [oy + row*s, ...); rows along +y; flat index row*cols + col",
            "visibility": "CSR rows = poses (posegraph order), columns = CANDIDATE cells' flat indices ascending",
            "heading": "yaw of the optical axis, radians CCW from +x",
        },
        "units": {"length": "m", "angle": "rad", "time": "s", "depth_png": "mm"},
        "label_meanings": LABEL_MEANINGS,
    }


def _previous_frames(out_dir: Path, scene_dir: Path) -> dict[str, Any] | None:
    """The frame records of the bundle already in `out_dir` when it was built from this scene
    folder (their hashes are reused for frames whose size and mtime are unchanged), else None."""
    try:
        old = read_manifest(out_dir) if out_dir.is_dir() else None
    except BundleError:
        return None  # StageCache.prepare reports it
    scene = (old or {}).get("scene") or {}
    if scene.get("dir") != str(scene_dir.resolve()) or not isinstance(scene.get("frames"), dict):
        return None
    return scene["frames"]


def build_map(
    scene_dir: str | Path,
    bundle_dir: str | Path | None = None,
    config: BuildConfig = BuildConfig(),
    source: str = "auto",
    force: bool = False,
    rrd: bool = True,
    progress: bool | Progress = False,
    memory_budget_gib: float | None = None,
) -> BuildReport:
    """Build (or finish, or refresh) the map bundle of an AVD scene. Returns the bundle, read back
    with `load_bundle`, the per-stage timings and the counted warnings.

    Before anything is written, the memory the stages would allocate is estimated against the
    budget (`memory_budget_gib`, else ``POMP_MEMORY_BUDGET_GB``, else half the machine's memory;
    `mapping.memory`): a setting that would not fit is a one-line ConfigError naming it. A bundle
    that is up to date is left untouched (nothing is written); a failed build that created the
    bundle directory removes it unless a stage worth keeping completed (`StageCache.abandon`).
    """
    prog: Progress = tqdm_progress if progress is True else (progress or no_progress)  # type: ignore[assignment]
    scene_dir = Path(scene_dir)
    out_dir = Path(bundle_dir) if bundle_dir is not None else default_bundle_dir(scene_dir)
    t_read = time.perf_counter()
    scene = load_scene(scene_dir)
    src = resolve_source(scene, source)
    read_seconds = time.perf_counter() - t_read
    graph = scene.pose_graph()
    truth = quality.truth_path(scene.root)
    check_build_memory(scene, graph, config, src, truth is not None, memory_budget_bytes(memory_budget_gib))
    warnings: list[str] = []
    n_fallback = ingest.images_without_colmap_pose(scene)
    if n_fallback:
        warnings.append(f"{n_fallback} images have empty R/t: their poses come from world_pos/direction (level camera)")

    cache = StageCache(out_dir, force)
    try:
        # Sizes and mtimes before the ingest stage hashes the files (see mapping.bundle.scene_file_stats).
        files = scene_file_stats(metadata_files(scene.root))
        frames = scene_frame_records(scene.root, graph.image_names, _previous_frames(out_dir, scene_dir))
        cache.prepare(_manifest_header(scene, scene_dir, src, files, frames))
        try:
            _run_stages(cache, scene, graph, config, src, rrd, prog, read_seconds, truth, warnings)
            cache.manifest["warnings"] = warnings
            _finish(cache, config)
        except BaseException:
            cache.abandon()
            raise
        return BuildReport(load_bundle(out_dir), cache.results, warnings, cache.wrote)
    finally:
        cache.release()  # the bundle directory's lock: one build at a time


def _run_stages(
    cache: StageCache, scene: AvdScene, graph: PoseGraph, config: BuildConfig, src: str, rrd: bool, prog: Progress,
    read_seconds: float, truth: Path | None, warnings: list[str],
) -> None:
    """Every stage of the build in order, through the cache; appends the stages' warnings."""
    sha = cache.output_sha
    refined_sha = None
    if src == "rgbd" and config.refine.enabled:
        cache.run(refine, config.refine, refine.RefineInputs(scene, graph))
        refined_sha = sha(FILES["refined_poses"])
        # Ingest writes, and every later stage sees, the refine stage's poses (the scene's when
        # refinement was not applied).
        from mapping.pose_refine import graph_with_poses, scene_with_poses

        T = refine.load_refined_poses(cache.dir / FILES["refined_poses"], graph.image_names)
        scene, graph = scene_with_poses(scene, T), graph_with_poses(graph, T)
    else:
        cache.drop(refine)
    cache.run(ingest, ingest.IngestConfig(), ingest.IngestInputs(scene, graph, read_seconds, refined_sha))
    cache.results[-1].seconds += read_seconds  # the scene was read before the cache could skip ingest

    floor_z, recon, imports = scene.floor_z_m, None, None
    if src == "rgbd":
        recon, imports = _reconstruct(cache, scene, graph, config, rrd, prog, warnings)
        floor_z = recon.floor_z_m
    else:
        cache.drop(reconstruct)
    cache.manifest["floor_z_m"] = floor_z

    slice_config = config.slice if src == "rgbd" else config.posegraph_slice
    cache.run(slice_stage, slice_config, slice_stage.SliceInputs(graph.position_xy_m, sha(FILES["posegraph"]), recon))

    camera_hfov = scene.intrinsics.horizontal_fov_rad
    vis_inputs = visibility.VisibilityInputs(graph, camera_hfov, sha(FILES["grid"]), sha(FILES["posegraph"]))
    cache.run(visibility, config.visibility, vis_inputs)

    if truth is not None:
        hfov = visibility.resolved_hfov_rad(config.visibility, camera_hfov)
        q_inputs = quality.QualityInputs(truth, hfov, sha(FILES["grid"]), sha(FILES["visibility"]))
        cache.manifest["quality"] = cache.run(quality, quality.QualityConfig(config.slice, config.visibility), q_inputs)["info"]
    else:
        cache.drop(quality)
        cache.manifest.pop("quality", None)

    if rrd:
        rrd_inputs = rrd_stage.RrdInputs(
            scene,
            posegraph_sha=sha(FILES["posegraph"]),
            cameras_sha=sha(FILES["cameras"]),
            grid_sha=sha(FILES["grid"]),
            visibility_sha=sha(FILES["visibility"]),
            reconstruction_sha=recon.sha256 if recon is not None else None,
        )
        cache.run(rrd_stage, config.rrd, rrd_inputs)
    else:
        cache.drop(rrd_stage)
    if imports is not None:
        imports.join()  # long done: no import left running at interpreter exit


def _reconstruct(
    cache: StageCache, scene: AvdScene, graph: PoseGraph, config: BuildConfig, rrd: bool, prog: Progress, warnings: list[str]
) -> tuple[slice_stage.ReconstructionRef, threading.Thread | None]:
    """The reconstruct stage through the cache (its skip warning appended to `warnings`), and the
    thread importing the later stages' libraries while it integrates (None when it was cached)."""
    inputs = reconstruct.ReconstructInputs(scene, graph.image_names, cache.output_sha(FILES["cameras"]), prog)
    imports = None
    if not cache.is_current(reconstruct, config.reconstruct, inputs):
        imports = import_ahead(LATER_STAGE_LIBRARIES + (("rerun",) if rrd else ()))
    info = cache.run(reconstruct, config.reconstruct, inputs)["info"]
    if (w := reconstruct.skip_warning(info)) is not None:
        warnings.append(w)
    return slice_stage.ReconstructionRef(cache.output_sha(FILES["reconstruction"]), float(info["floor_z_m"])), imports


def _finish(cache: StageCache, config: BuildConfig) -> None:
    """Write ``config.json`` (the whole resolved config) unless it holds exactly that already, and
    mark the manifest complete (saved only if it changed)."""
    cache.write_file(FILES["config"], json.dumps(to_dict(config), indent=2, sort_keys=True) + "\n")
    cache.manifest["config_file"] = {"name": FILES["config"], **file_record(cache.dir / FILES["config"])}
    cache.finish()
