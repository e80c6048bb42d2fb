"""Quality metrics: alignment of grids with different origins, and visibility F1."""

from __future__ import annotations

import numpy as np

from mapping.grid import GridSpec, Label, LabelledGrid
from mapping.quality import grid_metrics, visibility_metrics
from mapping.visibility import VisibilityCache


def test_identical_grids_in_different_frames_score_perfectly() -> None:
    rng = np.random.default_rng(0)
    labels = rng.choice(np.array([0, 1, 2, 255], np.uint8), size=(6, 7))
    a = LabelledGrid(GridSpec((0.0, 0.0), 0.1, (6, 7)), labels)
    padded = np.full((8, 10), 255, np.uint8)
    padded[1:7, 2:9] = labels
    b = LabelledGrid(GridSpec((-0.2, -0.1), 0.1, (8, 10)), padded)
    g = grid_metrics(a, b)
    assert g["occlusion_iou"] == 1.0 and g["candidate_precision"] == 1.0 and g["candidate_recall"] == 1.0
    dense = rng.random((3, len(a.candidate_cells))) < 0.5
    va = VisibilityCache.from_dense(a.candidate_cells, dense)
    vb = VisibilityCache.from_dense(b.candidate_cells, dense)
    assert visibility_metrics(va, a, vb, b)["visibility_f1"] == 1.0


def test_known_iou_and_f1() -> None:
    t = np.full((1, 4), np.uint8(Label.CANDIDATE))
    t[0, :2] = Label.OCCLUSION
    e = np.full((1, 4), np.uint8(Label.CANDIDATE))
    e[0, 1:3] = Label.OCCLUSION
    spec = GridSpec((0.0, 0.0), 0.1, (1, 4))
    g = grid_metrics(LabelledGrid(spec, e), LabelledGrid(spec, t))
    assert abs(g["occlusion_iou"] - 1 / 3) < 1e-12
    assert g["candidate_precision"] == 0.5 and g["candidate_recall"] == 0.5
