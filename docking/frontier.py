"""Docking on a partly known map: how far a known pose is from the target *through the map*.

When the target is detected from far away in an unknown environment (`pipelines.methods.pomp_online`),
the known poses near it may not exist yet: the agent must explore toward it. Euclidean distance is a
poor guide there (a wall or a table between the agent and the target makes the straight line
useless), so frontier poses are ranked by a geodesic distance on the agent's own grid under the
free-space assumption: EMPTY and UNKNOWN cells are passable (unknown space optimistically free),
OCCLUSION and CANDIDATE cells are not (walls, and furniture the robot cannot drive through).

`geodesic_from_target`: metres from every cell to the target's *viewing region* — the passable
cells within `reach_m` of the target point, where a docking destination would be near enough —
by 8-connected moves of one cell (diagonals √2 cells), infinity where the passable cells do not
connect.

A move found blocked teaches the robot that it cannot pass there although the sensor saw no wall
(AVD's lattice has no pose there): `blocked_move_cells` marks the cell half a step ahead of the
blocked move, and the geodesic field avoids it.

`frontier_cost`: what standing on a known, not yet visited pose is worth when the moves out of it
are unknown: standing on it reveals its forward and backward neighbours, which lie one lattice step
(`step_m`) ahead or behind along its heading, so its cost-to-go is the smaller geodesic distance of
those two points (infinity when both fall on known OCCLUSION or off the grid).

Frames and units: world x-y in metres (the grid's frame, `mapping.grid.GridSpec`), headings in
radians CCW from world +x.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from mapping.grid import GridSpec, Label

_EMPTY = np.uint8(Label.EMPTY)
_UNKNOWN = np.uint8(Label.UNKNOWN)
_NEIGHBOURS = ((0, 1), (1, 0), (1, 1), (1, -1))  # each undirected 8-neighbour pair once


def geodesic_from_target(
    labels: np.ndarray, spec: GridSpec, target_xy_m: np.ndarray, reach_m: float, blocked: np.ndarray | None = None
) -> np.ndarray:
    """float64 (rows*cols,) geodesic metres from each cell to the target's viewing region (see the module).

    Args:
        labels: uint8 (rows, cols) the agent's labels (`mapping.grid.Label`, UNKNOWN where unobserved).
        spec: the grid's geometry.
        target_xy_m: world (2,) or (3,) target point (x-y used), metres.
        reach_m: passable cells whose centre lies within this of the target are the sources, metres.
        blocked: optional int64 flat cells impassable whatever their label (e.g. where a move was
            found blocked: the robot cannot go there although the sensor saw no wall).
    """
    rows, cols = labels.shape
    n = rows * cols
    flat = np.arange(n).reshape(rows, cols)
    lab = labels.ravel()
    passable = (lab == _EMPTY) | (lab == _UNKNOWN)
    if blocked is not None:
        passable[np.asarray(blocked, dtype=np.int64)] = False
    centres = spec.cell_to_world(spec.unflatten(flat.ravel()))
    sources = np.flatnonzero(passable & (np.hypot(*(centres - np.asarray(target_xy_m, dtype=np.float64)[None, :2]).T) <= reach_m))
    if sources.size == 0:  # nowhere to stand near the target on this map: nothing to measure from
        return np.full(n, np.inf)
    src, dst, w = [], [], []
    for dr, dc in _NEIGHBOURS:
        r0, r1 = max(0, -dr), rows - max(0, dr)
        c0, c1 = max(0, -dc), cols - max(0, dc)
        a = flat[r0:r1, c0:c1].ravel()
        b = flat[r0 + dr:r1 + dr, c0 + dc:c1 + dc].ravel()
        ok = passable[a] & passable[b]
        src.append(a[ok])
        dst.append(b[ok])
        w.append(np.full(int(ok.sum()), spec.cell_size_m * np.hypot(dr, dc)))
    graph = coo_matrix((np.concatenate(w), (np.concatenate(src), np.concatenate(dst))), shape=(n, n)).tocsr()
    d = dijkstra(graph, directed=False, indices=sources, min_only=True)
    return np.asarray(d, dtype=np.float64)


def blocked_move_cells(spec: GridSpec, xy_m: np.ndarray, heading_rad: np.ndarray, step_m: float) -> np.ndarray:
    """int64 flat cells half a lattice step ahead of P poses (world (P, 2) metres, headings (P,)
    radians) whose forward move was found blocked (pass the heading plus pi for a backward move):
    the robot cannot pass there, whatever the sensor saw."""
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    unit = np.stack([np.cos(heading_rad), np.sin(heading_rad)], axis=-1).reshape(-1, 2)
    rc = spec.world_to_cell(xy + 0.5 * step_m * unit)
    return spec.flat_index(rc[spec.contains(rc)]).astype(np.int64)


def frontier_cost(geodesic: np.ndarray, spec: GridSpec, xy_m: np.ndarray, heading_rad: np.ndarray, step_m: float) -> np.ndarray:
    """float64 (P,) cost-to-go of standing on each of P poses (see the module), metres.

    Args:
        geodesic: (rows*cols,) `geodesic_from_target`'s field, metres.
        xy_m: world (P, 2) pose positions, metres; heading_rad: (P,) their headings, radians.
        step_m: the lattice step of a forward or backward move, metres.
    """
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    unit = np.stack([np.cos(heading_rad), np.sin(heading_rad)], axis=-1).reshape(-1, 2)
    best = np.full(xy.shape[0], np.inf)
    for sign in (1.0, -1.0):
        rc = spec.world_to_cell(xy + sign * step_m * unit)
        inside = spec.contains(rc)
        cost = np.full(xy.shape[0], np.inf)
        cost[inside] = geodesic[spec.flat_index(rc[inside])]
        best = np.minimum(best, cost)
    return best
