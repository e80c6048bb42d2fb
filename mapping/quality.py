"""Map quality against a synthetic scene's ground truth: grid labels and the visibility matrix.

Grids built from different inputs may differ in origin and shape, but their origins are snapped to
multiples of the cell size (`GridSpec.covering`), so both are placed in one absolute cell frame
(cell ``(row, col)`` of a grid is absolute cell ``(row + oy/s, col + ox/s)``); cells outside a grid
count as UNKNOWN. Metrics:

- ``occlusion_iou``: |est OCC ∩ true OCC| / |est OCC ∪ true OCC|;
- ``candidate_precision`` / ``candidate_recall``: of the estimated CANDIDATE cells against the true;
- ``visibility_precision`` / ``visibility_recall`` / ``visibility_f1``: over the sets of
  (pose, absolute cell) pairs the two visibility matrices mark as seen — the true matrix computed
  with the same poses, field of view and range on the true grid.
"""

from __future__ import annotations

import numpy as np

from mapping.grid import Label, LabelledGrid
from mapping.visibility import VisibilityCache


def _offset(grid: LabelledGrid) -> np.ndarray:
    s = grid.spec.cell_size_m
    return np.round(np.asarray(grid.spec.origin_xy_m)[::-1] / s).astype(np.int64)  # (row, col)


def _absolute_cells(grid: LabelledGrid, label: Label) -> set[tuple[int, int]]:
    rc = grid.spec.unflatten(grid.cells_with(label)) + _offset(grid)
    return set(map(tuple, rc.tolist()))


def _prf(est: set, true: set) -> tuple[float, float, float]:
    inter = len(est & true)
    p = inter / len(est) if est else (1.0 if not true else 0.0)
    r = inter / len(true) if true else 1.0
    f = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return p, r, f


def grid_metrics(est: LabelledGrid, true: LabelledGrid) -> dict[str, float]:
    """Occlusion IoU and candidate precision/recall of `est` against `true` (same cell size)."""
    if abs(est.spec.cell_size_m - true.spec.cell_size_m) > 1e-9:
        raise ValueError(f"cell sizes differ: {est.spec.cell_size_m} vs {true.spec.cell_size_m}")
    eo, to = _absolute_cells(est, Label.OCCLUSION), _absolute_cells(true, Label.OCCLUSION)
    union = len(eo | to)
    ec, tc = _absolute_cells(est, Label.CANDIDATE), _absolute_cells(true, Label.CANDIDATE)
    p, r, _ = _prf(ec, tc)
    return {
        "occlusion_iou": len(eo & to) / union if union else 1.0,
        "candidate_precision": p,
        "candidate_recall": r,
        "cells_occlusion_est": len(eo),
        "cells_occlusion_true": len(to),
        "cells_candidate_est": len(ec),
        "cells_candidate_true": len(tc),
    }


def _visibility_pairs(vis: VisibilityCache, grid: LabelledGrid) -> np.ndarray:
    """int64 (nnz,) codes of (pose, absolute cell) pairs."""
    rows = np.repeat(np.arange(vis.n_poses, dtype=np.int64), np.diff(vis.indptr))
    rc = grid.spec.unflatten(vis.candidate_cells[vis.indices]) + _offset(grid)
    # Offsets are small (|cells| < 2^20), so one int64 packs pose and cell.
    return (rows << 42) | ((rc[:, 0] + (1 << 20)) << 21) | (rc[:, 1] + (1 << 20))


def visibility_metrics(est: VisibilityCache, est_grid: LabelledGrid, true: VisibilityCache, true_grid: LabelledGrid) -> dict[str, float]:
    """Precision, recall and F1 of the estimated (pose, cell) visibility pairs against the true ones."""
    if est.n_poses != true.n_poses:
        raise ValueError(f"pose counts differ: {est.n_poses} vs {true.n_poses}")
    e, t = _visibility_pairs(est, est_grid), _visibility_pairs(true, true_grid)
    inter = int(np.intersect1d(e, t, assume_unique=True).size)
    p = inter / e.size if e.size else (1.0 if not t.size else 0.0)
    r = inter / t.size if t.size else 1.0
    f = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return {"visibility_precision": p, "visibility_recall": r, "visibility_f1": f, "visibility_pairs_est": int(e.size), "visibility_pairs_true": int(t.size)}
