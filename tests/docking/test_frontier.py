"""docking.frontier: the geodesic field on a partly known grid (walls and furniture impassable,
unknown space free, learnt blocked moves avoided) and the frontier poses' cost-to-go."""

from __future__ import annotations

import numpy as np

from docking.frontier import blocked_move_cells, frontier_cost, geodesic_from_target
from mapping.grid import GridSpec, Label

SPEC = GridSpec((0.0, 0.0), 0.1, (20, 20))  # 2 m x 2 m, cells of 10 cm


def _cell(x: float, y: float) -> int:
    return int(SPEC.flat_index(SPEC.world_to_cell(np.array([x, y]))))


def _walled(label: Label) -> np.ndarray:
    """EMPTY grid with a vertical bar of `label` at x in [1.0, 1.1) m from y = 0 to 1.7 m (a gap above)."""
    labels = np.full(SPEC.shape, Label.EMPTY, dtype=np.uint8)
    labels[0:17, 10] = label
    return labels


def test_open_grid_is_euclidean_within_the_8_neighbour_bound():
    labels = np.full(SPEC.shape, Label.EMPTY, dtype=np.uint8)
    geo = geodesic_from_target(labels, SPEC, np.array([0.55, 0.55]), 0.0001)
    assert geo[_cell(0.55, 0.55)] == 0.0
    straight = geo[_cell(1.55, 0.55)]
    assert np.isclose(straight, 1.0)  # ten cells along a row
    diag = geo[_cell(1.55, 1.55)]
    assert np.isclose(diag, 10 * 0.1 * np.sqrt(2))


def test_walls_and_furniture_make_the_agent_go_round_unknown_space_does_not():
    target = np.array([0.55, 0.55])  # left of the bar
    far_side = _cell(1.55, 0.55)  # right of the bar, same row
    for label in (Label.OCCLUSION, Label.CANDIDATE):
        geo = geodesic_from_target(_walled(label), SPEC, target, 0.0001)
        # round the top of the bar (y = 1.7 m): far longer than the 1 m straight line
        assert geo[far_side] > 2.0, label
        assert np.isfinite(geo[far_side])
    geo = geodesic_from_target(_walled(Label.UNKNOWN), SPEC, target, 0.0001)
    assert np.isclose(geo[far_side], 1.0)  # free-space assumption: straight through


def test_a_closed_wall_disconnects_and_no_source_gives_infinity():
    labels = np.full(SPEC.shape, Label.EMPTY, dtype=np.uint8)
    labels[:, 10] = Label.OCCLUSION
    geo = geodesic_from_target(labels, SPEC, np.array([0.55, 0.55]), 0.0001)
    assert np.isinf(geo[_cell(1.55, 0.55)]) and np.isfinite(geo[_cell(0.15, 1.85)])
    labels[:] = Label.CANDIDATE  # nowhere to stand near the target
    assert np.isinf(geodesic_from_target(labels, SPEC, np.array([0.55, 0.55]), 0.3)).all()


def test_reach_makes_every_passable_cell_near_the_target_a_source():
    labels = np.full(SPEC.shape, Label.EMPTY, dtype=np.uint8)
    geo = geodesic_from_target(labels, SPEC, np.array([1.0, 1.0]), 0.5)
    centres = SPEC.cell_to_world(SPEC.unflatten(np.arange(SPEC.n_cells)))
    inside = np.hypot(*(centres - 1.0).T) <= 0.5
    assert (geo[inside] == 0).all() and (geo[~inside] > 0).all()


def test_blocked_moves_are_learnt_as_obstacles():
    # a gap in the bar at y in [0.5, 0.6); a blocked forward move from (0.85, 0.55) facing +x closes it
    labels = _walled(Label.OCCLUSION)
    labels[5, 10] = Label.EMPTY
    target = np.array([1.55, 0.55])
    here = _cell(0.55, 0.55)
    open_geo = geodesic_from_target(labels, SPEC, target, 0.0001)
    assert np.isclose(open_geo[here], 1.0)
    cells = blocked_move_cells(SPEC, np.array([[0.85, 0.55]]), np.array([0.0]), 0.3)
    assert cells.tolist() == [_cell(1.0, 0.55)]
    closed = geodesic_from_target(labels, SPEC, target, 0.0001, cells)
    assert closed[here] > 2.0  # round the top now


def test_frontier_cost_is_the_nearer_of_the_cells_ahead_and_behind():
    labels = np.full(SPEC.shape, Label.EMPTY, dtype=np.uint8)
    geo = geodesic_from_target(labels, SPEC, np.array([1.55, 0.55]), 0.0001)
    xy = np.array([[0.55, 0.55], [0.55, 0.55]])
    cost = frontier_cost(geo, SPEC, xy, np.array([0.0, np.pi / 2]), 0.3)
    assert np.isclose(cost[0], 0.7)  # facing the target: the cell 0.3 m ahead
    assert cost[1] > cost[0]  # facing across: neither neighbour gets nearer
    labels[5, 8] = labels[5, 2] = Label.OCCLUSION  # both neighbours of the first pose are walls
    geo = geodesic_from_target(labels, SPEC, np.array([1.55, 0.55]), 0.0001)
    assert np.isinf(frontier_cost(geo, SPEC, xy[:1], np.array([0.0]), 0.3)[0])
    off = frontier_cost(geo, SPEC, np.array([[0.05, 0.05]]), np.array([np.pi]), 0.3)  # behind: inside; ahead: off the grid
    assert np.isfinite(off[0])
