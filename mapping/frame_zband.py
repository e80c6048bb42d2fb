"""One depth frame sliced by `pomp-build-map`'s z-band rules (`mapping.slice`), for the online map.

`frame_mesh` turns a depth frame into a small mesh in the world frame: the valid pixels (every
`stride`-th row and column) back-projected through the pinhole intrinsics and `T_world_cam`, two
triangles per pixel quad whose three depths agree within `max_depth_ratio` (a larger jump is a
depth edge between two surfaces, not a surface), wound so their normals face the camera (the free
side, as `mapping.slice.rasterise_triangles` expects).

`slice_frame` cuts that mesh with the same functions and `SliceConfig` keys as a bundle's slice
stage (`mapping.slice.slice_reconstruction`):

- OCCLUSION: `band_triangles` clipped to ``floor_z + band_m``, `rasterise_triangles` with
  `min_points_per_cell` and `surface_offset_m`;
- observed: `observed_extent` of the frame's vertices (any height) with `observed_close_cells`;
- open floor (the one addition, `floor_and_raised`): cells the frame's surfaces touch only at floor
  height (within `FLOOR_TOLERANCE_M`) and nowhere from there up to the band's top (skirts bridging
  depth edges count by their vertices only). The whole-scene
  slice marks EMPTY only the footprint of the positions stood on, and leaves every other seen floor
  cell CANDIDATE, which is harmless when every position is known; online, the floor seen beyond
  the known positions would stay CANDIDATE (furniture to the planner and the walking-distance map
  of `docking.frontier`: on the medium preset 530-760 cells of the bundle's EMPTY cells per episode),
  so the online map counts open floor as EMPTY too.

What the whole-scene slice adds — EMPTY from the footprint of positions stood on, CANDIDATE for
the observed cells that are neither, the solids' unseen insides — needs every frame or every pose,
so the online map (`mapping.online_map.OnlineMap`) applies it to what it has accumulated.

Frames and units: depth in metres (z-depth, 0 or non-finite where missing), world frame z up,
metres; `T_world_cam` (4, 4) maps camera-frame points (OpenCV: x right, y down, z forward) to world.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mapping.build_config import SliceConfig
from mapping.grid import GridSpec
from mapping.intrinsics import CameraIntrinsics
from mapping.slice import band_triangles, observed_extent, rasterise_triangles

#: Neighbouring depths within this ratio belong to one surface (a larger jump is a depth edge).
MAX_DEPTH_RATIO = 1.1


def frame_mesh(
    depth_m: np.ndarray,
    T_world_cam: np.ndarray,
    intrinsics: CameraIntrinsics,
    depth_range_m: tuple[float, float],
    stride: int = 2,
    max_depth_ratio: float = MAX_DEPTH_RATIO,
) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) world metres, triangles (T, 3) int64) of one depth frame (see the module).

    Depths outside `depth_range_m` (metres) are dropped. A depth frame of another size than the
    intrinsics' (same aspect) is read with the intrinsics scaled to it.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    h, w = depth.shape
    if (w, h) != (intrinsics.width, intrinsics.height):
        intrinsics = intrinsics.scaled_to(w, h, convention="proportional")
    z = depth[::stride, ::stride]
    rr, cc = np.meshgrid(np.arange(0, h, stride), np.arange(0, w, stride), indexing="ij")
    valid = np.isfinite(z) & (z >= depth_range_m[0]) & (z <= depth_range_m[1])
    cam = intrinsics.back_project(cc, rr, z).reshape(-1, 3)
    T = np.asarray(T_world_cam, dtype=np.float64)
    world = np.where(valid.reshape(-1, 1), cam, 0.0) @ T[:3, :3].T + T[:3, 3]
    idx = np.arange(z.size).reshape(z.shape)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    tris = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    zf, vf = z.reshape(-1), valid.reshape(-1)
    ok = vf[tris].all(1)
    tz = np.where(vf[tris], zf[tris], 1.0)
    ok &= tz.max(1) <= max_depth_ratio * tz.min(1)
    tris = tris[ok]
    if tris.size:
        # normals toward the camera: the free side of each surface
        t = world[tris]
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        flip = np.einsum("ij,ij->i", n, T[:3, 3][None, :] - t.mean(1)) < 0
        tris[flip] = tris[flip][:, [0, 2, 1]]
    used = np.unique(tris.reshape(-1))
    remap = np.full(z.size, -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return world[used], remap[tris].astype(np.int64)


#: Surfaces within this of the floor height are floor (depth noise, a rug), metres.
FLOOR_TOLERANCE_M = 0.1


def floor_and_raised(vertices_m: np.ndarray, triangles: np.ndarray, floor_z_m: float, top_z_m: float, spec: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """(floor, raised): bool (rows, cols) cells where the mesh shows the floor (``floor_z_m`` ±
    `FLOOR_TOLERANCE_M`), and where it shows anything between there and `top_z_m` (world metres).
    Open floor is ``floor & ~raised`` over every frame: floor seen with nothing on it.

    Triangles wholly at floor height, or wholly raised, are rasterised; a triangle with vertices of
    both kinds counts by its vertices only: at a few metres the mesh bridges a piece of furniture's
    edge to the floor behind it (depths within `MAX_DEPTH_RATIO`), and rasterised, that skirt
    would mark the free floor behind the furniture raised.
    """
    v = np.asarray(vertices_m, dtype=np.float64)
    z = v[:, 2] - floor_z_m
    at_floor = np.abs(z) <= FLOOR_TOLERANCE_M
    up = (z > FLOOR_TOLERANCE_M) & (z <= top_z_m - floor_z_m)
    t = np.asarray(triangles, dtype=np.int64)
    out = []
    for kind in (at_floor, up):
        cells = rasterise_triangles(v, t[kind[t].all(1)], spec)
        rc = spec.world_to_cell(v[kind, :2])
        cells.ravel()[spec.flat_index(rc[spec.contains(rc)])] = True
        out.append(cells)
    return out[0], out[1]


def slice_frame(
    vertices_m: np.ndarray, triangles: np.ndarray, floor_z_m: float, spec: GridSpec, cfg: SliceConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(occlusion, observed, floor, raised): bool (rows, cols) masks of one frame's mesh on the
    grid `spec` (see the module; `floor_and_raised`, up to the band's top)."""
    z_lo, z_hi = floor_z_m + cfg.band_m[0], floor_z_m + cfg.band_m[1]
    bv, bt = band_triangles(vertices_m, triangles, z_lo, z_hi)
    occ = rasterise_triangles(bv, bt, spec, cfg.min_points_per_cell, cfg.surface_offset_m)
    if len(vertices_m) == 0:
        return occ, occ.copy(), occ.copy(), occ.copy()
    observed = observed_extent(np.asarray(vertices_m, dtype=np.float64), spec, cfg.observed_close_cells) | occ
    return (occ, observed, *floor_and_raised(vertices_m, triangles, floor_z_m, z_hi, spec))


#: Every this many depth pixels (in rows and columns) become a mesh vertex: 320x180 frames give
#: ~6 500 triangles, ~20 ms a frame; every second pixel costs ~4 times that for the same labels
#: within a cell or two.
FRAME_STRIDE = 4


def frame_slicer(bundle, depth_of: Callable[[str], np.ndarray | None]) -> Callable[[int], tuple[np.ndarray, ...]]:
    """pose → `slice_frame`'s masks of its depth frame, with the bundle's own build settings: its
    slice config, floor, and the reconstruction's depth range (`mapping.bundle.MapBundle`;
    `depth_of`: image name → depth metres or None). A pose without a depth frame observes nothing."""
    from mapping.build_config import ReconstructConfig
    from common.config import from_dict

    cfg = from_dict(SliceConfig, bundle.config.get("slice", {}), "slice.")
    rec = from_dict(ReconstructConfig, bundle.config.get("reconstruct", {}), "reconstruct.")
    spec, names = bundle.grid.spec, bundle.pose_graph.image_names

    def masks(pose: int) -> tuple[np.ndarray, ...]:
        depth = depth_of(names[pose])
        if depth is None:
            nothing = np.zeros(spec.shape, dtype=bool)
            return nothing, nothing.copy(), nothing.copy(), nothing.copy()
        v, t = frame_mesh(depth, bundle.camera_poses[pose], bundle.intrinsics, (rec.depth_min_m, rec.depth_max_m), FRAME_STRIDE)
        return slice_frame(v, t, bundle.floor_z_m, spec, cfg)

    return masks
