"""Localisation from depth with holes (a real depth camera: dark, glossy, transparent objects, the
blind side strips): the closest point of the box core, and the localiser's chain naming what it
used — ``depth``, ``depth-sparse``, then ``triangulation`` / ``box-height`` when the box has no
reading."""

from __future__ import annotations

import math

import numpy as np
import pytest

from docking.estimates import localise_from_depth, localise_in_box_core
from docking.localiser import DENSE_CORE_FRACTION, ESTIMATES, TargetLocaliser
from docking.occluder import object_layer_rank
from mapping.grid import GridSpec, Label, LabelledGrid
from mapping.intrinsics import CameraIntrinsics
from tests.docking.graphs import T_world_cam

K = CameraIntrinsics(width=160, height=120, fx=120.0, fy=120.0, cx=79.5, cy=59.5)
T = T_world_cam(0.0, 0.0, 1.0, 0.0)  # level camera 1 m up, looking along world +x
#: An object 0.2 m wide and 0.2 m tall, its front face at x = 1.5 m, centred on the optical axis.
FACE = np.array([1.5, 0.0, 1.0])


def _scene(hole_fraction: float = 0.0, seed: int = 0) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """(depth with a wall at 3 m and the object's front face, the object's tight box)."""
    depth = np.full((K.height, K.width), 3.0, dtype=np.float32)
    half_px = 0.1 * K.fx / 1.5
    c0, c1 = int(round(K.cx - half_px)), int(round(K.cx + half_px))
    r0, r1 = int(round(K.cy - half_px)), int(round(K.cy + half_px))
    face = np.zeros_like(depth, dtype=bool)
    face[r0 : r1 + 1, c0 : c1 + 1] = True
    depth[face] = 1.5
    if hole_fraction:
        holes = face & (np.random.default_rng(seed).random(depth.shape) < hole_fraction)
        depth[holes] = 0.0
    return depth, (c0, r0, c1, r1)


def _grid() -> LabelledGrid:
    spec = GridSpec((-1.0, -3.0), 0.1, (60, 60))
    labels = np.full(spec.shape, np.uint8(Label.CANDIDATE))
    labels[:, 40] = Label.OCCLUSION  # the wall at x = 3 m
    return LabelledGrid(spec, labels)


def test_core_reading_is_the_face_and_counts_its_pixels() -> None:
    depth, box = _scene()
    r = localise_in_box_core(depth, box, K, T)
    assert r.valid_fraction == 1.0 and r.core_px > 0
    np.testing.assert_allclose(r.xyz_m, FACE, atol=0.01)


def test_an_occluder_at_the_box_border_is_not_the_closest_point() -> None:
    depth, (c0, r0, c1, r1) = _scene()
    depth[r1 - 2 : r1 + 1, c0 : c1 + 1] = 1.2  # a counter edge in front of the object's base
    whole = localise_from_depth(depth, (c0, r0, c1, r1), K, T)
    assert whole[0] == pytest.approx(1.2, abs=0.01)  # the paper's closest point: the counter
    np.testing.assert_allclose(localise_in_box_core(depth, (c0, r0, c1, r1), K, T).xyz_m, FACE, atol=0.02)


@pytest.mark.parametrize("hole_fraction, expected", [(0.0, "depth"), (0.5, "depth"), (0.85, "depth-sparse")])
def test_localiser_names_the_depth_estimate(hole_fraction: float, expected: str) -> None:
    depth, box = _scene(hole_fraction)
    loc = TargetLocaliser(K, _grid(), 4.0, lambda name: depth).localise("a.jpg", T, box)
    assert loc.estimate == expected and loc.from_depth
    assert (loc.depth_valid_fraction >= DENSE_CORE_FRACTION) == (expected == "depth")
    assert np.linalg.norm(loc.xyz_m - FACE) < 0.02  # holes do not bias it


def test_transparent_object_takes_the_closest_reading_left_in_its_box() -> None:
    depth, (c0, r0, c1, r1) = _scene(hole_fraction=1.0)  # no reading on the object itself
    depth[r1 + 1 :, c0 : c1 + 1] = 1.45  # what it stands on, just in front of it
    box = (c0, r0, c1, r1 + 3)  # a box reaching a little below the object's base
    loc = TargetLocaliser(K, _grid(), 4.0, lambda name: depth).localise("a.jpg", T, box)
    assert loc.estimate == "depth-sparse" and loc.depth_valid_fraction < DENSE_CORE_FRACTION
    assert loc.xyz_m[0] == pytest.approx(1.45, abs=0.01) and abs(loc.xyz_m[1]) < 0.1


def test_no_reading_in_the_box_falls_back_to_bearings() -> None:
    depth, (c0, r0, c1, r1) = _scene()
    depth[:, : c1 + 20] = 0.0  # the box lies in the depth camera's blind side strip
    box = (c0, r0, c1, r1)
    localiser = TargetLocaliser(K, _grid(), 4.0, lambda name: depth)
    first = localiser.localise("a.jpg", T, box)
    assert first.estimate == "box-height" and not first.from_depth and first.depth_valid_fraction == 0.0
    # A second view from the side, aimed at the object's centre (1.6, 0), also without a reading
    # there: the two bearings cross at the object.
    T2 = T_world_cam(1.6, -1.2, 1.0, math.radians(90))
    second = localiser.localise("b.jpg", T2, (K.cx - 8, K.cy - 8, K.cx + 8, K.cy + 8))
    assert second.estimate == "triangulation"
    np.testing.assert_allclose(second.xyz_m[:2], [1.6, 0.0], atol=0.05)


def test_frames_without_depth_and_the_estimate_names() -> None:
    assert ESTIMATES == ("depth", "depth-sparse", "triangulation", "box-height")
    _, box = _scene()
    loc = TargetLocaliser(K, _grid(), 4.0, lambda name: None).localise("a.jpg", T, box)
    assert loc.estimate == "box-height" and loc.depth_valid_fraction == 0.0


def _half_hidden(share: float) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """The object's scene with an occluder (an armchair's seat) at 1.2 m cutting diagonally into the
    lower-right corner of its box (its edge runs into the core), hiding about `share` of the box."""
    depth, (c0, r0, c1, r1) = _scene()
    rows, cols = np.mgrid[0 : K.height, 0 : K.width]
    # the seat's edge: a line of slope -1 through the box, placed so it hides `share` of the box
    w = c1 - c0 + 1
    edge = (rows - r0) + (cols - c0) >= 2 * w * (1.0 - math.sqrt(share))
    depth[edge & (rows >= r0) & (cols >= c0)] = 1.2
    return depth, (c0, r0, c1, r1)


def test_an_occluder_cutting_into_the_core_is_skipped_with_the_layer_rule() -> None:
    """The paper's closest point (and the core's) is the seat when its edge reaches into the core;
    with `occluder_layer_m` the seat's thin nearer layer is passed over and the face is returned."""
    depth, box = _half_hidden(0.2)
    plain = localise_in_box_core(depth, box, K, T)
    assert plain.xyz_m[0] == pytest.approx(1.2, abs=0.01)  # the seat
    layered = localise_in_box_core(depth, box, K, T, occluder_layer_m=0.15)
    assert layered.xyz_m[0] == pytest.approx(1.5, abs=0.01) and abs(layered.xyz_m[1]) < 0.1
    assert (layered.core_px, layered.core_valid_px) == (plain.core_px, plain.core_valid_px)
    loc = TargetLocaliser(K, _grid(), 4.0, lambda name: depth, occluder_layer_m=0.15).localise("a.jpg", T, box)
    assert loc.estimate == "depth" and loc.xyz_m[0] == pytest.approx(1.5, abs=0.01)


def test_the_layer_rule_keeps_the_closest_point_when_the_near_layer_is_the_object() -> None:
    """No occluder, or one that covers most of the core (then nothing tells it from the object):
    the point is exactly the plain rule's."""
    for depth, box in (_scene(), _scene(hole_fraction=0.5), _half_hidden(0.9)):
        plain = localise_in_box_core(depth, box, K, T).xyz_m
        np.testing.assert_array_equal(localise_in_box_core(depth, box, K, T, occluder_layer_m=0.15).xyz_m, plain)


def testobject_layer_rank() -> None:
    """The first rank from k whose layer [r, r + layer] holds at least half the readings; k if none."""
    rng = np.array([1.20, 1.21, 1.90, 1.91, 1.92, 1.93, 2.10])
    assert object_layer_rank(rng, 0, 0.15) == 2  # 2 seat readings, then 4 of 7 on the object
    assert object_layer_rank(rng, 0, 1.0) == 0  # a thick layer holds them all
    assert object_layer_rank(np.array([1.0, 2.0, 3.0]), 0, 0.15) == 0  # no layer stands out
    assert object_layer_rank(np.array([1.0, 1.1, 1.9]), 1, 0.15) == 1  # the percentile's rank kept
