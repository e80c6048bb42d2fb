"""TSDF reconstruction of an AVD scene's RGB-D frames and its floor plane (Open3D tensor API).

Frames and units: world frame of `mapping.avd` (z up, metres). Each frame is integrated with
``extrinsic = inv(T_world_cam)`` (world → camera) into an Open3D ``VoxelBlockGrid`` holding
``tsdf``, ``weight`` and optionally ``color``; depth is AVD's uint16 z-depth in mm (``depth_scale = 1000``),
readings outside ``[depth_min_m, depth_max_m]`` dropped, flying pixels, the far side of depth
edges and speckle dropped first (`mapping.depth_filter`). The floor is the dominant horizontal plane
among horizontal surface points (vertex normal within ~25 degrees of vertical) well below the
camera plane (RANSAC, `segment_plane`).

A frame whose depth is missing, unreadable or empty is skipped and counted, never fatal; a build in
which no frame integrates is a `DataError`. Open3D threads are set with
``o3d.utility.set_max_threads`` (0.20 uses TBB; ``OMP_NUM_THREADS`` does nothing).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from mapping.avd import DEPTH_UNITS_PER_M, AvdScene
from mapping.build_config import ReconstructConfig
from mapping.depth_filter import filter_depth_mm
from common.prefetch import prefetched
from common.errors import DataError


@dataclass(frozen=True)
class Reconstruction:
    """A reconstructed scene.

    Attributes:
        vertices_m: float32 (V, 3) mesh vertices, world frame, metres.
        triangles: int32 (T, 3) vertex indices, wound so face normals point to free space.
        vertex_colours: uint8 (V, 3) RGB, or None when colour was not integrated.
        floor_z_m: world z of the fitted floor plane, metres.
        floor_source: ``ransac``; ``lowest-plane`` (found below a dominant higher plane, see
            `estimate_floor_z`); ``median`` (the plane found is not horizontal or has few inliers:
            median z of the floor points); or ``cameras`` (too few floor points, or a floor far
            from the cameras' nominal height: camera plane minus nominal height).
        frames_integrated: names of the frames integrated.
        skipped: frame name → reason, for frames not integrated.
    """

    vertices_m: np.ndarray
    triangles: np.ndarray
    vertex_colours: np.ndarray | None
    floor_z_m: float
    floor_source: str
    frames_integrated: tuple[str, ...]
    skipped: dict[str, str] = field(default_factory=dict)

    @property
    def skip_counts(self) -> dict[str, int]:
        return dict(Counter(self.skipped.values()))


def frame_fingerprint(scene: AvdScene, names: Iterable[str]) -> list[list]:
    """Cheap content fingerprint of the frame files: (name, depth size, depth mtime_ns, rgb size, rgb mtime_ns).

    Hashing every 1080p frame would cost seconds per build; size and mtime change whenever a file
    is rewritten, which is what the stage cache needs to notice.
    """
    out = []
    for n in names:
        row: list = [n]
        for p in (scene.depth_path(n), scene.rgb_path(n)):
            try:
                st = os.stat(p)
                row += [st.st_size, st.st_mtime_ns]
            except OSError:
                row += [-1, -1]
        out.append(row)
    return out


def frames_to_integrate(scene: AvdScene, cfg: ReconstructConfig) -> tuple[list[int], dict[str, str]]:
    """Indices of the frames to integrate and the frames excluded up front (name → reason)."""
    chosen, skipped = [], {}
    for i, im in enumerate(scene.images):
        if i % cfg.frame_stride:
            continue
        if not im.pose_from_colmap and not cfg.integrate_fallback_poses:
            skipped[im.name] = "no COLMAP pose (empty R/t)"
            continue
        chosen.append(i)
    return chosen, skipped


def camera_xy_m(scene: AvdScene, idx: list[int]) -> np.ndarray:
    """float64 (len(idx), 2) world x-y of the camera centres of the frames `idx`, metres."""
    return np.array([scene.images[i].T_world_cam[:2, 3] for i in idx]).reshape(-1, 2)


def preallocated_blocks(camera_xy: np.ndarray, cfg: ReconstructConfig) -> int:
    """Hash blocks the ``VoxelBlockGrid`` preallocates for frames taken from `camera_xy` (F, 2)
    world x-y, metres: ``block_count``, or (0) a count sized from the cameras' extent."""
    if cfg.block_count > 0:
        return cfg.block_count
    block_m = cfg.voxel_size_m * cfg.block_resolution
    xy = np.asarray(camera_xy, dtype=np.float64).reshape(-1, 2)
    lo, hi = xy.min(0) - cfg.depth_max_m, xy.max(0) + cfg.depth_max_m
    # Surfaces fill a thin shell of the scene volume; half of the bounding blocks is ample and the
    # grid grows by itself if a scene needs more.
    z_blocks = math.ceil((3.0 + 2 * cfg.sdf_trunc_m) / block_m) + 1
    area_blocks = np.prod(np.ceil((hi - lo) / block_m) + 1)
    return int(np.clip(0.5 * area_blocks * z_blocks, 2000, 40000))


def _block_count(scene: AvdScene, idx: list[int], cfg: ReconstructConfig) -> int:
    """`preallocated_blocks` of the frames `idx` (kept for benchmarks/build_map.py)."""
    return preallocated_blocks(camera_xy_m(scene, idx), cfg)


def read_frame(scene: AvdScene, name: str, cfg: ReconstructConfig, colour: bool) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """(uint16 (H, W) depth in mm, filtered and cut to ``[depth_min_m, depth_max_m]``; uint8 (H, W, 3)
    RGB or None without `colour`; "") of frame `name`, or (None, None, why it is skipped).

    Raw uint16 mm depth and uint8 colour go straight to Open3D (its fast path; converting 1080p
    frames to float in numpy costs as much as integrating them)."""
    import cv2

    raw, why = scene.read_depth_mm(name)
    if raw is None:
        return None, None, why
    raw[raw < np.uint16(min(65535, round(cfg.depth_min_m * DEPTH_UNITS_PER_M)))] = 0
    raw = filter_depth_mm(raw, float(scene.intrinsics.K[0, 0]), cfg)
    raw[raw > np.uint16(min(65535, round(cfg.depth_max_m * DEPTH_UNITS_PER_M)))] = 0  # Open3D ignores them too, but aborts on a frame with nothing nearer
    if not raw.any():
        return None, None, "depth empty (nothing within range)"
    if not colour:
        return raw, None, ""
    bgr = cv2.imread(str(scene.rgb_path(name)), cv2.IMREAD_COLOR)
    if bgr is None:
        return None, None, "colour missing or unreadable"
    if bgr.shape[:2] != raw.shape:
        return None, None, "colour size differs from depth"
    return raw, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), ""


def integrate(
    scene: AvdScene,
    cfg: ReconstructConfig,
    progress: Callable[[Iterable], Iterable] = lambda it: it,
):
    """Integrate the scene's frames into a ``VoxelBlockGrid``.

    Returns ``(vbg, integrated_names, skipped)`` with `skipped` mapping frame name → reason.
    """
    import open3d as o3d
    import open3d.core as o3c

    if cfg.threads > 0:
        o3d.utility.set_max_threads(cfg.threads)
    idx, skipped = frames_to_integrate(scene, cfg)
    if not idx:
        raise DataError(f"{scene.root}: no frame has a usable pose to integrate")
    colour = cfg.integrate_colour and scene.has_rgb
    names = ["tsdf", "weight"] + (["color"] if colour else [])
    dtypes = [o3c.float32, o3c.float32] + ([o3c.float32] if colour else [])
    channels = [[1], [1]] + ([[3]] if colour else [])
    vbg = o3d.t.geometry.VoxelBlockGrid(
        names, dtypes, channels, cfg.voxel_size_m, cfg.block_resolution, preallocated_blocks(camera_xy_m(scene, idx), cfg), o3c.Device("CPU:0")
    )
    intrinsic = o3c.Tensor(scene.intrinsics.K, o3c.float64)
    trunc_mult = cfg.sdf_trunc_m / cfg.voxel_size_m
    integrated = []
    frames = prefetched(lambda i: read_frame(scene, scene.images[i].name, cfg, colour), idx)
    for i, (raw, rgb, reason) in zip(idx, progress(frames)):
        im = scene.images[i]
        if reason:
            skipped[im.name] = reason
            continue
        extrinsic = o3c.Tensor(np.linalg.inv(im.T_world_cam), o3c.float64)
        depth_img = o3d.t.geometry.Image(o3c.Tensor(raw))
        try:
            coords = vbg.compute_unique_block_coordinates(depth_img, intrinsic, extrinsic, DEPTH_UNITS_PER_M, cfg.depth_max_m, trunc_mult)
        except RuntimeError as exc:
            # Open3D samples the frame with a stride to find blocks and aborts when a sparse frame
            # (a sliver of valid depth) touches none: nothing to integrate, not a failed build.
            if "No block is touched" not in str(exc):
                raise
            skipped[im.name] = "depth too sparse to integrate"
            continue
        if rgb is not None:
            colour_img = o3d.t.geometry.Image(o3c.Tensor(rgb))
            vbg.integrate(coords, depth_img, colour_img, intrinsic, intrinsic, extrinsic, DEPTH_UNITS_PER_M, cfg.depth_max_m, trunc_mult)
        else:
            vbg.integrate(coords, depth_img, intrinsic, extrinsic, DEPTH_UNITS_PER_M, cfg.depth_max_m, trunc_mult)
        integrated.append(im.name)
    if not integrated:
        counts = Counter(skipped.values())
        raise DataError(f"{scene.root}: no frame could be integrated ({dict(counts)})")
    return vbg, tuple(integrated), skipped


def extract_mesh(vbg, cfg: ReconstructConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(vertices float32 (V, 3), triangles int32 (T, 3), colours uint8 (V, 3) or None) of the TSDF."""
    mesh = vbg.extract_triangle_mesh(weight_threshold=cfg.weight_threshold)
    verts = mesh.vertex.positions.numpy().astype(np.float32)
    tris = mesh.triangle.indices.numpy().astype(np.int32)
    colours = None
    if "colors" in mesh.vertex:
        colours = np.clip(mesh.vertex.colors.numpy() * 255.0 + 0.5, 0, 255).astype(np.uint8)
    # Open3D lists vertices in its threaded hash map's order, which changes from run to run, and
    # writes a vertex on a block border once per block that reaches it, in either order. Sorted by
    # position (then colour), exact duplicates merged, and each triangle from its smallest index on
    # (winding kept) in sorted rows, zero-area ones dropped, the same frames give the same bytes and the floor's RANSAC
    # samples the same points.
    key = verts if colours is None else np.c_[verts, colours.astype(np.float32)]
    unique, inverse = np.unique(key, axis=0, return_inverse=True)
    tris = inverse.reshape(-1)[tris].astype(np.int32)
    tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])]  # a triangle on two copies of one point has no area
    tris = np.take_along_axis(tris, (np.argmin(tris, axis=1)[:, None] + np.arange(3)[None, :]) % 3, axis=1)
    tris = tris[np.lexsort(tris.T[::-1])]
    verts = np.ascontiguousarray(unique[:, :3], dtype=np.float32)
    return verts, tris, None if colours is None else unique[:, 3:].astype(np.uint8)


def orient_to_free_space(vertices_m: np.ndarray, triangles: np.ndarray, camera_plane_z_m: float) -> np.ndarray:
    """Triangles with their winding flipped if needed so that face normals point to free space.

    Marching cubes winds all faces alike, so one global sign suffices: horizontal faces below the
    cameras are tops (floor, tables) whose free side is up.
    """
    if len(triangles) == 0:
        return triangles
    t = vertices_m[triangles].astype(np.float64)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    horiz = np.abs(n[:, 2]) > 0.9 * np.maximum(area2, 1e-18)
    below = t[:, :, 2].mean(1) < camera_plane_z_m - 0.1
    score = float(np.sum(n[horiz & below, 2]))
    return triangles[:, [0, 2, 1]].copy() if score < 0 else triangles


def _fit_plane_z(pts: np.ndarray, cfg: ReconstructConfig) -> tuple[float, str]:
    """Median z of the RANSAC inliers of a plane through `pts` ("ransac"), or the points' median
    z when the plane is not horizontal or has few inliers ("median")."""
    import open3d as o3d

    o3d.utility.random.seed(0)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    plane, inliers = pcd.segment_plane(cfg.floor_ransac_distance_m, 3, 500)
    if abs(plane[2]) < 0.95 or len(inliers) < 100:
        return float(np.median(pts[:, 2])), "median"
    return float(np.median(pts[np.asarray(inliers), 2])), "ransac"


def _densest_level(z: np.ndarray, distance_m: float) -> float:
    """Median of the heights within `distance_m` of the densest ``2 * distance_m`` bin of `z` (a
    horizontal plane's height among scattered points, robust to the few off-plane ones)."""
    width = 2.0 * distance_m
    bins = np.floor((z - z.min()) / width).astype(np.int64)
    centre = z.min() + (np.argmax(np.bincount(bins)) + 0.5) * width
    return float(np.median(z[np.abs(z - centre) <= distance_m + 0.5 * width]))


def estimate_floor_z(
    vertices_m: np.ndarray, triangles: np.ndarray, camera_plane_z_m: float, fallback_z_m: float, cfg: ReconstructConfig
) -> tuple[float, str]:
    """World z of the floor and how it was found (see `Reconstruction.floor_source`).

    A RANSAC plane through the horizontal-facing vertices at least ``floor_search_below_camera_m``
    below the camera plane; while `floor_min_points` or more of those vertices lie
    ``floor_lower_margin_m`` below the plane found (the dominant plane was a sofa seat or a low
    table, the floor itself sparse, e.g. glossy), the floor is the densest level among them
    ("lowest-plane").
    A floor farther than ``floor_max_prior_offset_m`` from `fallback_z_m` (the camera plane minus
    the nominal camera height) is not believed, nor is one from fewer than 200 vertices: then
    `fallback_z_m` ("cameras")."""
    import open3d as o3d

    if len(triangles) == 0:
        return float(fallback_z_m), "cameras"
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices_m.astype(np.float64)), o3d.utility.Vector3iVector(triangles))
    mesh.compute_vertex_normals()
    normals = np.asarray(mesh.vertex_normals)
    z = vertices_m[:, 2]
    sel = (np.abs(normals[:, 2]) > 0.9) & (z < camera_plane_z_m - cfg.floor_search_below_camera_m)
    pts = vertices_m[sel].astype(np.float64)
    if len(pts) < 200:
        return float(fallback_z_m), "cameras"
    floor_z, source = _fit_plane_z(pts, cfg)
    for _ in range(5):
        lower = pts[pts[:, 2] < floor_z - cfg.floor_lower_margin_m, 2]
        if len(lower) < max(cfg.floor_min_points, 3):
            break
        floor_z, source = _densest_level(lower, cfg.floor_ransac_distance_m), "lowest-plane"
    if abs(floor_z - fallback_z_m) > cfg.floor_max_prior_offset_m:
        return float(fallback_z_m), "cameras"
    return floor_z, source


def reconstruct(
    scene: AvdScene,
    cfg: ReconstructConfig,
    progress: Callable[[Iterable], Iterable] = lambda it: it,
) -> Reconstruction:
    """Integrate all frames, extract the mesh, fit the floor."""
    vbg, integrated, skipped = integrate(scene, cfg, progress)
    verts, tris, colours = extract_mesh(vbg, cfg)
    del vbg
    tris = orient_to_free_space(verts, tris, scene.camera_plane_z_m)
    floor_z, source = estimate_floor_z(verts, tris, scene.camera_plane_z_m, scene.floor_z_m, cfg)
    return Reconstruction(verts, tris, colours, floor_z, source, integrated, skipped)


@contextlib.contextmanager
def _c_stderr_silenced() -> Iterator[None]:
    """File descriptor 2 on /dev/null for the block (what C libraries print there is dropped)."""
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def save_mesh_ply(path: str | Path, rec: Reconstruction) -> None:
    """Write the mesh as binary PLY to `path` (not atomic: callers write a temp name and rename),
    checked: Open3D reports success on a short write (a full disk, a file-size limit), so the file
    is read back and its vertex and triangle counts compared; OSError if they differ."""
    import errno

    import open3d as o3d

    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(rec.vertices_m)
    mesh.triangle.indices = o3d.core.Tensor(rec.triangles)
    if rec.vertex_colours is not None:
        mesh.vertex.colors = o3d.core.Tensor(rec.vertex_colours.astype(np.float32) / 255.0)
    # On a short write RPly prints a line per element to the C stderr and Open3D warns: the failure
    # is reported once, by the read-back check below.
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error), _c_stderr_silenced():
        if not o3d.t.io.write_triangle_mesh(str(path), mesh, write_ascii=False, compressed=False, print_progress=False):
            raise OSError(errno.EIO, "Open3D could not write the mesh", str(path))
        size = Path(path).stat().st_size if Path(path).is_file() else 0
        v, t, _ = load_mesh_ply(path) if size > 0 else (np.zeros((0, 3)), np.zeros((0, 3)), None)
    if size == 0 or len(v) != len(rec.vertices_m) or len(t) != len(rec.triangles):
        raise OSError(errno.EIO, f"the mesh written is short ({len(v)} of {len(rec.vertices_m)} vertices, {len(t)} of {len(rec.triangles)} "
                      f"triangles read back from {size} bytes): disk full or a file-size limit", str(path))


def load_mesh_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(vertices float32 (V, 3), triangles int32 (T, 3), colours uint8 (V, 3) or None) of a PLY."""
    import open3d as o3d

    mesh = o3d.t.io.read_triangle_mesh(str(path))
    verts = mesh.vertex.positions.numpy().astype(np.float32) if "positions" in mesh.vertex else np.zeros((0, 3), np.float32)
    tris = mesh.triangle.indices.numpy().astype(np.int32) if "indices" in mesh.triangle else np.zeros((0, 3), np.int32)
    colours = None
    if "colors" in mesh.vertex:
        c = mesh.vertex.colors.numpy()
        colours = (np.clip(c * 255.0 + 0.5, 0, 255) if c.dtype.kind == "f" else c).astype(np.uint8)
    return verts, tris, colours
