from __future__ import annotations

import json
import math

import numpy as np
import pytest

from docking.estimates import backproject_box, localise_from_bearing, localise_from_depth
from mapping.avd_files import Box
from mapping.grid import GridSpec, Label, LabelledGrid
from mapping.intrinsics import CameraIntrinsics
from tests.docking.graphs import T_world_cam

K = CameraIntrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5)


def world_of_pixel(T, u, v, z):
    p = np.array([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z])
    return T[:3, :3] @ p + T[:3, 3]


def test_closest_point_is_exact_backprojection():
    T = T_world_cam(1.0, 2.0, 1.2, math.radians(30))
    depth = np.full((48, 64), 3.0, dtype=np.float32)
    depth[20:24, 40:44] = 1.5  # the object's front face
    depth[21, 42] = 1.25  # its nearest point
    depth[10:15, 10:15] = 0.0  # missing readings are ignored
    box = Box(38, 18, 46, 26, 5, 1)
    got = localise_from_depth(depth, box, K, T, percentile=0.0)
    np.testing.assert_allclose(got, world_of_pixel(T, 42, 21, 1.25), atol=1e-9)


def test_low_percentile_rejects_a_single_noisy_pixel():
    T = T_world_cam(0.0, 0.0, 1.0, 0.0)
    depth = np.zeros((48, 64), dtype=np.float32)
    depth[10:30, 10:30] = 2.0  # 400 valid pixels at 2 m
    depth[15, 15] = 0.4  # one spurious near reading
    box = (10, 10, 29, 29)
    assert np.isclose(np.linalg.norm(localise_from_depth(depth, box, K, T, percentile=0.0) - T[:3, 3]), 0.4, atol=0.05)
    p = localise_from_depth(depth, box, K, T, percentile=2.0)
    # Camera faces +x: the point's world x is its z-depth.
    assert p[0] == pytest.approx(2.0)


def test_no_valid_depth_gives_none_and_box_is_clipped():
    T = T_world_cam(0.0, 0.0, 1.0, 0.0)
    depth = np.zeros((48, 64), dtype=np.float32)
    assert localise_from_depth(depth, Box(0, 0, 63, 47, 1, 1), K, T) is None
    depth[47, 63] = 1.0
    assert backproject_box(depth, (60, 40, 200, 200), K).shape == (1, 3)
    assert localise_from_depth(depth, (60, 40, 200, 200), K, T, min_valid_px=2) is None


def test_depth_at_another_resolution_scales_box_and_intrinsics():
    T = T_world_cam(0.5, -1.0, 1.0, math.radians(-60))
    full = np.full((48, 64), 4.0, dtype=np.float32)
    full[20:22, 40:42] = 2.0
    half = full[::2, ::2].copy()  # (24, 32): pixel (20, 10) covers full-res (40..41, 20..21)
    got = localise_from_depth(half, Box(38, 18, 44, 24, 1, 1), K, T, percentile=0.0)
    Kh = K.scaled_to(32, 24)
    p = np.array([(20 - Kh.cx) / Kh.fx * 2.0, (10 - Kh.cy) / Kh.fy * 2.0, 2.0])
    np.testing.assert_allclose(got, T[:3, :3] @ p + T[:3, 3], atol=1e-9)


def _grid(labels_rc: dict[tuple[int, int], Label], shape=(10, 10), cell=0.5) -> LabelledGrid:
    labels = np.zeros(shape, dtype=np.uint8)
    for rc, lab in labels_rc.items():
        labels[rc] = lab
    return LabelledGrid(GridSpec((0.0, 0.0), cell, shape), labels)


def test_bearing_hits_first_occlusion_straight_ahead():
    # Camera at cell (4, 0) centre facing +x; an obstacle at (4, 6), a candidate behind it at (4, 8).
    grid = _grid({(4, 6): Label.OCCLUSION, (4, 8): Label.CANDIDATE})
    T = T_world_cam(0.25, 2.25, 1.0, 0.0)
    box = Box(int(K.cx) - 3, 10, int(K.cx) + 4, 30, 1, 1)  # centre column 31.5 = cx
    got = localise_from_bearing(box, K, T, grid, max_range_m=10.0)
    np.testing.assert_allclose(got[:2], [3.25, 2.25])
    assert localise_from_bearing(box, K, T, grid, max_range_m=2.5) is None  # entry at 2.75 m


def test_bearing_to_the_right_turns_clockwise_and_skips_own_cell():
    # Camera right is world -y when facing +x: a box 45 degrees right of centre looks along (1, -1).
    grid = _grid({(6, 2): Label.OCCLUSION, (3, 5): Label.CANDIDATE, (2, 6): Label.OCCLUSION})
    T = T_world_cam(1.25, 3.25, 1.0, 0.0)  # cell (6, 2), labelled OCCLUSION: skipped
    u = K.cx + K.fx * math.tan(math.radians(45))
    box = (u - 2, K.cy - 2, u + 2, K.cy + 2)
    got = localise_from_bearing(box, K, T, grid, max_range_m=10.0)
    np.testing.assert_allclose(got[:2], [2.75, 1.75])  # cell (3, 5)
    assert got[2] == pytest.approx(1.0)  # level ray


def test_bearing_leaving_the_grid_gives_none():
    grid = _grid({(0, 0): Label.CANDIDATE})
    T = T_world_cam(2.25, 2.25, 1.0, math.radians(90))
    assert localise_from_bearing((30, 22, 33, 25), K, T, grid, max_range_m=100.0) is None


def test_tiny_synthetic_scene_localisation_accuracy(tiny_scene):
    """End to end on the synthetic scene: localised point vs the ground-truth object centre."""
    scene_dir = tiny_scene
    from mapping.avd import load_scene

    scene = load_scene(scene_dir)
    objects = json.loads((scene.root / "ground_truth" / "objects.json").read_text())
    errors = []
    for obj in objects:
        iid, centre = int(obj["id"]), np.asarray(obj["centre_m"], dtype=float)
        for im in scene.images:
            for box in (b for b in im.boxes if b.instance_id == iid):
                p = localise_from_depth(scene.load_depth_m(im.name), box, scene.intrinsics, im.T_world_cam)
                assert p is not None, (obj["name"], im.name)
                # The closest surface point lies within the object's half-extent of its centre.
                errors.append(float(np.linalg.norm(p[:2] - centre[:2])))
    assert errors and max(errors) < 0.3, errors


def test_triangulate_bearings_crossing_rays():
    from docking.estimates import triangulate_bearings

    target = np.array([2.0, 1.0, 0.5])
    origins = np.array([[0.0, 0.0, 1.0], [0.0, 2.0, 1.0], [1.0, -1.0, 1.0]])
    got = triangulate_bearings(origins, target[None] - origins)
    np.testing.assert_allclose(got, target, atol=1e-9)
    # nearly parallel rays, a single ray, or a point behind a camera give nothing
    assert triangulate_bearings(origins[:2], np.array([[1.0, 0.0, 0.0], [1.0, 0.01, 0.0]])) is None
    assert triangulate_bearings(origins[:1], (target - origins[0])[None]) is None
    assert triangulate_bearings(origins[:2], np.array([[-1.0, -1.0, 0.0], [-1.0, 1.0, 0.0]])) is None


def test_bearing_and_size_range_and_wall_cap():
    """A 0.2 m object 100 px tall at fy 1000 is 2 m away, unless a wall stands nearer on the ray."""
    from docking.estimates import localise_from_bearing_and_size

    K = CameraIntrinsics(640, 480, 1000.0, 1000.0, 319.5, 239.5)
    T = T_world_cam(0.0, 0.0, 0.0, 0.0)  # camera at the origin looking along +x, level
    box = (309, 189, 330, 288)  # 100 px tall, centred
    spec = GridSpec((-1.0, -1.0), 0.1, (20, 60))
    free = LabelledGrid(spec, np.full(spec.shape, np.uint8(Label.CANDIDATE)))
    p = localise_from_bearing_and_size(box, K, T, free)
    assert p[0] == pytest.approx(2.0, abs=0.02) and abs(p[1]) < 0.02
    walled = free.labels.copy()
    walled[:, 20] = Label.OCCLUSION  # a wall at x in [1.0, 1.1)
    q = localise_from_bearing_and_size(box, K, T, LabelledGrid(spec, walled))
    assert 0.8 <= q[0] < 1.0


def test_bearing_and_size_guess_leaves_free_space():
    """A box-height guess that falls where the agent may stand (EMPTY) moves along the bearing to
    the first cell that is not free space; one already on a candidate cell stays."""
    from docking.estimates import localise_from_bearing_and_size

    K = CameraIntrinsics(640, 480, 1000.0, 1000.0, 319.5, 239.5)
    T = T_world_cam(0.0, 0.0, 0.0, 0.0)
    box = (309, 189, 330, 288)  # 100 px tall: 2 m for a 0.2 m object
    spec = GridSpec((-1.0, -1.0), 0.1, (20, 60))
    labels = np.full(spec.shape, np.uint8(Label.EMPTY))
    labels[:, 35:] = Label.CANDIDATE  # free space up to x = 2.5 m, then a table
    p = localise_from_bearing_and_size(box, K, T, LabelledGrid(spec, labels))
    assert 2.5 <= p[0] <= 2.56 and abs(p[1]) < 0.02
    labels[:, 25:] = Label.CANDIDATE  # the table starts at x = 1.5 m: the guess stays at 2 m
    q = localise_from_bearing_and_size(box, K, T, LabelledGrid(spec, labels))
    assert q[0] == pytest.approx(2.0, abs=0.02)
