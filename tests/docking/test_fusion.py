"""Fused depth estimates (`TargetLocaliser`'s ``fuse_depth``) and the re-plan rule they get in
`Docker.on_detection` (``fused``): the destination is re-picked for the fused point and kept
unless it qualifies by a worse rule or the pick is `DestinationConfig.replan_closer_m` closer."""

from __future__ import annotations

import numpy as np
import pytest

from docking.destination import DestinationConfig
from docking.docker import Docker
from docking.localiser import FUSE_GATE_M, TargetLocaliser
from tests.docking.graphs import T_world_cam
from tests.docking.test_destination import G, OTHER_CELL, SPEC, TARGET_CELL, _visibility
from tests.docking.test_localise_holes import K, _grid

#: Two frames of one object, each a uniform depth in front of a level camera 1 m up looking along
#: +x: from x = 0 the face reads at 1.5 m; from x = -1.5 at 3.1 m (a point 0.1 m farther).
FRAMES = {
    "near.jpg": (T_world_cam(0.0, 0.0, 1.0, 0.0), 1.5),
    "far.jpg": (T_world_cam(-1.5, 0.0, 1.0, 0.0), 3.1),
    "astray.jpg": (T_world_cam(0.0, 0.0, 1.0, 0.0), 1.5 + FUSE_GATE_M + 0.2),
}
BOX = (70, 50, 89, 69)  # around the optical axis


def _depth(name: str) -> np.ndarray:
    return np.full((K.height, K.width), FRAMES[name][1], dtype=np.float32)


def _read(localiser: TargetLocaliser, name: str) -> np.ndarray:
    loc = localiser.localise(name, FRAMES[name][0], BOX)
    assert loc is not None and loc.estimate == "depth"
    return loc.xyz_m


def test_fused_depth_weights_readings_by_inverse_square_range() -> None:
    fused = TargetLocaliser(K, _grid(), 4.0, _depth, fuse_depth=True)
    single = TargetLocaliser(K, _grid(), 4.0, _depth)
    near, far = _read(single, "near.jpg"), _read(single, "far.jpg")
    assert far[0] == pytest.approx(near[0] + 0.1, abs=0.01)  # one localiser alone keeps the latest
    np.testing.assert_allclose(_read(fused, "near.jpg"), near)
    w_near, w_far = 1 / 1.5**2, 1 / 3.1**2
    np.testing.assert_allclose(_read(fused, "far.jpg"), (w_near * near + w_far * far) / (w_near + w_far), atol=1e-3)


def test_a_reading_beyond_the_gate_is_not_averaged_with_the_others() -> None:
    fused = TargetLocaliser(K, _grid(), 4.0, _depth, fuse_depth=True)
    _read(fused, "near.jpg")
    _read(fused, "far.jpg")
    astray = _read(TargetLocaliser(K, _grid(), 4.0, _depth), "astray.jpg")
    np.testing.assert_allclose(_read(fused, "astray.jpg"), astray)  # the newest, alone
    # and back at the first spot, the astray reading stays out of its mean
    assert _read(fused, "near.jpg")[0] < astray[0] - FUSE_GATE_M


# Poses facing +x at x = 0.25 / 0.75 / 1.25 (0 / 4 / 8) see the target cell; cameras 1 m up. A
# target point 10 cm below the floor line needs 2.18 m for the vertical field of view (26.8 deg
# half-angle): pose 4 (2.5 m); 5 cm above, 1.88 m: pose 8 (2.0 m), where 3 cm below it lies 0.45
# deg outside the field of view (inside the held destination's slack).
VIS = _visibility({TARGET_CELL: [0, 4, 8], OTHER_CELL: [5]})
LOW, HIGH, EDGE = np.array([3.25, 0.25, -0.1]), np.array([3.25, 0.25, 0.05]), np.array([3.25, 0.25, -0.03])


@pytest.mark.parametrize("fused, expected", [(False, [4]), (True, [4, 8])])
def test_a_fused_point_moves_the_destination_a_shift_threshold_would_keep(fused: bool, expected: list[int]) -> None:
    d = Docker(G, VIS, SPEC, replan=True)
    d.on_detection(LOW, 0, fused=fused)
    d.on_detection(HIGH, 0, fused=fused)  # 0.1 m: under replan_min_shift_m
    assert [p.destination for p in d.history] == expected


def test_a_destination_that_no_longer_has_the_point_in_view_gives_way_even_to_a_farther_one() -> None:
    d = Docker(G, VIS, SPEC, replan=True, config=DestinationConfig(replan_closer_m=10.0))
    d.on_detection(HIGH, 0, fused=True)
    d.on_detection(LOW, 0, fused=True)  # pose 8 now sees it 2 deg below its image: "sees-and-faces" only
    assert [p.destination for p in d.history] == [8, 4]


@pytest.mark.parametrize("slack_deg, expected", [(1.0, [8]), (0.0, [8, 4])])
def test_the_held_destination_has_a_slightly_wider_vertical_field_of_view(slack_deg: float, expected: list[int]) -> None:
    config = DestinationConfig(keep_vertical_slack_rad=np.radians(slack_deg))
    d = Docker(G, VIS, SPEC, replan=True, config=config)
    d.on_detection(HIGH, 0, fused=True)
    d.on_detection(EDGE, 0, fused=True)  # 0.45 deg below pose 8's image: a new pick would be pose 4
    assert [p.destination for p in d.history] == expected


def test_a_destination_that_still_qualifies_stays_unless_the_pick_is_much_closer() -> None:
    d = Docker(G, VIS, SPEC, replan=True, config=DestinationConfig(replan_closer_m=0.6))
    d.on_detection(LOW, 0, fused=True)
    d.on_detection(HIGH, 0, fused=True)  # pose 8 is 0.5 m closer: less than the margin
    assert [p.destination for p in d.history] == [4]


@pytest.mark.parametrize("key, value", [("replan_closer_m", -0.1), ("keep_vertical_slack_rad", float("nan")), ("vertical_margin_rad", float("inf"))])
def test_absurd_docking_settings_are_refused(key: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"docking.{key}"):
        DestinationConfig(**{key: value})
