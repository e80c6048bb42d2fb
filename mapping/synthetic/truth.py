"""The true labelled grid of a synthetic scene, computed from its exact geometry.

Given ``ground_truth/scene.json`` (solids, rooms, viewpoint positions) and a z-band:

- OCCLUSION: every cell whose square overlaps (with positive area) the footprint of a wall or a
  piece of furniture whose z-extent intersects the band ``(lo, hi)`` — a box's rectangle, a
  cylinder's disc. Targets are left out by default: they are the hidden state the search looks
  for, and at the default band they lie wholly below it anyway (their tops are capped just under
  0.95 m); ``include_targets=True`` adds those that the band cuts.
- EMPTY: cells whose square overlaps the agent's footprint disc (radius ``footprint_radius_m``)
  at some viewpoint position, plus the cell holding each viewpoint, where not OCCLUSION. With the
  0.3 m lattice and 0.15 m radius the discs' cells join up into the free space the agent crosses.
- CANDIDATE: the remaining cells whose centre lies inside the apartment interior (the union of the
  room rectangles), whether or not some view happens to see them.
- UNKNOWN: everything else (outside the apartment).

The grid covers the walls' extent with `GridSpec.covering` (origin snapped to the cell size,
2-cell margin), so grids of one scene at different bands line up cell for cell.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from common.errors import DataError
from common.json_files import read_json_file
from mapping.grid import GridSpec, Label, LabelledGrid

DEFAULT_BAND_M = (0.95, 1.25)


def load_scene_json(scene: str | Path | dict[str, Any]) -> dict[str, Any]:
    """A scene description: a dict as is, a path to scene.json, or a scene folder (its ground_truth/scene.json)."""
    if isinstance(scene, dict):
        return scene
    path = Path(scene)
    if path.is_dir():
        path = path / "ground_truth" / "scene.json"
    return read_json_file(path, DataError, "ground truth")


def _box_cells(spec: GridSpec, lo_xy: np.ndarray, hi_xy: np.ndarray) -> tuple[slice, slice]:
    """Row and column slices of the cells whose squares overlap the open rectangle (lo, hi)."""
    s, (ox, oy) = spec.cell_size_m, spec.origin_xy_m
    eps = 1e-9
    c0 = int(np.floor((lo_xy[0] - ox) / s + eps))
    c1 = int(np.ceil((hi_xy[0] - ox) / s - eps))
    r0 = int(np.floor((lo_xy[1] - oy) / s + eps))
    r1 = int(np.ceil((hi_xy[1] - oy) / s - eps))
    rows, cols = spec.shape
    return slice(max(r0, 0), max(min(r1, rows), 0)), slice(max(c0, 0), max(min(c1, cols), 0))


def _disc_mask(spec: GridSpec, centre: np.ndarray, radius: float) -> np.ndarray:
    """Boolean grid of cells whose squares overlap the open disc (distance centre→square < radius)."""
    rows, cols = spec.shape
    s, (ox, oy) = spec.cell_size_m, spec.origin_xy_m
    x0 = ox + np.arange(cols) * s
    y0 = oy + np.arange(rows) * s
    dx = np.maximum(np.maximum(x0 - centre[0], centre[0] - (x0 + s)), 0.0)
    dy = np.maximum(np.maximum(y0 - centre[1], centre[1] - (y0 + s)), 0.0)
    return (dy[:, None] ** 2 + dx[None, :] ** 2) < radius**2 - 1e-12


def true_grid(
    scene: str | Path | dict[str, Any],
    band_m: tuple[float, float] = DEFAULT_BAND_M,
    cell_size_m: float = 0.1,
    footprint_radius_m: float | None = None,
    include_targets: bool = False,
) -> LabelledGrid:
    """The true labelled grid of a synthetic scene at z-band `band_m` (metres above the floor).

    Args:
        scene: scene.json as a dict, its path, or the scene folder.
        band_m: (lo, hi) heights of the horizontal cut, metres above the floor (floor_z_m = 0).
        cell_size_m: grid cell edge, metres.
        footprint_radius_m: agent footprint radius growing the viewpoints into EMPTY cells; None
            takes the scene's ``footprint_radius_m``.
        include_targets: also let targets cut by the band occlude (see module docstring).
    """
    sj = load_scene_json(scene)
    lo_z, hi_z = float(band_m[0]), float(band_m[1])
    if not hi_z > lo_z:
        raise ValueError(f"band_m {band_m} must have lo < hi")
    radius = float(sj["footprint_radius_m"] if footprint_radius_m is None else footprint_radius_m)
    floor_z = float(sj.get("floor_z_m", 0.0))
    solids = sj["solids"]
    walls = [s for s in solids if s["kind"] == "wall"]
    lo_xy = np.min([s["min_xyz_m"][:2] for s in walls], axis=0)
    hi_xy = np.max([s["max_xyz_m"][:2] for s in walls], axis=0)
    spec = GridSpec.covering(lo_xy, hi_xy, cell_size_m)
    rows, cols = spec.shape

    occ = np.zeros(spec.shape, dtype=bool)
    kinds = {"wall", "furniture"} | ({"target"} if include_targets else set())
    for s in solids:
        if s["kind"] not in kinds:
            continue
        z0, z1 = s["min_xyz_m"][2] - floor_z, s["max_xyz_m"][2] - floor_z
        if not (z1 > lo_z and z0 < hi_z):
            continue
        mn, mx = np.asarray(s["min_xyz_m"][:2], dtype=np.float64), np.asarray(s["max_xyz_m"][:2], dtype=np.float64)
        if s["shape"] == "cylinder":
            occ |= _disc_mask(spec, (mn + mx) / 2, float(min(mx - mn) / 2))
        else:
            occ[_box_cells(spec, mn, mx)] = True

    centres = spec.cell_to_world(np.stack(np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij"), axis=-1))
    empty = np.zeros(spec.shape, dtype=bool)
    views = np.asarray(sj["viewpoints_xy_m"], dtype=np.float64).reshape(-1, 2)
    for v in views:
        empty |= _disc_mask(spec, v, radius)
    rc = spec.world_to_cell(views)
    inside = spec.contains(rc)
    empty[rc[inside, 0], rc[inside, 1]] = True

    interior = np.zeros(spec.shape, dtype=bool)
    for room in sj["interior"]["rooms"]:
        (x0, y0), (x1, y1) = room["min_xy_m"], room["max_xy_m"]
        interior |= (centres[..., 0] >= x0) & (centres[..., 0] < x1) & (centres[..., 1] >= y0) & (centres[..., 1] < y1)

    labels = np.full(spec.shape, np.uint8(Label.UNKNOWN), dtype=np.uint8)
    labels[interior] = np.uint8(Label.CANDIDATE)
    labels[empty] = np.uint8(Label.EMPTY)
    labels[occ] = np.uint8(Label.OCCLUSION)
    return LabelledGrid(spec, labels)
