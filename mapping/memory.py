"""What a map build would allocate, estimated before anything is allocated, and the budget it must fit.

The bounds in `mapping.build_config` keep every setting physical; this module catches the
combinations that are still too big for the machine (5 mm voxels over a large house, 1 cm cells
with a 20 m visibility range), before a stage starts, with a one-line `ConfigError` naming the key:

    reconstruct.voxel_size_m=0.005 would need ~12 GiB of voxel blocks (budget 11.7 GiB); raise it or set POMP_MEMORY_BUDGET_GB

The budget is ``POMP_MEMORY_BUDGET_GB`` (GiB, 2**30 bytes) when set, else `DEFAULT_BUDGET_FRACTION`
of the machine's memory (``MemTotal`` of /proc/meminfo, or the cgroup limit where lower).

The estimates are orders of magnitude (measured against Open3D on the tiny and easy synthetic
scenes: within 0.9-2.6x of the blocks it allocates, 1.0-1.3x of the peak memory at 1-3 cm voxels):

- **voxel blocks** (Open3D ``VoxelBlockGrid``): it preallocates `preallocated_blocks` blocks of
  ``block_resolution**3`` voxels (tsdf + weight float32, colour 3 x float32: ~80 KiB a block at
  16) and doubles its table (old and new alive at once) when a scene needs more. The blocks
  needed are those near a surface: the surface of the box the scene's surfaces lie in
  (`seen_box`: what a few subsampled depth frames see, else the cameras' x-y extent grown by
  ``depth_max_m``, 3 m high) times the block layers ``sdf_trunc_m`` spans; mesh extraction adds
  ~16 bytes per voxel of those blocks.
- **grid cells**: ~96 bytes a cell of the slice stage's working arrays, the grid covering that
  box (rgbd) or the viewpoints grown by the footprint and the candidate band (posegraph).
- **render buffers** of a synthetic scene (`render_estimate`, checked by `pomp-make-scene` before
  it renders): the rays of one position's views, rendered in one batch, at ~200 bytes a ray.
- **visibility tensors** (`mapping.line_of_sight`): a line-of-sight chunk holds
  ``max(chunk_elements, one position's candidates in range x 2 x grid lines)`` elements at ~64
  bytes each (measured: 40-50), plus the positions x candidates range mask and the output; every
  cell is taken as a candidate (an upper bound).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapping.avd import DEPTH_UNITS_PER_M, AvdScene
from mapping.build_config import ReconstructConfig, VisibilityConfig
from common.errors import ConfigError

GIB = float(1 << 30)
#: Environment variable holding the memory budget of a build, GiB.
BUDGET_ENV = "POMP_MEMORY_BUDGET_GB"
#: Share of the machine's memory a build may plan to use when `BUDGET_ENV` is not set.
DEFAULT_BUDGET_FRACTION = 0.5
#: Assumed when the machine's memory cannot be read, bytes.
FALLBACK_MACHINE_BYTES = 8 * GIB
#: Height of the box whose surface the voxel-block estimate counts, metres (a storey).
ROOM_HEIGHT_M = 3.0
#: Bytes per element of a visibility line-of-sight chunk (measured 40-50 on CPU).
VISIBILITY_BYTES_PER_ELEMENT = 64
#: Bytes per grid cell of the slice stage's working arrays.
GRID_BYTES_PER_CELL = 96
#: Bytes per voxel of the blocks mesh extraction walks.
EXTRACTION_BYTES_PER_VOXEL = 16


@dataclass(frozen=True)
class MemoryEstimate:
    """What one part of a build would allocate."""

    setting: str
    """The config key(s) that drive it, with their values, e.g. ``reconstruct.voxel_size_m=0.005``."""
    what: str
    """What is allocated, e.g. ``voxel blocks``."""
    bytes: float
    """Estimated peak, bytes."""
    advice: str
    """What to do with the setting to need less: ``raise it`` or ``lower it``."""


# ---------------------------------------------------------------------------------------------
# The budget.


def _meminfo_total(path: str = "/proc/meminfo") -> float | None:
    try:
        for line in Path(path).read_text().splitlines():
            if line.startswith("MemTotal:"):
                return float(line.split()[1]) * 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_limit() -> float | None:
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(path).read_text().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < (1 << 60):
            return float(text)
    return None


def machine_memory_bytes() -> float | None:
    """The memory this process may use: MemTotal, or the cgroup limit where lower; None if unknown."""
    total = _meminfo_total()
    if total is None:
        try:
            total = float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
        except (ValueError, OSError, AttributeError):
            total = None
    limit = _cgroup_limit()
    if limit is not None and (total is None or limit < total):
        total = limit
    return total


def memory_budget_bytes(budget_gib: float | None = None) -> float:
    """The build's memory budget, bytes: `budget_gib`, else ``POMP_MEMORY_BUDGET_GB``, else
    `DEFAULT_BUDGET_FRACTION` of `machine_memory_bytes` (8 GiB assumed when unknown)."""
    source = "the memory budget"
    if budget_gib is None and os.environ.get(BUDGET_ENV, "").strip():
        raw = os.environ[BUDGET_ENV].strip()
        source = f"{BUDGET_ENV}={raw!r}"
        try:
            budget_gib = float(raw)
        except ValueError:
            raise ConfigError(f"{source} is not a number of GiB") from None
    if budget_gib is not None:
        if not (math.isfinite(budget_gib) and budget_gib > 0):
            raise ConfigError(f"{source} must be a positive number of GiB, got {budget_gib!r}")
        return float(budget_gib) * GIB
    return DEFAULT_BUDGET_FRACTION * (machine_memory_bytes() or FALLBACK_MACHINE_BYTES)


def check_within_budget(estimates: list[MemoryEstimate], budget_bytes: float) -> None:
    """ConfigError (one line, naming the setting) for the first estimate above `budget_bytes`."""
    for e in estimates:
        if not e.bytes <= budget_bytes:
            raise ConfigError(
                f"{e.setting} would need ~{e.bytes / GIB:.3g} GiB of {e.what} (budget {budget_bytes / GIB:.3g} GiB); "
                f"{e.advice} or set {BUDGET_ENV}"
            )


# ---------------------------------------------------------------------------------------------
# The estimates.


@dataclass(frozen=True)
class SceneBox:
    """The axis-aligned box a scene's surfaces lie in (world frame, metres)."""

    lo_xy_m: tuple[float, float]
    hi_xy_m: tuple[float, float]
    height_m: float
    """Vertical extent of the surfaces, metres."""

    @property
    def size_xy_m(self) -> tuple[float, float]:
        return (self.hi_xy_m[0] - self.lo_xy_m[0], self.hi_xy_m[1] - self.lo_xy_m[1])


def camera_box(camera_xy_m: np.ndarray, reach_m: float, height_m: float = ROOM_HEIGHT_M) -> SceneBox:
    """The cameras' x-y bounding box grown by `reach_m` on every side, `height_m` high."""
    xy = np.asarray(camera_xy_m, dtype=np.float64).reshape(-1, 2)
    lo, hi = xy.min(0) - reach_m, xy.max(0) + reach_m
    return SceneBox((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])), float(height_m))


def seen_box(scene: AvdScene, idx: list[int], depth_range_m: tuple[float, float], max_frames: int = 32, stride: int = 8) -> SceneBox | None:
    """The box of what up to `max_frames` of the frames `idx` (evenly spread) see within
    `depth_range_m`, from every `stride`-th depth pixel, joined with the camera centres; None when
    no sampled depth frame is readable. Reads ~32 small depth images: a fraction of a second."""
    if not idx:
        return None
    k = scene.intrinsics
    pick = sorted({idx[int(j)] for j in np.linspace(0, len(idx) - 1, min(max_frames, len(idx))).round()})
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    seen = False
    for i in pick:
        im = scene.images[i]
        raw, _ = scene.read_depth_mm(im.name)
        if raw is None:
            continue
        v, u = np.mgrid[0 : k.height : stride, 0 : k.width : stride]
        z = raw[::stride, ::stride].astype(np.float64) / DEPTH_UNITS_PER_M
        ok = (z >= depth_range_m[0]) & (z <= depth_range_m[1]) & (z > 0)
        if not ok.any():
            continue
        z, u, v = z[ok], u[ok] + 0.5, v[ok] + 0.5
        cam = k.back_project(u, v, z)
        world = cam @ im.T_world_cam[:3, :3].T + im.T_world_cam[:3, 3]
        lo, hi = np.minimum(lo, world.min(0)), np.maximum(hi, world.max(0))
        seen = True
    if not seen:
        return None
    cams = np.array([scene.images[i].T_world_cam[:3, 3] for i in idx])
    lo, hi = np.minimum(lo, cams.min(0)), np.maximum(hi, cams.max(0))
    return SceneBox((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])), float(hi[2] - lo[2]))


def reconstruct_estimate(cfg: ReconstructConfig, camera_xy_m: np.ndarray, colour: bool, box: SceneBox | None = None) -> MemoryEstimate:
    """The ``VoxelBlockGrid`` and mesh extraction of frames taken from `camera_xy_m` (F, 2),
    metres, whose surfaces lie in `box` (default: the cameras' box grown by ``depth_max_m``)."""
    from mapping.reconstruct import preallocated_blocks

    res = cfg.block_resolution
    block_m = cfg.voxel_size_m * res
    voxels = float(res) ** 3
    per_block = voxels * (8 + (12 if colour else 0)) + 64  # tsdf, weight (, colour) float32 + hash entry
    prealloc = float(preallocated_blocks(camera_xy_m, cfg))
    box = box or camera_box(camera_xy_m, cfg.depth_max_m)
    lx, ly = (s + 2 * cfg.sdf_trunc_m for s in box.size_xy_m)
    h = box.height_m + 2 * cfg.sdf_trunc_m
    surface_m2 = 2 * lx * ly + 2 * (lx + ly) * h
    layers = math.ceil(cfg.sdf_trunc_m / block_m) + 1  # calibrated: 0.9-2.6x Open3D's active blocks
    volume_blocks = math.ceil(lx / block_m) * math.ceil(ly / block_m) * math.ceil(h / block_m)
    needed = min(surface_m2 / block_m**2 * layers, float(volume_blocks))
    capacity, growth = prealloc, 1.0
    if needed > prealloc:
        capacity = prealloc * 2.0 ** math.ceil(math.log2(needed / prealloc))
        growth = 1.5  # while the table doubles, the old and the new one live together
    table = capacity * per_block * growth
    total = table + needed * voxels * EXTRACTION_BYTES_PER_VOXEL
    if cfg.block_count > 0 and cfg.block_count * per_block >= 0.5 * total:
        return MemoryEstimate(f"reconstruct.block_count={cfg.block_count}", "preallocated voxel blocks", total, "lower it")
    if res > 16 and prealloc * per_block >= 0.5 * total:
        return MemoryEstimate(f"reconstruct.block_resolution={res}", "voxel blocks", total, "lower it")
    return MemoryEstimate(f"reconstruct.voxel_size_m={cfg.voxel_size_m!r}", "voxel blocks", total, "raise it")


def grid_cells(box: SceneBox, cell_size_m: float, margin_cells: int) -> float:
    """Cells of a grid of `cell_size_m` covering `box` plus the margin."""
    sx, sy = box.size_xy_m
    return float((math.ceil(sx / cell_size_m) + 2 * margin_cells + 1) * (math.ceil(sy / cell_size_m) + 2 * margin_cells + 1))


def grid_estimate(cells: float, cell_key: str, cell_size_m: float) -> MemoryEstimate:
    """The slice stage's working arrays over `cells` cells."""
    return MemoryEstimate(f"{cell_key}={cell_size_m!r}", "grid cells", cells * GRID_BYTES_PER_CELL, "raise it")


def visibility_estimate(
    cfg: VisibilityConfig, cells: float, cell_key: str, cell_size_m: float, n_positions: int, n_poses: int, hfov_rad: float
) -> MemoryEstimate:
    """`mapping.line_of_sight.compute_visibility` over a grid of `cells` cells, all taken as
    candidates (an upper bound), from `n_positions` distinct positions holding `n_poses` poses."""
    r = cfg.range_m[1] / cell_size_m  # range, cells
    n_lines = math.ceil(r) + 2
    in_disc = min(cells, math.pi * (r + 2) ** 2)  # candidates one position can have in range
    per_position = in_disc * 2 * n_lines
    chunk = max(float(cfg.chunk_elements), per_position)
    trace = chunk * VISIBILITY_BYTES_PER_ELEMENT
    mask = float(n_positions) * cells  # (positions, candidates) bool range mask
    prepass = max(float(cfg.chunk_elements), 2 * cells) * 8 * 3
    in_view = min(cells, 0.5 * max(hfov_rad, 0.1) * (r + 2) ** 2)
    output = float(n_poses) * in_view * 40  # row/col indices while sorting, int64
    total = trace + mask + prepass + output
    if trace >= 0.5 * total and per_position > cfg.chunk_elements:
        setting = f"visibility.range_m={list(cfg.range_m)!r} with {cell_key}={cell_size_m!r}"
        return MemoryEstimate(setting, "visibility tensors", total, "lower the range or raise the cell size,")
    if trace >= 0.5 * total:
        return MemoryEstimate(f"visibility.chunk_elements={cfg.chunk_elements}", "visibility tensors", total, "lower it")
    return MemoryEstimate(f"{cell_key}={cell_size_m!r}", "visibility tensors", total, "raise it")


#: Peak bytes per rendered ray of `mapping.synthetic.render.SceneRenderer.render` and the frame
#: writing after it, measured with pomp-make-scene's peak RSS on the tiny preset (320x180 to
#: 960x540: 166 B/ray ideal, 180 B/ray kinect), rounded up.
RENDER_BYTES_PER_RAY = 200
#: The interpreter, Open3D, the layout and the scene's meshes, before any frame (measured ~0.3 GiB).
RENDER_BASE_BYTES = 0.5 * GIB


def render_estimate(width: int, height: int, views_per_batch: int) -> MemoryEstimate:
    """Peak memory of rendering a synthetic scene: the rays of one batch (the views of one
    position, rendered at once) times `RENDER_BYTES_PER_RAY`, plus `RENDER_BASE_BYTES`."""
    rays = float(width) * float(height) * max(int(views_per_batch), 1)
    return MemoryEstimate(f"--resolution={width}x{height}", "render buffers", RENDER_BASE_BYTES + rays * RENDER_BYTES_PER_RAY, "lower it")
