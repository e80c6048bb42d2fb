"""Computing the visibility cache L[pose, candidate] from a labelled grid and the poses (torch).

A candidate cell c is seen from pose p (camera centre ``x_p``, heading ``psi_p``) when

- its centre ``m_c`` lies inside the horizontal field of view:
  ``|wrap(atan2(m_c - x_p) - psi_p)| <= hfov / 2``;
- ``range_m[0] <= ||m_c - x_p|| <= range_m[1]``;
- the 2-D segment ``x_p -> m_c`` passes through the interior of no OCCLUSION cell other than
  the cell holding the camera (the agent stands there, so an obstacle label there is noise).

The line-of-sight term depends only on the camera position, not on the heading, and AVD has 12
headings per position: it is computed once per distinct position and shared by its poses. It is
exact (a grid traversal, not sampling): the open segment enters every cell after the camera's
through a grid line, so checking the cell just beyond each crossing point covers all visited
cells but the camera's own.

Memory is bounded by ``chunk_elements``, working over positions in chunks: the range pre-pass in
blocks of positions whose float64 (positions x candidates x 2) offsets hold at most that many
elements, and the line-of-sight trace in groups of positions whose (positions x candidates in
range x 2 x grid lines) do, so each of its per-axis (positions x candidates x grid lines) tensors
holds at most half of it. A position is never split: one whose own block or trace exceeds the
bound is computed alone, over it. The field-of-view and range tensors of a group are (poses x
candidates in range x 2), within the bound while a position has no more poses than the trace
has grid lines (AVD: 12 headings; 42 lines at a 4 m range and 0.1 m cells).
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
    threads: int = 1,
    position_id: np.ndarray | None = None,
) -> VisibilityCache:
    """The visibility cache of `grid`'s candidate cells from N poses.

    Args:
        grid: labelled grid (world x-y plane).
        position_xy_m: float (N, 2) world x-y of each camera centre, metres.
        heading_rad: float (N,) yaw of each optical axis, radians CCW from +x.
        hfov_rad: full horizontal field of view, radians.
        range_m: (min, max) distance from camera centre to cell centre, metres.
        device: torch device, or ``auto``.
        chunk_elements: bound on the elements of one chunk of work (see the module docstring).
        threads: torch CPU threads while computing (0 = leave torch's setting); one thread is
            faster than an oversubscribed pool on a small shared machine.
        position_id: optional int (N,) physical position of each pose (`PoseGraph.position_id`).
            When given, line of sight is traced once per position from the mean of its camera
            centres (real AVD's views of one spot differ by centimetres); field of view and range
            still use each camera's own centre. Without it, poses share a trace only when their
            centres coincide.

    Returns:
        CSR cache, rows in pose order, columns = ``grid.candidate_cells``.
    """
    import torch

    previous = torch.get_num_threads()
    if threads > 0:
        torch.set_num_threads(threads)
    try:
        return _compute(grid, position_xy_m, heading_rad, hfov_rad, range_m, device, chunk_elements, position_id)
    finally:
        torch.set_num_threads(previous)


def _compute(grid, position_xy_m, heading_rad, hfov_rad, range_m, device, chunk_elements, position_id) -> VisibilityCache:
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
    if position_id is None:
        uniq, pose_to_pos = np.unique(np.round(uv_pos, 6), axis=0, return_inverse=True)
        pose_to_pos = pose_to_pos.reshape(-1)
    else:
        _, pose_to_pos = np.unique(np.asarray(position_id).reshape(-1), return_inverse=True)
        pose_to_pos = pose_to_pos.reshape(-1)
        counts = np.bincount(pose_to_pos)
        uniq = np.stack([np.bincount(pose_to_pos, uv_pos[:, k]) / counts for k in (0, 1)], axis=1)
    uv_own = uv_pos  # FOV and range from each camera's own centre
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

    dtype = torch.float32
    cand_t = torch.from_numpy(uv_cand).to(dev, dtype)
    cand64 = torch.from_numpy(uv_cand).to(dev, torch.float64)
    heading_t = torch.from_numpy(heading).to(dev, torch.float64)
    m = torch.arange(n_lines, device=dev, dtype=dtype)

    pos_all = torch.from_numpy(uniq).to(dev, dtype)
    pos64 = torch.from_numpy(uniq).to(dev, torch.float64)
    own64 = torch.from_numpy(uv_own).to(dev, torch.float64)
    # Which candidates each distinct position has in range: (P, K), to prune columns per chunk.
    # (Pruning is from the shared trace origin; `slack` covers cameras a little off it.)
    slack = float(np.max(np.linalg.norm(uv_own - uniq[pose_to_pos], axis=1))) + 1e-6
    hi, lo = (r_max + slack) ** 2, max(0.0, r_min - slack) ** 2
    in_range_all = np.empty((uniq.shape[0], k), dtype=bool)
    block = max(1, chunk_elements // (2 * k))  # positions per block of (block, K, 2) offsets
    for b0 in range(0, uniq.shape[0], block):
        d2 = ((cand64[None, :, :] - pos64[b0 : b0 + block, None, :]) ** 2).sum(-1)
        in_range_all[b0 : b0 + block] = ((d2 <= hi) & (d2 >= lo)).cpu().numpy()
    poses_of_pos = [np.flatnonzero(pose_to_pos == j) for j in range(uniq.shape[0])]
    per_pair = 2 * n_lines  # elements per (position, candidate) pair in `_line_of_sight`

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
            d = cand64[cols_sel][None, :, :] - own64[torch.from_numpy(poses).to(dev)][:, None, :]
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
    occluded cell except the one holding p. `occ_flat` is the bordered occlusion grid, flattened.

    A straight segment leaves the start cell and enters each further cell exactly once, through a
    grid line; so the cells to check are those just beyond each crossing, in the direction of
    travel: for the m-th vertical line crossed, column ``floor(u0) + 1 + m`` (or ``floor(u0) - m - 1``
    going left) at row ``floor(v(t))``; likewise for horizontal lines.
    """
    import torch

    blocked = torch.zeros((p.shape[0], q.shape[0]), dtype=torch.bool, device=p.device)
    for axis in (0, 1):
        a0, a1 = p[:, axis][:, None, None], q[:, axis][None, :, None]
        b0, b1 = p[:, 1 - axis][:, None, None], q[:, 1 - axis][None, :, None]
        fa0 = torch.floor(a0)
        n_cross = (torch.floor(a1) - fa0).abs()  # (P, K, 1): lines crossed along this axis
        fwd = a1 > a0
        line = torch.where(fwd, fa0 + 1 + m, fa0 - m)  # (P, K, M)
        da = a1 - a0
        t = (line - a0) / torch.where(da == 0, torch.ones_like(da), da)
        b = torch.floor(b0 + t * (b1 - b0)).clamp_(-1, (rows if axis == 0 else cols)).long() + 1
        nxt = (torch.where(fwd, line, line - 1).clamp_(-1, (cols if axis == 0 else rows)).long() + 1)
        flat = b * width + nxt if axis == 0 else nxt * width + b
        hit = occ_flat[flat] & (m < n_cross)
        blocked |= hit.any(-1)
    return ~blocked
