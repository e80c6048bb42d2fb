"""Viewpoints and AVD moves of a synthetic scene: a square lattice in free space, 12 headings each.

Frame and units: internal world frame (z-up, metres). Headings are yaws of the optical axis,
counter-clockwise from +x seen from above, ``k * 30 deg``.

- Positions: lattice points (``lattice_step_m`` apart) inside the interior whose distance to every
  obstacle footprint (walls, furniture, floor targets) is at least ``clearance_m``; of these, the
  largest set connected by collision-free moves (the main room's component) is kept.
- Views: 12 per position. Image ``j`` (0-based) of a position has heading index
  ``(start + j) mod 12`` with a seeded ``start``, so ``rotate_ccw`` (heading +30 deg, counter-
  clockwise seen from above, as in AVD where image k+1 is image k's rotate_ccw) goes to view j+1 and
  ``rotate_cw`` (heading -30 deg, clockwise seen from above with z up; checked on real AVD scenes,
  whose rotate_cw decreases atan2(z, x) of ``direction``, which is this heading) to view j-1.
- Translations: ``forward`` / ``backward`` / ``left`` / ``right`` move along the heading /
  opposite / +90 deg / -90 deg to the 8-neighbour lattice position whose direction is nearest
  (the 0.3 m axis neighbour for headings at multiples of 90 deg, the 0.42 m diagonal for the
  others, never more than 15 deg off: real AVD forward steps are 0.2-0.47 m, up to 30 deg off),
  keeping the heading; blocked when that position is not a viewpoint or the straight segment comes
  closer than ``clearance_m`` to an obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from common.errors import ConfigError
from mapping.posegraph import ACTION_NAMES
from mapping.synthetic.layout import Layout

N_HEADINGS = 12
HEADING_STEP_RAD = 2.0 * np.pi / N_HEADINGS
#: 8-neighbour lattice offsets (dcol, drow) by direction index m (m * 45 deg from +x).
_NEIGHBOURS = np.array([[1, 0], [1, 1], [0, 1], [-1, 1], [-1, 0], [-1, -1], [0, -1], [1, -1]], dtype=np.int64)
#: Raster resolution of the clearance map, metres.
CLEARANCE_RASTER_M = 0.01


@dataclass(frozen=True)
class Viewpoints:
    """Poses of a synthetic scene.

    Attributes:
        positions_xy_m: float64 (P, 2) lattice positions.
        heading_index: int64 (N,) heading index k (yaw = k * 30 deg) of each image.
        position_of: int64 (N,) position index of each image; images are position-major.
        next_image: int64 (N, len(ACTION_NAMES)) image index each AVD move reaches, -1 if blocked.
        camera_height_m: camera centre height above the floor.
    """

    positions_xy_m: np.ndarray
    heading_index: np.ndarray
    position_of: np.ndarray
    next_image: np.ndarray
    camera_height_m: float

    @property
    def n_images(self) -> int:
        return int(self.heading_index.size)

    @property
    def yaw_rad(self) -> np.ndarray:
        return self.heading_index * HEADING_STEP_RAD

    def T_world_cam(self, i: int) -> np.ndarray:
        """float64 (4, 4) camera-to-world of image i: a level OpenCV camera (x right, y down, z forward)."""
        return level_camera_pose(self.positions_xy_m[self.position_of[i]], float(self.yaw_rad[i]), self.camera_height_m)


def level_camera_pose(xy_m: np.ndarray, yaw_rad: float, height_m: float) -> np.ndarray:
    """Camera-to-world of a level camera at (x, y, height) whose optical axis has yaw `yaw_rad`."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    z = np.array([c, s, 0.0])
    y = np.array([0.0, 0.0, -1.0])
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = [float(xy_m[0]), float(xy_m[1]), float(height_m)]
    return T


class ClearanceMap:
    """Distance (metres) from any interior point to the nearest obstacle footprint or the interior's edge."""

    def __init__(self, layout: Layout) -> None:
        r = CLEARANCE_RASTER_M
        sx, sy = layout.size_m
        self.shape = (int(np.ceil(sy / r)), int(np.ceil(sx / r)))
        free = np.ones(self.shape, dtype=bool)
        for s in layout.solids:
            # Targets on surfaces lie inside their surface's footprint; only floor targets count.
            if not (s.kind in ("wall", "furniture") or (s.kind == "target" and s.surface == "floor")):
                continue
            c0, c1 = int(np.floor(s.min_xyz_m[0] / r)), int(np.ceil(s.max_xyz_m[0] / r))
            r0, r1 = int(np.floor(s.min_xyz_m[1] / r)), int(np.ceil(s.max_xyz_m[1] / r))
            free[max(r0, 0):max(r1, 0), max(c0, 0):max(c1, 0)] = False
        # Pad with obstacle so that the interior's edge counts as a wall.
        padded = np.pad(free, 1, constant_values=False)
        self.dist_m = ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * r - r / 2

    def at(self, xy_m: np.ndarray) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy_m, dtype=np.float64))
        col = np.clip((xy[:, 0] / CLEARANCE_RASTER_M).astype(np.int64), 0, self.shape[1] - 1)
        row = np.clip((xy[:, 1] / CLEARANCE_RASTER_M).astype(np.int64), 0, self.shape[0] - 1)
        inside = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] < self.shape[1] * CLEARANCE_RASTER_M) & (xy[:, 1] < self.shape[0] * CLEARANCE_RASTER_M)
        return np.where(inside, self.dist_m[row, col], -1.0)

    def segment_clear(self, a: np.ndarray, b: np.ndarray, clearance_m: float) -> bool:
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / (CLEARANCE_RASTER_M * 2))) + 1)
        pts = a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]
        return bool(np.all(self.at(pts) >= clearance_m - 1e-9))


def _neighbour_for(yaw_rad: float) -> int:
    """Index into `_NEIGHBOURS` of the direction nearest to `yaw_rad` (never a tie for 30 deg steps)."""
    return int(np.round(yaw_rad / (np.pi / 4))) % 8


def build_viewpoints(layout: Layout, rng: np.random.Generator) -> Viewpoints:
    """Lattice positions, 12 views each, and the AVD moves between them (see module docstring)."""
    p = layout.params
    step, clearance = float(p["lattice_step_m"]), float(p["clearance_m"])
    cmap = ClearanceMap(layout)
    sx, sy = layout.size_m
    # Lattice aligned to the interior's corner, centred so that the margins on both sides are equal.
    ncol = int(np.floor(sx / step)) + 1
    nrow = int(np.floor(sy / step)) + 1
    ox, oy = (sx - (ncol - 1) * step) / 2, (sy - (nrow - 1) * step) / 2
    cols, rows = np.meshgrid(np.arange(ncol), np.arange(nrow))
    xy = np.stack([ox + cols.ravel() * step, oy + rows.ravel() * step], axis=1)
    ok = cmap.at(xy) >= clearance - 1e-9
    lattice_id = -np.ones(nrow * ncol, dtype=np.int64)
    lattice_id[ok] = np.arange(int(ok.sum()))
    rc = np.stack([rows.ravel(), cols.ravel()], axis=1)[ok]
    pts = xy[ok]
    n = len(pts)
    if n == 0:
        raise ConfigError(f"preset {layout.preset!r}: no free lattice position")

    # neighbour[i, m] = position reached from position i in direction m, or -1.
    neighbour = -np.ones((n, 8), dtype=np.int64)
    for i in range(n):
        for m, (dc, dr) in enumerate(_NEIGHBOURS):
            r, c = rc[i, 0] + dr, rc[i, 1] + dc
            if 0 <= r < nrow and 0 <= c < ncol:
                j = lattice_id[r * ncol + c]
                if j >= 0 and cmap.segment_clear(pts[i], pts[j], clearance):
                    neighbour[i, m] = j
    src, m_idx = np.nonzero(neighbour >= 0)
    adj = coo_matrix((np.ones(src.size), (src, neighbour[src, m_idx])), shape=(n, n))
    n_comp, comp = connected_components(adj, directed=False)
    main = int(np.argmax(np.bincount(comp)))
    keep = np.flatnonzero(comp == main)
    renumber = -np.ones(n, dtype=np.int64)
    renumber[keep] = np.arange(keep.size)
    neighbour = neighbour[keep]
    neighbour = np.where(neighbour >= 0, renumber[np.maximum(neighbour, 0)], -1)
    pts = pts[keep]
    n = keep.size

    start = rng.integers(0, N_HEADINGS, n)
    position_of = np.repeat(np.arange(n), N_HEADINGS)
    view = np.tile(np.arange(N_HEADINGS), n)
    heading = (start[position_of] + view) % N_HEADINGS
    # image index of (position, heading index)
    image_of = np.empty((n, N_HEADINGS), dtype=np.int64)
    image_of[position_of, heading] = np.arange(n * N_HEADINGS)

    nxt = -np.ones((n * N_HEADINGS, len(ACTION_NAMES)), dtype=np.int64)
    offsets = {"forward": 0.0, "backward": np.pi, "left": np.pi / 2, "right": -np.pi / 2}
    for a, action in enumerate(ACTION_NAMES):
        if action in offsets:
            for k in range(N_HEADINGS):
                m = _neighbour_for(k * HEADING_STEP_RAD + offsets[action])
                sel = heading == k
                dest = neighbour[position_of[sel], m]
                nxt[sel, a] = np.where(dest >= 0, image_of[np.maximum(dest, 0), k], -1)
        elif action == "rotate_ccw":
            nxt[:, a] = image_of[position_of, (heading + 1) % N_HEADINGS]
        elif action == "rotate_cw":
            nxt[:, a] = image_of[position_of, (heading - 1) % N_HEADINGS]
    return Viewpoints(pts, heading.astype(np.int64), position_of.astype(np.int64), nxt, float(p["camera_height_m"]))
