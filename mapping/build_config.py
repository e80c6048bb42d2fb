"""Configuration of `pomp-build-map`: one frozen dataclass per stage, nested in `BuildConfig`.

Defaults live only here. A TOML file (``--config``) may override any subset of keys, and
``--set stage.key=value`` any single key; an unknown key is an error naming the nearest valid one
(`common.config.load_config`). Each stage receives only its own sub-config, and the bundle records
the resolved sub-config and its hash per stage, so a rerun skips a stage whose config is unchanged.

Every numeric setting has physical bounds, stated in its docstring and checked when the dataclass
is made (``__post_init__``): a value outside them is a one-line `ConfigError` naming the key, so no
setting can ask a stage for absurd amounts of memory or time (a 1e-9 m voxel, a 1e6 m range).
Within the bounds, what a build would allocate is estimated before anything is allocated
(`mapping.memory`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from common.config import load_config
from common.errors import ConfigError


def _fmt(value: Any) -> str:
    return repr(list(value)) if isinstance(value, tuple) else repr(value)


class _Checked:
    """Bounds checking shared by the stage configs; `SECTION` is the config key prefix."""

    SECTION: ClassVar[str] = ""

    def _key(self, name: str) -> str:
        return f"{self.SECTION}.{name}={_fmt(getattr(self, name))}"

    def _bound(self, name: str, lo: float, hi: float, unit: str = "") -> None:
        """`name` (a number, or each number of a tuple) must lie in [lo, hi]; NaN never does."""
        value = getattr(self, name)
        values = value if isinstance(value, tuple) else (value,)
        if not all(lo <= v <= hi for v in values):
            raise ConfigError(f"{self._key(name)} is outside [{lo:g}, {hi:g}]{' ' + unit if unit else ''}")

    def _require(self, ok: bool, name: str, why: str) -> None:
        if not ok:
            raise ConfigError(f"{self._key(name)}: {why}")


@dataclass(frozen=True)
class ReconstructConfig(_Checked):
    """TSDF integration of the RGB-D frames (Open3D tensor ``VoxelBlockGrid``) and the floor plane."""

    SECTION: ClassVar[str] = "reconstruct"

    voxel_size_m: float = 0.03
    """Edge of a TSDF voxel, metres; 0.005-0.5."""
    sdf_trunc_m: float = 0.12
    """TSDF truncation distance, metres (passed to Open3D as a multiple of the voxel size);
    0.01-1.0 and more than `voxel_size_m`."""
    depth_min_m: float = 0.2
    """Depth readings nearer than this are dropped, metres; 0-10, less than `depth_max_m`."""
    depth_max_m: float = 4.0
    """Depth readings farther than this are dropped, metres (Kinect v2 depth is specified to 4.5 m
    and is noisier and sparser beyond); 0.1-20."""
    edge_jump_m: float = 0.03
    """Flying-pixel filter (`mapping.depth_filter`): a reading with a neighbour nearer and one farther,
    each by more than ``edge_jump_m + edge_jump_rel * z``, floats between two surfaces and is
    dropped, metres; 0-1 (0 with ``edge_jump_rel`` 0 turns the filter off)."""
    edge_jump_rel: float = 0.04
    """Relative part of the flying-pixel filter's jump (fraction of the reading's depth); 0-1."""
    edge_window_rad: float = 0.006
    """Half-size of the flying-pixel filter's window, radians (~2.5 Kinect v2 depth pixels; at least 2 pixels); 0-0.1."""
    min_valid_neighbours: int = 2
    """A reading with fewer valid readings among its 8 neighbours is dropped (speckle); 0-8 (0 keeps all)."""
    block_resolution: int = 16
    """Voxels along each edge of a hash block; 4-64 (a block holds its cube of voxels: ~80 KiB at 16)."""
    block_count: int = 0
    """Hash blocks preallocated; 0 sizes it from the scene extent (a too-small count grows, slowly);
    0-10 000 000 (and within the memory budget, `mapping.memory`)."""
    frame_stride: int = 1
    """Integrate every n-th frame (1 = all); 1-10 000."""
    integrate_colour: bool = True
    """Integrate colour as well as depth (a coloured mesh for the recording)."""
    integrate_fallback_poses: bool = False
    """Integrate frames whose pose came from world_pos/direction because R/t was empty (no roll)."""
    weight_threshold: float = 1.0
    """Minimum TSDF weight of a voxel for mesh extraction (observations); 0-10 000."""
    floor_ransac_distance_m: float = 0.02
    """RANSAC inlier distance of the floor plane fit, metres; 0.001-0.5."""
    floor_search_below_camera_m: float = 0.5
    """Floor points are looked for this far or more below the camera plane, metres; 0-3."""
    floor_lower_margin_m: float = 0.1
    """Horizontal surface points this far or more below the plane found are a lower floor
    candidate (the plane found was a sofa seat or a low table), metres; 0.01-2."""
    floor_min_points: int = 100
    """Mesh vertices a lower candidate needs to replace the plane found; 3-1 000 000."""
    floor_max_prior_offset_m: float = 0.4
    """A floor farther than this from the camera plane minus the nominal camera height (1 m) is not
    believed and that prior is used instead, metres; 0.05-3."""
    threads: int = 0
    """Open3D worker threads (``o3d.utility.set_max_threads``); 0 = Open3D's default (all cores); 0-1024."""

    def __post_init__(self) -> None:
        self._bound("voxel_size_m", 0.005, 0.5, "m")
        self._bound("sdf_trunc_m", 0.01, 1.0, "m")
        self._require(self.sdf_trunc_m > self.voxel_size_m, "sdf_trunc_m", "must exceed reconstruct.voxel_size_m")
        self._bound("depth_max_m", 0.1, 20.0, "m")
        self._bound("depth_min_m", 0.0, 10.0, "m")
        self._bound("edge_jump_m", 0.0, 1.0, "m")
        self._bound("edge_jump_rel", 0.0, 1.0)
        self._bound("edge_window_rad", 0.0, 0.1, "rad")
        self._bound("min_valid_neighbours", 0, 8)
        self._require(self.depth_min_m < self.depth_max_m, "depth_min_m", "must be less than reconstruct.depth_max_m")
        self._bound("block_resolution", 4, 64)
        self._bound("block_count", 0, 10_000_000)
        self._bound("frame_stride", 1, 10_000)
        self._bound("weight_threshold", 0.0, 10_000.0)
        self._bound("floor_ransac_distance_m", 0.001, 0.5, "m")
        self._bound("floor_search_below_camera_m", 0.0, 3.0, "m")
        self._bound("floor_lower_margin_m", 0.01, 2.0, "m")
        self._bound("floor_min_points", 3, 1_000_000)
        self._bound("floor_max_prior_offset_m", 0.05, 3.0, "m")
        self._bound("threads", 0, 1024)


@dataclass(frozen=True)
class SliceConfig(_Checked):
    """The horizontal cut of the reconstruction into a labelled grid."""

    SECTION: ClassVar[str] = "slice"

    cell_size_m: float = 0.1
    """Edge of a grid cell, metres; 0.01-1."""
    band_m: tuple[float, float] = (0.95, 1.25)
    """Height band [low, high] above the floor cut for OCCLUSION, metres (the camera is at ~1.0 m);
    each within -0.5-4, low < high."""
    footprint_radius_m: float = 0.15
    """Agent footprint radius: cells whose square overlaps this disc around a viewpoint are EMPTY, metres; 0-2."""
    min_points_per_cell: int = 1
    """Band triangles' samples needed in a cell to mark it OCCLUSION; 0-100 000 (0 counts as 1)."""
    surface_offset_m: float = 0.03
    """Band triangles are moved this far into the solid (against their normal) before
    rasterising, so a surface on a cell boundary marks the solid's cell, metres; 0-0.5."""
    fill_enclosed: bool = True
    """Fill observed regions cut off from every viewpoint by OCCLUSION (obstacles' unseen insides)."""
    observed_close_cells: int = 1
    """Morphological closing radius (cells) of the observed extent before filling its holes; 0-50."""
    margin_cells: int = 3
    """Cells of margin around the observed extent; 0-1000."""

    def __post_init__(self) -> None:
        self._bound("cell_size_m", 0.01, 1.0, "m")
        self._bound("band_m", -0.5, 4.0, "m above the floor")
        self._require(self.band_m[0] < self.band_m[1], "band_m", "must be [low, high] with low < high")
        self._bound("footprint_radius_m", 0.0, 2.0, "m")
        self._bound("min_points_per_cell", 0, 100_000)
        self._bound("surface_offset_m", 0.0, 0.5, "m")
        self._bound("observed_close_cells", 0, 50)
        self._bound("margin_cells", 0, 1000)


@dataclass(frozen=True)
class PosegraphSliceConfig(_Checked):
    """The grid of a scene without depth: built from the viewpoint positions alone."""

    SECTION: ClassVar[str] = "posegraph_slice"

    cell_size_m: float = 0.1
    """Edge of a grid cell, metres; 0.01-1."""
    footprint_radius_m: float = 0.15
    """Agent footprint radius: cells whose square overlaps this disc around a viewpoint are EMPTY, metres; 0-2."""
    candidate_band_m: float = 0.6
    """Width of the CANDIDATE band around the free space, metres; everything beyond is OCCLUSION; 0-10."""
    margin_cells: int = 2
    """Cells of OCCLUSION margin around the band; 0-1000."""

    def __post_init__(self) -> None:
        self._bound("cell_size_m", 0.01, 1.0, "m")
        self._bound("footprint_radius_m", 0.0, 2.0, "m")
        self._bound("candidate_band_m", 0.0, 10.0, "m")
        self._bound("margin_cells", 0, 1000)


@dataclass(frozen=True)
class VisibilityConfig(_Checked):
    """Which candidate cells each pose sees (field of view, range, 2-D line of sight)."""

    SECTION: ClassVar[str] = "visibility"

    range_m: tuple[float, float] = (0.3, 4.0)
    """Distance [min, max] from the camera centre to a cell centre, metres (about the Kinect depth range);
    0 <= min < max, max 0.05-20."""
    hfov_rad: float = 0.0
    """Full horizontal field of view, radians; 0 takes it from the intrinsics; 0-2 pi."""
    device: str = "auto"
    """Torch device: ``auto`` (cuda if available, else cpu), ``cpu`` or ``cuda``."""
    chunk_elements: int = 1 << 24
    """Bound on the elements of one chunk of the visibility computation, e.g. positions x candidates
    x 2 x grid lines of a line-of-sight chunk (bounds memory; see `mapping.line_of_sight`);
    1024-2**32 (and within the memory budget, `mapping.memory`)."""
    threads: int = 1
    """Torch CPU threads while computing (0 = torch's default); one beats an oversubscribed pool; 0-1024."""

    def __post_init__(self) -> None:
        self._bound("range_m", 0.0, 20.0, "m")
        self._require(self.range_m[0] < self.range_m[1], "range_m", "must be [min, max] with 0 <= min < max")
        self._require(self.range_m[1] >= 0.05, "range_m", "max must be at least 0.05 m")
        self._bound("hfov_rad", 0.0, 2 * math.pi, "rad")
        self._require(self.device in ("auto", "cpu", "cuda"), "device", "must be auto, cpu or cuda")
        self._bound("chunk_elements", 1024, 1 << 32)
        self._bound("threads", 0, 1024)


@dataclass(frozen=True)
class RrdConfig(_Checked):
    """What ``build.rrd`` holds (recordings are for people; no stage reads them)."""

    SECTION: ClassVar[str] = "rrd"

    max_frames: int = 24
    """Frames logged with colour, depth and camera (evenly subsampled); 0-10 000."""
    image_max_width: int = 640
    """Logged frames are downscaled to at most this width, pixels; 16-4096."""
    jpeg_quality: int = 85
    """JPEG quality of logged colour frames; 1-100."""
    max_mesh_triangles: int = 2_000_000
    """Meshes with more triangles are decimated by vertex clustering before logging; 1000-50 000 000."""

    def __post_init__(self) -> None:
        self._bound("max_frames", 0, 10_000)
        self._bound("image_max_width", 16, 4096, "px")
        self._bound("jpeg_quality", 1, 100)
        self._bound("max_mesh_triangles", 1000, 50_000_000)


@dataclass(frozen=True)
class RefineConfig(_Checked):
    """Pose refinement before integration (`mapping.pose_refine`): one rigid correction per AVD
    position from point-to-plane ICP between the depth fragments of neighbouring positions and a
    pose-graph optimisation (Open3D multiway registration)."""

    SECTION: ClassVar[str] = "refine"

    enabled: bool = True
    """Refine the poses (source ``rgbd`` only); False keeps the scene's poses as read."""
    voxel_size_m: float = 0.05
    """Voxel of the downsampled position fragments, metres; 0.01-0.5."""
    depth_min_m: float = 0.2
    """Depth readings nearer than this are not used, metres; 0-10, less than `depth_max_m`."""
    depth_max_m: float = 3.5
    """Depth readings farther than this are not used (the noisiest, sparsest ones), metres; 0.1-20."""
    neighbour_radius_m: float = 0.45
    """Positions whose mean camera centres lie within this in x-y are registered pairwise, metres
    (AVD's lattice is ~0.3 m: the 8 neighbours); 0.05-5."""
    max_correspondence_m: tuple[float, float] = (0.125, 0.05)
    """ICP correspondence distance of the coarse and the fine pass, metres; each 0.005-1."""
    icp_iterations: int = 30
    """ICP iterations per pass; 1-1000."""
    min_fitness: float = 0.3
    """A pair whose fine ICP matches fewer of the source fragment's points than this fraction
    gives no edge; 0-1."""
    planar: bool = True
    """Keep only the yaw and the x-y translation of each position's correction (and of the gauge):
    AVD's camera is level, at one height, on a robot driving on a flat floor (the reader's z-up is
    the camera plane's normal), so position drift is planar; a full 6-DoF correction added 0.28
    degrees of spurious tilt per position (median), made the heights worse (median error 4.5 ->
    7.3 mm) and the synthetic medium kinect map's occlusion IoU drop from 0.87 to 0.78."""
    screen_views_per_position: int = 3
    """Views of each position (spread over its turn, a quarter of the fragments' pixel columns) that
    a first, cheap registration reads; when the correction it finds is below
    `min_median_correction_m` the full registration, which reads every frame, is skipped. Count,
    0-12; 0 always runs the full one."""
    min_median_correction_m: float = 0.01
    """The refined poses replace the scene's only when the median correction of the camera centres
    reaches this, metres: below it the scene's poses are already as consistent as the
    registration can tell (its own error on exact poses is ~3-5 mm with 5 cm voxels); 0-1."""

    def __post_init__(self) -> None:
        self._bound("voxel_size_m", 0.01, 0.5, "m")
        self._bound("depth_min_m", 0.0, 10.0, "m")
        self._bound("depth_max_m", 0.1, 20.0, "m")
        self._require(self.depth_min_m < self.depth_max_m, "depth_min_m", "must be less than refine.depth_max_m")
        self._bound("neighbour_radius_m", 0.05, 5.0, "m")
        self._require(len(self.max_correspondence_m) == 2, "max_correspondence_m", "must be [coarse, fine]")
        self._bound("max_correspondence_m", 0.005, 1.0, "m")
        self._bound("icp_iterations", 1, 1000)
        self._bound("min_fitness", 0.0, 1.0)
        self._bound("min_median_correction_m", 0.0, 1.0, "m")
        self._bound("screen_views_per_position", 0, 12)


@dataclass(frozen=True)
class BuildConfig:
    """All of `pomp-build-map`'s configuration."""

    refine: RefineConfig = field(default_factory=RefineConfig)

    reconstruct: ReconstructConfig = field(default_factory=ReconstructConfig)
    slice: SliceConfig = field(default_factory=SliceConfig)
    posegraph_slice: PosegraphSliceConfig = field(default_factory=PosegraphSliceConfig)
    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    rrd: RrdConfig = field(default_factory=RrdConfig)


def load_build_config(file: str | Path | None = None, overrides: tuple[str, ...] | list[str] = ()) -> BuildConfig:
    """Defaults, updated by a TOML file and ``key=value`` overrides; ConfigError (one line, naming
    the key) on an unknown key or a value outside its bounds."""
    return load_config(BuildConfig, file, overrides)
