from __future__ import annotations

import math

import numpy as np

from docking.destination import DestinationConfig, choose_destination, choose_destination_detailed, poses_seeing_column
from mapping.grid import GridSpec
from mapping.visibility import VisibilityCache
from tests.docking.graphs import lattice_graph

# 5 positions along x (0.0 .. 2.0 m, y = 0.25), 4 headings each: pose = ix*4 + k, k=0 faces +x.
G = lattice_graph(5, 1, spacing_m=0.5, origin=(0.25, 0.25), n_headings=4)
SPEC = GridSpec((0.0, 0.0), 0.5, (2, 8))  # cells 0.5 m; row 0 holds the poses' y
TARGET_CELL = (0, 6)  # centre (3.25, 0.25)
OTHER_CELL = (1, 1)  # centre (0.75, 0.75)


def _visibility(seen_by: dict[tuple[int, int], list[int]]) -> VisibilityCache:
    cells = sorted(int(SPEC.flat_index(np.array(rc))) for rc in seen_by)
    dense = np.zeros((G.n_poses, len(cells)), dtype=bool)
    for rc, poses in seen_by.items():
        dense[poses, cells.index(int(SPEC.flat_index(np.array(rc))))] = True
    return VisibilityCache.from_dense(np.array(cells), dense)


def test_closest_facing_pose_among_those_seeing_the_target():
    # Facing +x (k=0) from x = 0.25, 0.75, 1.25 sees the target; x = 1.75 facing +y sees it too
    # (a wide lens, say) but does not face it; the x = 2.25 pose facing +x does not see it.
    vis = _visibility({TARGET_CELL: [0, 4, 8, 13], OTHER_CELL: [1, 5]})
    target = np.array([3.25, 0.25, 0.6])
    choice = choose_destination_detailed(target, G, vis, SPEC)
    assert (choice.pose, choice.rule) == (8, "in-view")
    assert math.isclose(choice.distance_m, 2.0)
    assert choice.heading_error_rad == 0.0


def test_target_off_candidates_snaps_to_the_nearest_candidate():
    vis = _visibility({TARGET_CELL: [0, 4], OTHER_CELL: [1, 5]})
    # (3.6, 0.4) lies in cell (0, 7), no candidate: the target cell (0, 6) is 0.38 m away.
    assert choose_destination((3.6, 0.4), G, vis, SPEC) == 4
    far = DestinationConfig(snap_radius_m=0.1)
    # Snapping refused: nobody "sees" it; the closest pose facing the point wins.
    choice = choose_destination_detailed((3.6, 0.4), G, vis, SPEC, far)
    assert choice.target_column == -1 and choice.rule == "faces" and choice.pose == 16


def test_fallbacks_when_no_seeing_pose_faces_the_target():
    vis = _visibility({TARGET_CELL: [1, 5], OTHER_CELL: [0]})  # seen only by poses facing +y
    choice = choose_destination_detailed((3.25, 0.25), G, vis, SPEC)
    assert choice.rule == "sees" and choice.pose == 5  # equal heading error, the closer one


def test_admissible_mask_and_min_distance():
    vis = _visibility({TARGET_CELL: [0, 4, 8], OTHER_CELL: [1]})
    ok = np.ones(G.n_poses, dtype=bool)
    ok[8] = False
    assert choose_destination((3.25, 0.25), G, vis, SPEC, admissible=ok) == 4
    assert choose_destination((3.25, 0.25), G, vis, SPEC, DestinationConfig(min_distance_m=2.6)) == 0


def test_poses_seeing_column_is_the_transpose():
    vis = _visibility({TARGET_CELL: [0, 4, 8], OTHER_CELL: [1, 4]})
    indptr, poses = vis.poses_seeing()
    for col in range(vis.n_candidates):
        assert poses_seeing_column(vis, col).tolist() == poses[indptr[col] : indptr[col + 1]].tolist()


def test_low_target_needs_a_pose_that_has_it_in_the_vertical_view():
    # Camera height 1 m, a target on the floor at x = 3.25. With a 50-degree vertical view (25 down),
    # pose 8 (2 m away, 26.6 deg down) cannot have it in the image; pose 4 (2.5 m, 21.8 deg) can.
    vis = _visibility({TARGET_CELL: [0, 4, 8], OTHER_CELL: [1]})
    floor = np.array([3.25, 0.25, 0.0])
    narrow = DestinationConfig(vertical_fov_rad=math.radians(50))
    choice = choose_destination_detailed(floor, G, vis, SPEC, narrow)
    assert (choice.rule, choice.pose) == ("in-view", 4)
    # No height, or the test disabled: the closest seeing, facing pose.
    assert choose_destination(floor[:2], G, vis, SPEC, narrow) == 8
    assert choose_destination(floor, G, vis, SPEC, DestinationConfig(vertical_fov_rad=0.0)) == 8
    # Nothing in view at all: fall back to the 2-D rule.
    blind = DestinationConfig(vertical_fov_rad=math.radians(10))
    assert choose_destination_detailed(floor, G, vis, SPEC, blind).rule == "sees-and-faces"


def test_vertical_test_puts_cameras_at_the_camera_plane():
    # A 54-degree vertical view (27 down): pose 8, 2 m from a floor target, has it in view at the
    # camera plane's 1 m (26.6 deg), not at its own pose's 1.03 m (27.3 deg, a pose error).
    vis = _visibility({TARGET_CELL: [0, 4, 8], OTHER_CELL: [1]})
    z = np.ones(G.n_poses)
    z[8:12] = 1.03
    noisy = type(G)(G.image_names, G.position_xy_m, z, G.heading_rad, G.next_pose, G.position_id)
    floor = np.array([3.25, 0.25, 0.0])
    cfg = DestinationConfig(vertical_fov_rad=math.radians(54))
    choice = choose_destination_detailed(floor, noisy, vis, SPEC, cfg)
    assert (choice.pose, choice.rule) == (8, "in-view")
    assert choose_destination(floor, G, vis, SPEC, cfg) == 8  # the same as with every camera at 1 m


def test_unknown_depth_counts_as_confirmed_where_the_cache_sees():
    """A pose whose depth frame has a hole at the point is confirmed by the 2-D cache; a pose the
    cache does not see is not, and a hidden pose (neither mask) is not."""
    vis = _visibility({TARGET_CELL: [0, 4, 8], OTHER_CELL: [1]})
    target = np.array([3.25, 0.25, 0.6])
    confirmed = np.zeros(G.n_poses, dtype=bool)
    confirmed[0] = True  # the farthest seeing pose has a reading
    unknown = np.zeros(G.n_poses, dtype=bool)
    unknown[[4, 12]] = True  # 4: a hole, seen by the cache; 12: a hole, not seen by it
    without = choose_destination_detailed(target, G, vis, SPEC, confirmed=confirmed)
    assert (without.pose, without.rule) == (0, "depth-confirmed")
    choice = choose_destination_detailed(target, G, vis, SPEC, confirmed=confirmed, unknown=unknown)
    assert (choice.pose, choice.rule) == (4, "depth-confirmed")


def test_views_of_one_spot_tie_on_distance_so_the_heading_decides():
    """COLMAP-like noise moves the views of one spot a few millimetres apart; the view facing the
    target must still beat one turned away that happens to be 3 mm nearer."""
    from tests.docking.graphs import lattice_graph as lattice

    g = lattice(5, 1, spacing_m=0.5, origin=(0.25, 0.25), n_headings=12)
    heading = g.heading_rad.copy()
    pos = g.position_xy_m.copy()
    # position 4 (x = 2.25): view 0 faces +x exactly; view 1 (30 degrees) is 3 mm nearer the target
    pos[4 * 12 + 1, 0] += 0.003
    noisy = type(g)(g.image_names, pos, g.camera_z_m, heading, g.next_pose, g.position_id)
    spec = GridSpec((0.0, 0.0), 0.5, (2, 8))
    cells = [int(spec.flat_index(np.array(TARGET_CELL)))]
    dense = np.zeros((g.n_poses, 1), dtype=bool)
    dense[[4 * 12, 4 * 12 + 1], 0] = True
    vis = VisibilityCache.from_dense(np.array(cells), dense)
    cfg = DestinationConfig(max_heading_error_rad=math.radians(35.0))
    choice = choose_destination_detailed(np.array([3.25, 0.25]), noisy, vis, spec, cfg)
    assert choice.pose == 4 * 12
    # Real AVD: the camera is off the turning axis, views of a spot lie ~6 cm apart; the nearer
    # view is truly nearer and wins (no mean over a spot that wide).
    pos[4 * 12 + 1, 0] += 0.057
    wide = type(g)(g.image_names, pos, g.camera_z_m, heading, g.next_pose, g.position_id)
    assert choose_destination_detailed(np.array([3.25, 0.25]), wide, vis, spec, cfg).pose == 4 * 12 + 1
