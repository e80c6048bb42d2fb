"""Compiled kernels of `mapping.online_map`: a pose's ray fan, the cells its rays keep on a label
grid, and the bookkeeping that says which cached predicted views a map change made stale.

Hand-written on purpose: no library ray-casts a 2-D *label* grid by these rules (rays sampled every
half cell rather than traversed cell by cell, a sample outside the grid occluding, the camera's own
cell never occluding, the occluder itself kept, labels dropped after the walk). Bresenham or DDA
traversals (scikit-image `line`, OpenCV `LineIterator`) visit different cells than half-cell
samples, and a change of which cells a ray reaches changes the episodes. Each kernel here mirrors
a numpy formulation exactly (tests/mapping/test_raycast.py keeps that formulation and compares the
two on random grids and fans). The numpy formulation cost ~0.4 ms a fan and ~0.1-0.3 ms a view on
Home_003_2, with a Python-level staleness check per known pose each step: most of a ~17 ms step.

A fan is walked as runs of one cell (`fan_runs`, made once a pose): the same cells in half the steps.
The kernels call no compiled function of another file, so numba's own per-file cache check
(``cache=True``) is enough here (`planning._jitcache` is for the planner's cross-file inlining).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _drain(mark, lo, hi):  # pragma: no cover - compiled
    """int64 ascending cells marked in `mark[lo:hi + 1]`, clearing the marks (no sort needed)."""
    out = np.empty(max(hi - lo + 1, 0), dtype=np.int64)
    n = 0
    for c in range(lo, hi + 1):
        if mark[c]:
            mark[c] = False
            out[n] = c
            n += 1
    return out[:n].copy()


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
    return _drain(mark, lo, hi)


#: `fan_runs` flags of a run: some sample is taken; some sample up to and including the run's first
#: sample that is not `own` is taken; some sample is not `own` (an OCCLUSION cell, or outside the
#: grid, stops the ray there)
TAKE_ANY, TAKE_TO_STOP, STOPS = 1, 2, 4


@njit(cache=True)
def fan_runs(cells, own, take):  # pragma: no cover - compiled
    """Each ray's samples as runs of one cell (half-cell samples give about two a cell): int32
    (R, L) the runs' cells (-1 outside the grid), uint8 (R, L) their flags (`TAKE_ANY`, ...), int64
    (R,) runs per ray. `kept_runs` on these is `kept_cells` with `take`, in half the steps."""
    n_r, n_s = cells.shape
    run_cells = np.full((n_r, n_s), -1, dtype=np.int32)  # -1 past each ray's runs too
    flags = np.zeros((n_r, n_s), dtype=np.uint8)
    n_runs = np.zeros(n_r, dtype=np.int64)
    for r in range(n_r):
        n_runs[r] = _ray_runs(cells[r], own, take, run_cells[r], flags[r])
    width = max(1, n_runs.max()) if n_r else 1
    return run_cells[:, :width].copy(), flags[:, :width].copy(), n_runs


@njit(cache=True)
def fan_runs_at(x, y, cos_a, sin_a, dist, ox, oy, cell, rows, cols, near, take):  # pragma: no cover - compiled
    """`fan_runs` of the fan `fan_cells` gives (own samples: the `near` ones where every ray lies
    in the camera's cell), without keeping the fan's cells."""
    cells, all_own = fan_cells(x, y, cos_a, sin_a, dist[: _near_end(near)], ox, oy, cell, rows, cols)
    own = np.zeros(dist.size, dtype=np.bool_)
    own[: all_own.size] = all_own & near[: all_own.size]
    n_r, n_s = cos_a.size, dist.size
    run_cells = np.full((n_r, n_s), -1, dtype=np.int32)  # -1 past each ray's runs too
    flags = np.zeros((n_r, n_s), dtype=np.uint8)
    n_runs = np.zeros(n_r, dtype=np.int64)
    ray = np.empty(n_s, dtype=np.int64)
    for r in range(n_r):
        for s in range(n_s):
            col = np.int64(math.floor((x + dist[s] * cos_a[r] - ox) / cell))
            row = np.int64(math.floor((y + dist[s] * sin_a[r] - oy) / cell))
            ray[s] = row * cols + col if (row >= 0 and row < rows and col >= 0 and col < cols) else np.int64(-1)
        n_runs[r] = _ray_runs(ray, own, take, run_cells[r], flags[r])
    width = max(1, n_runs.max()) if n_r else 1
    return run_cells[:, :width].copy(), flags[:, :width].copy(), n_runs


@njit(cache=True)
def _near_end(near):  # pragma: no cover - compiled
    """One past the last True of `near` (0 if none)."""
    for s in range(near.size - 1, -1, -1):
        if near[s]:
            return s + 1
    return 0


@njit(cache=True, inline="always")
def _ray_runs(ray, own, take, run_cells, flags):  # pragma: no cover - compiled
    """One ray's samples (`ray`: flat cells) as runs into `run_cells`, `flags`; returns the run count."""
    k = -1
    run = np.int64(-2)  # no cell
    f = 0
    for s in range(ray.size):
        c = ray[s]
        if c != run:
            if k >= 0:
                flags[k] = f
            k += 1
            run = c
            run_cells[k] = c
            f = 0
        if take[s]:
            f |= TAKE_ANY if f & STOPS else TAKE_ANY | TAKE_TO_STOP
        if not own[s]:
            f |= STOPS
    if k >= 0:
        flags[k] = f
    return k + 1


@njit(cache=True)
def kept_runs(run_cells, flags, n_runs, labels, drop, mark):  # pragma: no cover - compiled
    """`kept_cells` of a fan given as `fan_runs` (the same cells, ascending)."""
    lo, hi = labels.size, -1
    for r in range(n_runs.size):
        for k in range(n_runs[r]):
            c = run_cells[r, k]
            f = flags[r, k]
            if c < 0:
                if f & STOPS:
                    break
                continue
            lab = labels[c]
            stops = lab == 1 and (f & STOPS) != 0  # Label.OCCLUSION
            if not drop[lab] and (f & (TAKE_TO_STOP if stops else TAKE_ANY)) != 0:
                mark[c] = True
                lo = min(lo, c)
                hi = max(hi, c)
            if stops:
                break
    return _drain(mark, lo, hi)


@njit(cache=True)
def register_rays(bits, run_cells, n_runs, pose, changed_at):  # pragma: no cover - compiled
    """Record that `pose`'s rays cross the in-grid cells of its `fan_runs`: bit `pose % 64` of
    `bits[pose // 64, c]` (uint64 (W, n_cells): one pose's word row is contiguous over the cells).
    Returns the largest `changed_at` among them (-1 for none): the pose's `ray_max` now."""
    row = bits[pose >> 6]
    b = np.uint64(1) << np.uint64(pose & 63)
    latest = -1
    for r in range(n_runs.size):
        for k in range(n_runs[r]):
            c = run_cells[r, k]
            if c >= 0:
                row[c] |= b
                latest = max(latest, changed_at[c])
    return latest


@njit(cache=True)
def mark_changed(bits, changed, ray_max, version):  # pragma: no cover - compiled
    """Set ``ray_max[p] = version`` for every registered pose p whose rays cross a `changed` cell."""
    n_w = bits.shape[0]
    for w in range(n_w):
        word = np.uint64(0)
        for c in changed:
            word |= bits[w, c]
        p = w * 64
        while word:
            if word & np.uint64(1):
                ray_max[p] = version
            word >>= np.uint64(1)
            p += 1
