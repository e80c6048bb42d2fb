"""Computing the visibility cache L[pose, candidate] from a labelled grid and the poses (torch).

A candidate cell c is seen from pose p (camera centre ``x_p``, heading ``psi_p``) when

- its centre ``m_c`` lies inside the horizontal field of view:
  ``|wrap(atan2(m_c - x_p) - psi_p)| <= hfov / 2``;
- ``range_m[0] <= ||m_c - x_p|| <= range_m[1]``;
- the 2-D segment ``x_p -> m_c`` passes through the interior of no OCCLUSION cell other than
  the cell holding the camera (the agent stands there, so an obstacle label there is noise).

The line-of-sight term depends only on the camera position, not on the heading, and AVD has 12
headings per position: it is computed once per distinct position and shared by its poses. It is
exact (a grid traversal, not sampling): every cell the open segment enters lies on one side of a
grid line the segment crosses, so checking the two cells beside each crossing point covers all
visited cells. Work is chunked over positions so no tensor exceeds ``chunk_elements`` elements.
The device is CUDA when one is present (``device="auto"``), else the CPU.
"""

from __future__ import annotations

import math

import numpy as np

from mapping.grid import Label, LabelledGrid
from mapping.visibility import VisibilityCache


def resolve_device(device: str) -> str:
    """``auto`` → ``cuda`` if torch sees a GPU, else ``cpu``."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


def compute_visibility(
    grid: LabelledGrid,
    position_xy_m: np.ndarray,
    heading_rad: np.ndarray,
    hfov_rad: float,
    range_m: tuple[float, float],
    device: str = "auto",
    chunk_elements: int = 1 << 24,
) -> VisibilityCache:
    """The visibility cache of `grid`'s candidate cells from N poses.

    Args:
        grid: labelled grid (world x-y plane).
        position_xy_m: float (N, 2) world x-y of each camera centre, metres.
        heading_rad: float (N,) yaw of each optical axis, radians CCW from +x.
        hfov_rad: full horizontal field of view, radians.
        range_m: (min, max) distance from camera centre to cell centre, metres.
        device: torch device, or ``auto``.
        chunk_elements: bound on the elements of one line-of-sight tensor.

    Returns:
        CSR cache, rows in pose order, columns = ``grid.candidate_cells``.
    """
    import torch

    dev = torch.device(resolve_device(device))
    spec = grid.spec
    s = spec.cell_size_m
    ox, oy = spec.origin_xy_m
    rows, cols = spec.shape
    pos = np.asarray(position_xy_m, dtype=np.float64).reshape(-1, 2)
    heading = np.asarray(heading_rad, dtype=np.float64).reshape(-1)
    n = pos.shape[0]
    cand = grid.candidate_cells
    k = cand.shape[0]
    if n == 0 or k == 0:
        return VisibilityCache(cand, np.zeros(n + 1, dtype=np.int64), np.zeros(0, dtype=np.int32))

    # Grid coordinates (u along columns/x, v along rows/y), in cells.
    uv_pos = np.stack([(pos[:, 0] - ox) / s, (pos[:, 1] - oy) / s], axis=1)
    uniq, pose_to_pos = np.unique(np.round(uv_pos, 6), axis=0, return_inverse=True)
    pose_to_pos = pose_to_pos.reshape(-1)
    cand_rc = spec.unflatten(cand)
    uv_cand = np.stack([cand_rc[:, 1] + 0.5, cand_rc[:, 0] + 0.5], axis=1)

    r_min, r_max = float(range_m[0]) / s, float(range_m[1]) / s
    half_fov = 0.5 * float(hfov_rad)
    n_lines = int(math.ceil(r_max)) + 2  # grid lines one axis can cross within range

    # Occlusion lookup with a one-cell non-occluding border, so clamped indices are harmless.
    occ = np.zeros((rows + 2, cols + 2), dtype=bool)
    occ[1:-1, 1:-1] = grid.labels == np.uint8(Label.OCCLUSION)
    occ_t = torch.from_numpy(occ.reshape(-1)).to(dev)
    width = cols + 2

    dtype = torch.float64 if dev.type == "cpu" else torch.float32
    cand_t = torch.from_numpy(uv_cand).to(dev, dtype)
    heading_t = torch.from_numpy(heading).to(dev, dtype)
    m = torch.arange(n_lines, device=dev, dtype=dtype)

    pos_all = torch.from_numpy(uniq).to(dev, dtype)
    # Which candidates each distinct position has in range: (P, K), to prune columns per chunk.
    d2_all = ((cand_t[None, :, :] - pos_all[:, None, :]) ** 2).sum(-1)
    in_range_all = ((d2_all <= r_max * r_max + 1e-9) & (d2_all >= r_min * r_min - 1e-9)).cpu().numpy()
    del d2_all
    poses_of_pos = [np.flatnonzero(pose_to_pos == j) for j in range(uniq.shape[0])]
    per_pair = 4 * n_lines  # elements per (position, candidate) pair in `_line_of_sight`

    out_rows: list[np.ndarray] = []
    out_cols: list[np.ndarray] = []
    j0 = 0
    while j0 < uniq.shape[0]:
        union = in_range_all[j0].copy()
        j1 = j0 + 1
        while j1 < uniq.shape[0]:
            grown = union | in_range_all[j1]
            if (j1 + 1 - j0) * max(1, int(grown.sum())) * per_pair > chunk_elements:
                break
            union, j1 = grown, j1 + 1
        cols_np = np.flatnonzero(union)
        if cols_np.size:
            cols_sel = torch.from_numpy(cols_np).to(dev)
            q = cand_t[cols_sel]
            los = _line_of_sight(pos_all[j0:j1], q, m, occ_t, width, rows, cols)  # (P, Kc)
            poses = np.concatenate(poses_of_pos[j0:j1])
            local = torch.from_numpy(pose_to_pos[poses] - j0).to(dev)
            d = q[None, :, :] - pos_all[j0:j1][local][:, None, :]
            dist2 = (d**2).sum(-1)
            ang = torch.atan2(d[..., 1], d[..., 0]) - heading_t[torch.from_numpy(poses).to(dev)][:, None]
            ang = torch.remainder(ang + math.pi, 2 * math.pi) - math.pi
            vis = (
                (ang.abs() <= half_fov + 1e-9)
                & (dist2 <= r_max * r_max + 1e-9)
                & (dist2 >= r_min * r_min - 1e-9)
                & los[local]
            )
            qi, ci = torch.nonzero(vis, as_tuple=True)
            out_rows.append(poses[qi.cpu().numpy()])
            out_cols.append(cols_np[ci.cpu().numpy()])
        j0 = j1

    r_idx = np.concatenate(out_rows) if out_rows else np.zeros(0, dtype=np.int64)
    c_idx = np.concatenate(out_cols) if out_cols else np.zeros(0, dtype=np.int64)
    order = np.lexsort((c_idx, r_idx))
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(r_idx, minlength=n), out=indptr[1:])
    return VisibilityCache(cand.astype(np.int64), indptr, c_idx[order].astype(np.int32))


def _line_of_sight(p, q, m, occ_flat, width: int, rows: int, cols: int):
    """Bool (P, K): the open segment from each p (P, 2) to each q (K, 2) (grid units) enters no
    occluded cell except the one holding p. `occ_flat` is the bordered occlusion grid, flattened."""
    import torch

    u0, v0 = p[:, 0][:, None, None], p[:, 1][:, None, None]
    u1, v1 = q[:, 0][None, :, None], q[:, 1][None, :, None]
    start_r, start_c = torch.floor(v0), torch.floor(u0)
    blocked = torch.zeros((p.shape[0], q.shape[0]), dtype=torch.bool, device=p.device)
    for a0, a1, b0, b1, along_u in ((u0, u1, v0, v1, True), (v0, v1, u0, u1, False)):
        da = a1 - a0
        fwd = da > 0
        line = torch.where(fwd, torch.floor(a0) + 1 + m, torch.ceil(a0) - 1 - m)  # (P, K, M)
        valid = torch.where(fwd, line < a1, line > a1) & (da != 0)
        t = (line - a0) / torch.where(da == 0, torch.ones_like(da), da)
        b = torch.floor(b0 + t * (b1 - b0))
        for side in (line - 1, line):
            if along_u:
                r, c = b, side
            else:
                r, c = side, b
            own = (r == start_r) & (c == start_c)
            rr = (r + 1).clamp(0, rows + 1).long()
            cc = (c + 1).clamp(0, cols + 1).long()
            hit = occ_flat[rr * width + cc] & valid & ~own
            blocked |= hit.any(-1)
    return ~blocked
