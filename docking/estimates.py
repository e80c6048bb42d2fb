"""Where is the detected target? World points from a detection box and the current frame.

Five estimates (`docking.localiser.TargetLocaliser` chains them for an episode):

- `localise_from_depth` (the paper's): back-project the depth pixels inside the box with the
  pinhole intrinsics and ``T_world_cam``; the point closest to the camera approximates the target
  (the box is loose, so most of its pixels are background behind the object). To reject isolated
  spurious near readings, "closest" is a low percentile of the camera-to-point distances: the
  returned point is the pixel at rank ``floor(percentile/100 * (M-1))`` of the M valid pixels
  sorted by range. ``percentile=0`` is the exact closest point.
- `localise_in_box_core` (what the localiser uses): the same, over the box's *core* (the box
  shrunk by a quarter of its size on each side: in a box drawn around an object, its own pixels),
  with the count of core pixels that had a reading, so that a caller can tell a dense reading from
  a sparse one (the holes a real depth camera leaves on dark, glossy or transparent objects) and
  fall back when none is left.
- `triangulate_bearings` (frames without depth): where the bearing rays of several detections of
  the same object cross, least squares in the x-y plane.
- `localise_from_bearing_and_size` (one frame without depth): along the bearing at the distance
  the box height implies for an object of typical height, in front of the first wall.
- `localise_from_bearing` (the wall cast): cast the horizontal bearing of the box centre through
  the labelled grid from the camera and take the first cell of the given labels (by default the
  first CANDIDATE or OCCLUSION cell: the object stands on or in front of it).

Frames: pixels follow OpenCV (x right, y down, pixel (0, 0) centred at (0, 0)); the camera frame
is x right, y down, z forward; ``T_world_cam`` maps camera points to the world (z up, metres).
A box is any object with ``xmin, ymin, xmax, ymax`` (inclusive pixel corners), e.g.
`mapping.avd.Box` or a detection's box, or a sequence ``(xmin, ymin, xmax, ymax)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from docking.occluder import object_layer_rank
from mapping.grid import Label, LabelledGrid
from mapping.intrinsics import CameraIntrinsics

#: Default range percentile of `localise_from_depth` (see the module docstring).
DEFAULT_PERCENTILE = 2.0
#: Default reach of `localise_from_bearing`, metres (beyond a room's size, Kinect-1 sees < 10 m).
DEFAULT_BEARING_RANGE_M = 10.0


def box_corners(box: Any) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of a box object or a 4-sequence."""
    if hasattr(box, "xmin"):
        return float(box.xmin), float(box.ymin), float(box.xmax), float(box.ymax)
    xmin, ymin, xmax, ymax = (float(v) for v in list(box)[:4])
    return xmin, ymin, xmax, ymax


def backproject_box(
    depth_m: np.ndarray,
    box: Any,
    intrinsics: CameraIntrinsics,
    depth_range_m: tuple[float, float] = (0.1, 10.0),
) -> np.ndarray:
    """float64 (M, 3) camera-frame points of the valid depth pixels inside `box`.

    `depth_m` is (H, W) z-depth in metres, 0 (or non-finite) where missing; readings outside
    `depth_range_m` are dropped too. If the depth image size differs from the intrinsics' (but
    has the same aspect), intrinsics and box are scaled to the depth image.
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    h, w = depth.shape
    xmin, ymin, xmax, ymax = box_corners(box)
    if (w, h) != (intrinsics.width, intrinsics.height):
        sx, sy = w / intrinsics.width, h / intrinsics.height
        xmin, xmax, ymin, ymax = xmin * sx, xmax * sx, ymin * sy, ymax * sy
        intrinsics = intrinsics.scaled_to(w, h, convention="proportional")  # as the box is scaled above
    c0, c1 = max(0, int(math.floor(xmin))), min(w - 1, int(math.ceil(xmax)))
    r0, r1 = max(0, int(math.floor(ymin))), min(h - 1, int(math.ceil(ymax)))
    if c0 > c1 or r0 > r1:
        return np.zeros((0, 3))
    z = depth[r0 : r1 + 1, c0 : c1 + 1].astype(np.float64)
    rows, cols = np.nonzero(np.isfinite(z) & (z > 0) & (z >= depth_range_m[0]) & (z <= depth_range_m[1]))
    zz = z[rows, cols]
    u = cols + c0
    v = rows + r0
    return intrinsics.back_project(u, v, zz)


def _core_box(box: Any, margin: float) -> tuple[float, float, float, float]:
    """The box shrunk by `margin` of its width and height on each side (inclusive pixel corners)."""
    xmin, ymin, xmax, ymax = box_corners(box)
    w, h = xmax - xmin + 1.0, ymax - ymin + 1.0
    return xmin + margin * w, ymin + margin * h, xmax - margin * w, ymax - margin * h


def _window_px(shape: tuple[int, int], box: Any, intrinsics: CameraIntrinsics) -> int:
    """Pixels of a depth frame of `shape` (H, W) that `backproject_box` reads for `box`."""
    h, w = shape
    xmin, ymin, xmax, ymax = box_corners(box)
    sx, sy = w / intrinsics.width, h / intrinsics.height
    c0, c1 = max(0, int(math.floor(xmin * sx))), min(w - 1, int(math.ceil(xmax * sx)))
    r0, r1 = max(0, int(math.floor(ymin * sy))), min(h - 1, int(math.ceil(ymax * sy)))
    return max(0, c1 - c0 + 1) * max(0, r1 - r0 + 1)


#: Share of the box cut from each side to get its core (`localise_in_box_core`).
CORE_MARGIN = 0.25


@dataclass(frozen=True)
class DepthReading:
    """What the depth in the core of a box says (`localise_in_box_core`).

    Attributes:
        xyz_m: world float64 (3,) point, metres (the object's nearest seen point); None without
            any reading.
        core_px: pixels of the box's core.
        core_valid_px: of them, those with a valid reading.
    """

    xyz_m: np.ndarray | None
    core_px: int
    core_valid_px: int

    @property
    def valid_fraction(self) -> float:
        """Share of the core's pixels with a reading."""
        return self.core_valid_px / self.core_px if self.core_px else 0.0


def localise_in_box_core(
    depth_m: np.ndarray,
    box: Any,
    intrinsics: CameraIntrinsics,
    T_world_cam: np.ndarray,
    percentile: float = DEFAULT_PERCENTILE,
    depth_range_m: tuple[float, float] = (0.1, 10.0),
    core_margin: float = CORE_MARGIN,
    occluder_layer_m: float | None = None,
) -> DepthReading:
    """`localise_from_depth` over the box's core (the box shrunk by `core_margin` of its width and
    height on each side), with the count of core pixels that had a reading.

    In a box drawn around an object the core is the object's own pixels: background or an occluding
    edge at the box's border cannot become the "closest point", and a caller can tell a dense
    reading from a sparse one (a real depth camera's holes on dark, glossy or transparent objects)
    and fall back when none is left. A 3-D centre estimate (the seen surface pushed back by half
    the object's apparent width) was tried and dropped: docking's destination rule expects the
    nearest surface point, and on the tiny synthetic scene it sent docking past the success set.

    `occluder_layer_m` (metres; None: off): furniture whose edge cuts into the core still holds
    the closest reading; with a value, the point moves past nearer depth layers of that thickness
    holding too few of the core's readings to be the object (`docking.occluder`).
    """
    _check_percentile(percentile)
    core = _core_box(box, core_margin)
    n_core = _window_px(np.asarray(depth_m).shape, core, intrinsics)
    pts = backproject_box(depth_m, core, intrinsics, depth_range_m)
    xyz = _ranked_point_world(pts, T_world_cam, percentile, occluder_layer_m) if pts.shape[0] else None
    return DepthReading(xyz, n_core, int(pts.shape[0]))


def localise_from_depth(
    depth_m: np.ndarray,
    box: Any,
    intrinsics: CameraIntrinsics,
    T_world_cam: np.ndarray,
    percentile: float = DEFAULT_PERCENTILE,
    depth_range_m: tuple[float, float] = (0.1, 10.0),
    min_valid_px: int = 1,
) -> np.ndarray | None:
    """World float64 (3,) target point from the depth inside `box`, or None if too few valid pixels.

    Args:
        depth_m: float (H, W) z-depth, metres, 0 = missing.
        box: detection box (inclusive pixel corners, colour-image pixels).
        intrinsics: colour intrinsics (AVD depth is registered to colour).
        T_world_cam: float (4, 4) camera-to-world.
        percentile: rank of the returned point among the valid pixels sorted by distance from
            the camera, percent (0 = the closest point).
        depth_range_m: valid depth readings, metres.
        min_valid_px: fewer valid pixels than this gives None.
    """
    _check_percentile(percentile)
    pts = backproject_box(depth_m, box, intrinsics, depth_range_m)
    if pts.shape[0] < max(1, min_valid_px):
        return None
    return _ranked_point_world(pts, T_world_cam, percentile)


def _check_percentile(percentile: float) -> None:
    if not 0.0 <= percentile <= 100.0:
        raise ValueError(f"percentile must lie in [0, 100], got {percentile}")


def _ranked_point_world(pts: np.ndarray, T_world_cam: np.ndarray, percentile: float, occluder_layer_m: float | None = None) -> np.ndarray:
    """World float64 (3,) point of the camera-frame `pts` (M >= 1, 3) at `percentile` of their
    ranges from the camera (0 = the closest); the callers check `percentile`; with
    `occluder_layer_m`, past an occluder's layer (`docking.occluder.object_layer_rank`)."""
    rng = np.linalg.norm(pts, axis=1)
    k = int(math.floor(percentile / 100.0 * (pts.shape[0] - 1)))
    # Stable order (range, then pixel order) so equal ranges give a reproducible point.
    order = np.argsort(rng, kind="stable")
    if occluder_layer_m is not None:
        k = object_layer_rank(rng[order], k, occluder_layer_m)
    idx = order[k]
    T = np.asarray(T_world_cam, dtype=np.float64)
    return T[:3, :3] @ pts[idx] + T[:3, 3]


def bearing_ray_world(box: Any, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray) -> np.ndarray:
    """World float64 (3,) unit direction of the ray through the box centre."""
    xmin, ymin, xmax, ymax = box_corners(box)
    u, v = (xmin + xmax) / 2.0, (ymin + ymax) / 2.0
    d_cam = intrinsics.back_project(u, v, 1.0)
    d = np.asarray(T_world_cam, dtype=np.float64)[:3, :3] @ d_cam
    return d / np.linalg.norm(d)


def localise_from_bearing(
    box: Any,
    intrinsics: CameraIntrinsics,
    T_world_cam: np.ndarray,
    grid: LabelledGrid,
    max_range_m: float = DEFAULT_BEARING_RANGE_M,
    min_range_m: float = 0.0,
    stop_at: tuple[Label, ...] = (Label.CANDIDATE, Label.OCCLUSION),
) -> np.ndarray | None:
    """World (3,) point where the box-centre bearing first meets a CANDIDATE or OCCLUSION cell
    (or any cell whose label is in `stop_at`).

    The ray's horizontal direction is cast in the x-y plane from the camera centre by an exact
    grid traversal (Amanatides & Woo): every cell the ray enters is checked in order. The
    camera's own cell is skipped (the agent stands there), and so are cells whose entry point is
    nearer than `min_range_m`. Returns the hit cell's centre (x, y) with z the ray's height at
    that horizontal distance; None if nothing is hit within `max_range_m`, the ray leaves the
    grid, or the bearing is vertical.
    """
    T = np.asarray(T_world_cam, dtype=np.float64)
    d = bearing_ray_world(box, intrinsics, T)
    horiz = math.hypot(d[0], d[1])
    if horiz < 1e-9:
        return None
    dx, dy = d[0] / horiz, d[1] / horiz
    slope = d[2] / horiz  # dz per horizontal metre
    spec = grid.spec
    s = spec.cell_size_m
    ox, oy = spec.origin_xy_m
    px, py = T[0, 3], T[1, 3]
    col = int(math.floor((px - ox) / s))
    row = int(math.floor((py - oy) / s))
    step_c = 1 if dx > 0 else -1
    step_r = 1 if dy > 0 else -1
    inf = math.inf
    # Ray parameter t (horizontal metres) at the next vertical / horizontal grid line.
    t_max_c = ((ox + (col + (step_c > 0)) * s) - px) / dx if abs(dx) > 1e-12 else inf
    t_max_r = ((oy + (row + (step_r > 0)) * s) - py) / dy if abs(dy) > 1e-12 else inf
    t_dc = s / abs(dx) if abs(dx) > 1e-12 else inf
    t_dr = s / abs(dy) if abs(dy) > 1e-12 else inf
    t_entry = 0.0
    rows, cols = spec.shape
    while True:
        # advance to the next cell
        if t_max_c < t_max_r:
            t_entry, col, t_max_c = t_max_c, col + step_c, t_max_c + t_dc
        else:
            t_entry, row, t_max_r = t_max_r, row + step_r, t_max_r + t_dr
        if t_entry > max_range_m:
            return None
        if not (0 <= row < rows and 0 <= col < cols):
            # Outside the grid: the ray may still enter it later if the camera started outside.
            inside_later = _may_enter(px, py, dx, dy, t_entry, spec)
            if not inside_later:
                return None
            continue
        if t_entry < min_range_m:
            continue
        if grid.labels[row, col] in stop_at:
            cx, cy = spec.cell_to_world(np.array([row, col]))
            dist = math.hypot(cx - px, cy - py)
            return np.array([cx, cy, T[2, 3] + slope * dist])


def _may_enter(px: float, py: float, dx: float, dy: float, t: float, spec) -> bool:
    """Whether the ray from (px, py) beyond parameter t can still enter the grid's rectangle."""
    x, y = px + dx * t, py + dy * t
    x0, y0 = spec.origin_xy_m
    x1, y1 = x0 + spec.shape[1] * spec.cell_size_m, y0 + spec.shape[0] * spec.cell_size_m
    if (x < x0 and dx <= 0) or (x > x1 and dx >= 0) or (y < y0 and dy <= 0) or (y > y1 and dy >= 0):
        return False
    return True


def triangulate_bearings(
    origins_m: np.ndarray,
    directions: np.ndarray,
    min_spread_rad: float = math.radians(10.0),
    max_range_m: float = DEFAULT_BEARING_RANGE_M,
) -> np.ndarray | None:
    """World (3,) point nearest (least squares, in the x-y plane) to several bearing rays.

    Frames without depth give only a bearing per detection; detections of the same object from
    several poses pin it down where their rays cross. The 2-D point minimises the sum of squared
    perpendicular distances to the rays' horizontal lines; its z is the mean height of the rays
    above it.

    Args:
        origins_m: (M, 3) camera centres, world metres.
        directions: (M, 3) ray directions (any length), world.
        min_spread_rad: rays whose horizontal directions span less than this angle are nearly
            parallel and give no usable crossing: None.
        max_range_m: a crossing farther than this from any camera, or behind one, gives None.
    """
    o = np.asarray(origins_m, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    if len(o) < 2:
        return None
    horiz = np.hypot(d[:, 0], d[:, 1])
    if np.any(horiz < 1e-9):
        return None
    u = d[:, :2] / horiz[:, None]
    angles = np.arctan2(u[:, 1], u[:, 0])
    spread = np.abs(np.angle(np.exp(1j * (angles[:, None] - angles[None, :])))).max()
    if spread < min_spread_rad:
        return None
    # Sum over rays of the projector onto each line's normal: A x = b.
    P = np.eye(2)[None] - u[:, :, None] * u[:, None, :]
    A = P.sum(axis=0)
    b = np.einsum("mij,mj->i", P, o[:, :2])
    xy = np.linalg.solve(A, b)
    t = np.einsum("mi,mi->m", xy[None] - o[:, :2], u)
    if np.any(t <= 0) or np.any(t > max_range_m):
        return None
    z = float(np.mean(o[:, 2] + d[:, 2] / horiz * t))
    return np.array([xy[0], xy[1], z])


#: Height assumed for a target when its distance is guessed from its box, metres (AVD's
#: instances are grocery and toiletry products, mostly 0.15-0.25 m tall).
DEFAULT_OBJECT_HEIGHT_M = 0.2


def localise_from_bearing_and_size(
    box: Any,
    intrinsics: CameraIntrinsics,
    T_world_cam: np.ndarray,
    grid: LabelledGrid,
    object_height_m: float = DEFAULT_OBJECT_HEIGHT_M,
    max_range_m: float = DEFAULT_BEARING_RANGE_M,
) -> np.ndarray | None:
    """World (3,) point along the box-centre bearing at the distance the box's height implies.

    One frame without depth gives a bearing but no range. A pinhole camera sees an object of
    height H at distance z as ``fy * H / z`` pixels tall, so ``z = fy * H / box_height``, with H
    a typical object height. The point is kept in front of the first OCCLUSION cell on the ray
    (nothing is seen through a wall), out of EMPTY cells (moved along the ray to the first cell
    that is not free space, `_out_of_free_space`) and within `max_range_m`. On the three real AVD
    test scenes this guess (before the free-space rule) lay 0.46-0.64 m (median) from where all
    of an object's boxes triangulate, against 0.58-1.97 m for the first candidate cell along the
    ray (`localise_from_bearing`), which stops at the edge of a pose-graph map's free space.
    """
    T = np.asarray(T_world_cam, dtype=np.float64)
    d = bearing_ray_world(box, intrinsics, T)
    horiz = math.hypot(d[0], d[1])
    _, ymin, _, ymax = box_corners(box)
    if horiz < 1e-9 or ymax < ymin:
        return None
    t = min(intrinsics.fy * object_height_m / (ymax - ymin + 1.0) * horiz, max_range_m)
    wall = localise_from_bearing(box, intrinsics, T, grid, max_range_m, stop_at=(Label.OCCLUSION,))
    if wall is not None:
        t = min(t, max(math.hypot(wall[0] - T[0, 3], wall[1] - T[1, 3]) - grid.spec.cell_size_m, 0.0))
    return T[:3, 3] + d / horiz * _out_of_free_space(T[:3, 3], d / horiz, t, grid, max_range_m)


def _out_of_free_space(origin_m: np.ndarray, step_m: np.ndarray, t: float, grid: LabelledGrid, max_range_m: float) -> float:
    """The horizontal distance along the ray ``origin_m + step_m * t`` (`step_m`: world direction per
    horizontal metre) of the first point at or beyond `t` that is not in an EMPTY cell (where the
    agent may stand, so no object can be), sampled every half cell; `t` itself if that point is
    not EMPTY, `max_range_m` at most. Short boxes (an object partly hidden, or smaller than the
    typical height) put the guess too far; tall ones too near, often onto the floor the agent
    stands on: on the hard synthetic kinect scene 58 of 160 depth-less guesses fell in EMPTY
    cells, 1.76 m from the object (median)."""
    spec, half = grid.spec, grid.spec.cell_size_m / 2.0
    s = float(t)
    while s <= max_range_m:
        rc = spec.world_to_cell((origin_m + step_m * s)[:2])
        if not bool(spec.contains(rc)) or grid.labels[rc[0], rc[1]] != Label.EMPTY:
            return min(s, max_range_m)
        s += half
    return float(t)
