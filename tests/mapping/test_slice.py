"""Slicing: a box room's mesh cut by the band gives walls, free space, candidates and unknown."""

from __future__ import annotations

import numpy as np
import trimesh

from mapping.build_config import PosegraphSliceConfig, SliceConfig
from mapping.grid import GridSpec, Label
from mapping.slice import band_triangles, fill_enclosed, footprint_mask, slice_posegraph, slice_reconstruction


def _room_mesh() -> trimesh.Trimesh:
    """Inward-facing 3x2 m room (walls 2.5 m tall) plus a 0.4 m cube pillar reaching 1.8 m."""
    room = trimesh.creation.box(extents=[3.0, 2.0, 2.5])
    room.apply_translation([1.5, 1.0, 1.25])
    room.invert()  # normals point into the room: its free space
    pillar = trimesh.creation.box(extents=[0.4, 0.4, 1.8])
    pillar.apply_translation([2.2, 1.0, 0.9])
    m = trimesh.util.concatenate([room, pillar])
    # Subdivide so the triangles are smaller than a cell, like a TSDF mesh.
    v, f = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge=0.08)
    return trimesh.Trimesh(v, f, process=False)


def test_band_triangles_stay_in_band() -> None:
    m = _room_mesh()
    v, f = band_triangles(np.asarray(m.vertices), np.asarray(m.faces), 0.95, 1.25)
    assert len(f) > 0 and v[f].reshape(-1, 3)[:, 2].min() >= 0.95 - 1e-9 and v[f].reshape(-1, 3)[:, 2].max() <= 1.25 + 1e-9


def test_box_room_labels() -> None:
    m = _room_mesh()
    positions = np.array([[0.5, 0.5], [1.0, 1.5], [0.6, 1.4]])
    grid, info = slice_reconstruction(np.asarray(m.vertices, np.float32), np.asarray(m.faces), 0.0, positions, SliceConfig())
    spec = grid.spec

    def label_at(x, y):
        r, c = spec.world_to_cell(np.array([x, y]))
        return grid.labels[r, c]

    assert label_at(-0.05, 1.0) == Label.OCCLUSION  # west wall: behind the inner face at x = 0
    assert label_at(0.05, 1.0) != Label.OCCLUSION  # the room side of that face
    assert label_at(2.2, 1.0) == Label.OCCLUSION  # pillar inside, filled
    assert label_at(0.5, 0.5) == Label.EMPTY
    assert label_at(1.5, 0.3) == Label.CANDIDATE
    assert label_at(-0.5, 1.0) == Label.UNKNOWN  # outside: never observed
    assert info["cells_candidate"] > 0


def test_footprint_mask_overlaps_disc() -> None:
    spec = GridSpec((0.0, 0.0), 0.1, (10, 10))
    m = footprint_mask(spec, np.array([[0.55, 0.55]]), 0.15)
    # A 0.15 m disc around a cell centre overlaps its 3x3 block; the next cells lie exactly 0.15 m off.
    assert m.sum() == 9 and m[5, 5] and m[6, 6] and not m[5, 7]
    m = footprint_mask(spec, np.array([[0.5, 0.5]]), 0.15)  # on a corner: the 4x4 block (corners 0.141 m off)
    assert m.sum() == 16 and m[3, 3] and m[6, 6] and not m[6, 7]


def test_fill_enclosed_fills_only_cut_off_regions() -> None:
    occ = np.zeros((7, 9), bool)
    occ[1:6, 5:8] = True
    occ[2:5, 6] = False  # a hollow box
    free = np.zeros_like(occ)
    free[3, 1] = True
    observed = np.ones_like(occ)
    out = fill_enclosed(occ, free, observed)
    assert out[3, 6] and not out[3, 2]


def test_posegraph_grid() -> None:
    grid, info = slice_posegraph(np.array([[0.0, 0.0], [0.3, 0.0]]), PosegraphSliceConfig())
    spec = grid.spec
    r, c = spec.world_to_cell(np.array([0.15, 0.0]))
    assert grid.labels[r, c] == Label.EMPTY
    r, c = spec.world_to_cell(np.array([0.0, 0.5]))
    assert grid.labels[r, c] == Label.CANDIDATE
    assert grid.labels[0, 0] == Label.OCCLUSION and info["cells_unknown"] == 0
