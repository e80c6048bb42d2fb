"""Synthetic scenes for the planner's tests and benchmark (no dataset needed).

`lattice_scene` builds an AVD-like scene without the dataset: viewpoints on a square lattice inside a room
with box obstacles, 12 headings per position, forward/backward/left/right moves to the lattice
neighbour closest to the heading's direction (within 30 degrees), rotations of ±30 degrees, and
a visibility cache from a horizontal field of view, a range limit and 2-D line of sight through
the obstacle cells. Candidate cells are the cells that are neither obstacle nor within
`clearance_m` of a viewpoint. Everything is deterministic given `seed`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from mapping.posegraph import BLOCKED, PoseGraph
from mapping.visibility import VisibilityCache


@dataclass(frozen=True)
class SyntheticScene:
    """A synthetic scene: its pose graph, visibility cache and grid.

    Attributes:
        pose_graph: the poses and moves.
        visibility: candidate cells seen from each pose.
        occupied: bool (rows, cols) obstacle cells; cell (r, c) has centre
            ((c + 0.5) * cell_m, (r + 0.5) * cell_m) in metres.
        cell_m: grid cell size, metres.
    """

    pose_graph: PoseGraph
    visibility: VisibilityCache
    occupied: np.ndarray
    cell_m: float


def lattice_scene(
    nx: int = 13,
    ny: int = 10,
    spacing_m: float = 0.3,
    cell_m: float = 0.05,
    margin_m: float = 0.6,
    n_headings: int = 12,
    fov_rad: float = np.deg2rad(60.0),
    min_range_m: float = 0.2,
    max_range_m: float = 3.5,
    n_obstacles: int = 4,
    clearance_m: float = 0.12,
    seed: int = 0,
) -> SyntheticScene:
    """A room with an nx × ny viewpoint lattice (minus those inside obstacles), see the module doc."""
    rng = np.random.default_rng(seed)
    width_m = (nx - 1) * spacing_m + 2 * margin_m
    height_m = (ny - 1) * spacing_m + 2 * margin_m
    cols, rows = int(round(width_m / cell_m)), int(round(height_m / cell_m))
    occupied = np.zeros((rows, cols), dtype=bool)
    occupied[[0, -1], :] = True
    occupied[:, [0, -1]] = True
    for _ in range(n_obstacles):  # furniture-sized boxes
        w, h = rng.uniform(0.3, 0.9, size=2)
        x0, y0 = rng.uniform(margin_m, width_m - margin_m - w), rng.uniform(margin_m, height_m - margin_m - h)
        occupied[int(y0 / cell_m) : int((y0 + h) / cell_m), int(x0 / cell_m) : int((x0 + w) / cell_m)] = True

    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    lattice_xy = np.stack([margin_m + gx.ravel() * spacing_m, margin_m + gy.ravel() * spacing_m], axis=1)
    lattice_rc = np.stack([gy.ravel(), gx.ravel()], axis=1)
    free = ~occupied[(lattice_xy[:, 1] / cell_m).astype(int), (lattice_xy[:, 0] / cell_m).astype(int)]
    pos_xy, pos_rc = lattice_xy[free], lattice_rc[free]
    n_pos = len(pos_xy)
    pos_index = -np.ones((ny, nx), dtype=np.int64)
    pos_index[pos_rc[:, 0], pos_rc[:, 1]] = np.arange(n_pos)

    headings = np.arange(n_headings) * (2 * np.pi / n_headings)
    n = n_pos * n_headings
    pose_pos = np.repeat(np.arange(n_pos), n_headings)
    pose_head = np.tile(np.arange(n_headings), n_pos)
    heading_rad = np.angle(np.exp(1j * headings[pose_head]))
    # 8-neighbour steps of the lattice and their directions
    steps = np.array([(0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1)])  # (drow, dcol)
    step_dir = np.arctan2(steps[:, 0], steps[:, 1])

    def move(pose: np.ndarray, offset_rad: float) -> np.ndarray:
        want = headings[pose_head[pose]] + offset_rad
        diff = np.abs(np.angle(np.exp(1j * (want[:, None] - step_dir[None, :]))))
        k = diff.argmin(axis=1)
        ok = diff[np.arange(len(k)), k] <= np.deg2rad(30.0) + 1e-9
        r = pos_rc[pose_pos[pose], 0] + steps[k, 0]
        c = pos_rc[pose_pos[pose], 1] + steps[k, 1]
        inside = ok & (r >= 0) & (r < ny) & (c >= 0) & (c < nx)
        target = np.full(len(pose), BLOCKED, dtype=np.int64)
        tp = pos_index[np.clip(r, 0, ny - 1), np.clip(c, 0, nx - 1)]
        valid = inside & (tp >= 0)
        target[valid] = tp[valid] * n_headings + pose_head[pose][valid]
        return target

    poses = np.arange(n)
    next_pose = np.stack(
        [
            move(poses, 0.0),
            move(poses, np.pi),
            move(poses, np.pi / 2),
            move(poses, -np.pi / 2),
            pose_pos * n_headings + (pose_head - 1) % n_headings,
            pose_pos * n_headings + (pose_head + 1) % n_headings,
        ],
        axis=1,
    ).astype(np.int32)
    graph = PoseGraph(
        image_names=tuple(f"{p:06d}{h:02d}.jpg" for p, h in zip(pose_pos, pose_head)),
        position_xy_m=pos_xy[pose_pos].astype(np.float64),
        camera_z_m=np.full(n, 1.2),
        heading_rad=heading_rad.astype(np.float64),
        next_pose=next_pose,
        position_id=pose_pos.astype(np.int32),
    )

    rr, cc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    centres = np.stack([(cc.ravel() + 0.5) * cell_m, (rr.ravel() + 0.5) * cell_m], axis=1)
    near = np.zeros(rows * cols, dtype=bool)
    for xy in pos_xy:
        near |= np.hypot(centres[:, 0] - xy[0], centres[:, 1] - xy[1]) < clearance_m
    candidate = ~occupied.ravel() & ~near
    cells = np.flatnonzero(candidate).astype(np.int64)
    indptr, indices = _visibility(
        graph.position_xy_m, graph.heading_rad, centres[cells], occupied, cell_m,
        fov_rad / 2, min_range_m, max_range_m,
    )  # fmt: skip
    return SyntheticScene(graph, VisibilityCache(cells, indptr, indices), occupied, cell_m)


@njit(cache=True)
def _visibility(pose_xy, heading, cell_xy, occupied, cell_m, half_fov, min_r, max_r):
    n = pose_xy.shape[0]
    k = cell_xy.shape[0]
    rows, cols = occupied.shape
    indptr = np.zeros(n + 1, dtype=np.int64)
    out = np.empty(n * 64, dtype=np.int32)
    nnz = 0
    step = cell_m * 0.5
    for p in range(n):
        px, py = pose_xy[p, 0], pose_xy[p, 1]
        for j in range(k):
            dx, dy = cell_xy[j, 0] - px, cell_xy[j, 1] - py
            d = np.sqrt(dx * dx + dy * dy)
            if d < min_r or d > max_r:
                continue
            ang = np.arctan2(dy, dx) - heading[p]
            ang = np.arctan2(np.sin(ang), np.cos(ang))
            if abs(ang) > half_fov:
                continue
            m = int(d / step)
            blocked = False
            for i in range(1, m):  # sample the segment, stopping short of the cell itself
                t = i / m
                r = int((py + t * dy) / cell_m)
                c = int((px + t * dx) / cell_m)
                if 0 <= r < rows and 0 <= c < cols and occupied[r, c]:
                    blocked = True
                    break
            if blocked:
                continue
            if nnz == out.shape[0]:
                bigger = np.empty(2 * out.shape[0], dtype=np.int32)
                bigger[:nnz] = out[:nnz]
                out = bigger
            out[nnz] = j
            nnz += 1
        indptr[p + 1] = nnz
    return indptr, out[:nnz].copy()
