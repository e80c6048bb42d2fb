"""Hand-made pose graphs and camera poses for the docking tests."""

from __future__ import annotations

import math

import numpy as np

from mapping.posegraph import ACTION_NAMES, BLOCKED, PoseGraph

FWD, BWD, CW, CCW = (ACTION_NAMES.index(a) for a in ("forward", "backward", "rotate_cw", "rotate_ccw"))


def T_world_cam(x: float, y: float, z: float, yaw_rad: float) -> np.ndarray:
    """Camera-to-world of a level camera at (x, y, z) whose optical axis has yaw `yaw_rad`."""
    z_cam = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    y_cam = np.array([0.0, 0.0, -1.0])
    x_cam = np.cross(y_cam, z_cam)
    T = np.eye(4)
    T[:3, :3] = np.stack([x_cam, y_cam, z_cam], axis=1)
    T[:3, 3] = (x, y, z)
    return T


def lattice_graph(nx: int, ny: int, spacing_m: float = 0.5, origin=(0.0, 0.0), n_headings: int = 4) -> PoseGraph:
    """Positions on an nx × ny lattice, `n_headings` views each (heading k·2π/H, k = 0 is +x).

    Pose index ``(iy * nx + ix) * H + k``. rotate_ccw raises k, rotate_cw lowers it. forward /
    backward move one lattice step along axis-aligned headings when the neighbour exists.
    """
    H = n_headings
    n = nx * ny * H
    pos = np.zeros((n, 2))
    head = np.zeros(n)
    nxt = np.full((n, len(ACTION_NAMES)), BLOCKED, dtype=np.int32)
    pid = np.zeros(n, dtype=np.int32)

    def idx(ix: int, iy: int, k: int) -> int:
        return (iy * nx + ix) * H + k

    for iy in range(ny):
        for ix in range(nx):
            for k in range(H):
                i = idx(ix, iy, k)
                pos[i] = (origin[0] + ix * spacing_m, origin[1] + iy * spacing_m)
                head[i] = math.atan2(math.sin(2 * math.pi * k / H), math.cos(2 * math.pi * k / H))
                pid[i] = iy * nx + ix
                nxt[i, CCW] = idx(ix, iy, (k + 1) % H)
                nxt[i, CW] = idx(ix, iy, (k - 1) % H)
                if (4 * k) % H == 0:
                    q = (4 * k) // H
                    dx, dy = [(1, 0), (0, 1), (-1, 0), (0, -1)][q]
                    for col, sgn in ((FWD, 1), (BWD, -1)):
                        jx, jy = ix + sgn * dx, iy + sgn * dy
                        if 0 <= jx < nx and 0 <= jy < ny:
                            nxt[i, col] = idx(jx, jy, k)
    return PoseGraph(
        image_names=tuple(f"{i:015d}.jpg" for i in range(n)),
        position_xy_m=pos,
        camera_z_m=np.ones(n),
        heading_rad=head,
        next_pose=nxt,
        position_id=pid,
    )
