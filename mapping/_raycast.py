"""Compiled kernels of `mapping.online_map`: a pose's ray fan, the cells its rays keep on a label
grid, and the bookkeeping that says which cached predicted views a map change made stale.

Hand-written on purpose: no library ray-casts a 2-D *label* grid by these rules (rays sampled every
half cell rather than traversed cell by cell, a sample outside the grid occluding, the camera's own
cell never occluding, the occluder itself kept, labels dropped after the walk). Bresenham or DDA
traversals (scikit-image `line`, OpenCV `LineIterator`) visit different cells than half-cell
samples, and a change of which cells a ray reaches changes the episodes. Each kernel here mirrors
a numpy formulation exactly (tests/mapping/test_raycast.py keeps that formulation and compares the
two on random grids and fans); the numpy one costs ~0.5 ms a pose, called for every known pose each
step.

The kernels call no compiled function of another file, so numba's own per-file cache check
(``cache=True``) is enough here (`planning._jitcache` is for the planner's cross-file inlining).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def fan_cells(x, y, cos_a, sin_a, dist, ox, oy, cell, rows, cols):  # pragma: no cover - compiled
    """int64 (R, S) flat cell of sample s of ray r (-1 outside the grid), and bool (S,) whether every
    ray's sample s lies in the camera's own cell (the flat index of (x, y)'s cell, in the grid or
    not). The float operations are numpy's, in numpy's order (the point ``x + dist * cos``, then
    ``floor((px - ox) / cell)``), so the cells are bit-for-bit `mapping.grid.GridSpec`'s."""
    own_cell = np.int64(math.floor((y - oy) / cell)) * cols + np.int64(math.floor((x - ox) / cell))
    n_r, n_s = cos_a.size, dist.size
    cells = np.empty((n_r, n_s), dtype=np.int64)
    all_own = np.ones(n_s, dtype=np.bool_)
    for r in range(n_r):
        for s in range(n_s):
            px = x + dist[s] * cos_a[r]
            py = y + dist[s] * sin_a[r]
            col = np.int64(math.floor((px - ox) / cell))
            row = np.int64(math.floor((py - oy) / cell))
            c = row * cols + col if (row >= 0 and row < rows and col >= 0 and col < cols) else np.int64(-1)
            cells[r, s] = c
            if c != own_cell:
                all_own[s] = False
    return cells, all_own


@njit(cache=True)
def kept_cells(cells, own, take, labels, drop, mark):  # pragma: no cover - compiled
    """int64 ascending distinct in-grid cells of the samples each ray keeps: the samples up to and
    including the first occluding one (an OCCLUSION cell or outside the grid, unless the sample is
    `own`), restricted to the samples `take` (bool (S,)) and to cells whose label `drop` (bool (256,))
    does not flag. `mark` is bool (n_cells,) scratch, all False, and left all False: the kept cells
    are marked, then read back in order over the marked span (cheaper than sorting them)."""
    n_r, n_s = cells.shape
    lo, hi = labels.size, -1
    for r in range(n_r):
        for s in range(n_s):
            c = cells[r, s]
            if c < 0:
                if own[s]:
                    continue
                break  # outside the grid: the ray stops (and the sample is no cell)
            lab = labels[c]
            if take[s] and not drop[lab]:
                mark[c] = True
                lo = min(lo, c)
                hi = max(hi, c)
            if lab == 1 and not own[s]:  # Label.OCCLUSION
                break
    out = np.empty(max(hi - lo + 1, 0), dtype=np.int64)
    n = 0
    for c in range(lo, hi + 1):
        if mark[c]:
            mark[c] = False
            out[n] = c
            n += 1
    return out[:n].copy()


@njit(cache=True)
def register_rays(bits, cells, pose, changed_at):  # pragma: no cover - compiled
    """Record that `pose`'s rays cross the in-grid cells of `cells` (int64 (R, S), -1 outside): bit
    `pose` of their rows of `bits` (uint64 (n_cells, W)). Returns the largest `changed_at` among
    them (-1 for none): the pose's `ray_max` now."""
    w = pose >> 6
    b = np.uint64(1) << np.uint64(pose & 63)
    latest = -1
    for c in cells.ravel():
        if c >= 0:
            bits[c, w] |= b
            latest = max(latest, changed_at[c])
    return latest


@njit(cache=True)
def mark_changed(bits, changed, ray_max, version):  # pragma: no cover - compiled
    """Set ``ray_max[p] = version`` for every registered pose p whose rays cross a `changed` cell."""
    n_w = bits.shape[1]
    acc = np.zeros(n_w, dtype=np.uint64)
    for c in changed:
        for w in range(n_w):
            acc[w] |= bits[c, w]
    for w in range(n_w):
        word = acc[w]
        p = w * 64
        while word:
            if word & np.uint64(1):
                ray_max[p] = version
            word >>= np.uint64(1)
            p += 1
