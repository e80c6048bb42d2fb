"""Depth-frame view checks: a point is seen when it projects into the frame and nothing nearer
stands in front of it."""

from __future__ import annotations

import numpy as np

from docking.view_check import depth_confirms_view, project_point
from mapping.intrinsics import CameraIntrinsics

K = CameraIntrinsics(320, 180, 178.0, 178.0, 159.5, 89.5)


def _camera_looking_along_x(x: float) -> np.ndarray:
    """Camera at (x, 0, 1) looking along +x, level (OpenCV axes: x right, y down, z forward)."""
    T = np.eye(4)
    T[:3, :3] = np.stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]], axis=1)
    T[:3, 3] = [x, 0.0, 1.0]
    return T


def test_projection_of_a_point_ahead():
    u, v, z = project_point(np.array([2.0, 0.0, 1.0]), _camera_looking_along_x(0.0), K)
    assert (u, v, z) == (K.cx, K.cy, 2.0)
    assert project_point(np.array([-2.0, 0.0, 1.0]), _camera_looking_along_x(0.0), K)[2] < 0


def test_free_view_blocked_view_and_missing_depth():
    poses = np.stack([_camera_looking_along_x(0.0)] * 3)
    frames = {
        0: np.full((180, 320), 2.0, np.float32),  # the point's own surface: seen
        1: np.full((180, 320), 1.0, np.float32),  # something 1 m nearer in front: hidden
        2: np.zeros((180, 320), np.float32),  # no reading: cannot confirm
    }
    seen = depth_confirms_view(np.array([2.0, 0.0, 1.0]), np.array([0, 1, 2]), poses, K, frames.get)
    assert seen.tolist() == [True, False, False]


def test_point_behind_or_far_outside_is_not_seen_but_edge_slack_counts():
    poses = np.stack([_camera_looking_along_x(0.0)])
    depth = {0: np.full((180, 320), 5.0, np.float32)}
    behind = depth_confirms_view(np.array([-1.0, 0.0, 1.0]), np.array([0]), poses, K, depth.get)
    far_left = depth_confirms_view(np.array([2.0, 3.0, 1.0]), np.array([0]), poses, K, depth.get)
    # 2 px below the bottom edge at 2 m: within 178 * 0.05 / 2 = 4.45 px of slack
    below = 1.0 - (90.5 + 2.0) * 2.0 / 178.0
    just_below = depth_confirms_view(np.array([2.0, 0.0, below]), np.array([0]), poses, K, depth.get)
    assert not behind[0] and not far_left[0] and just_below[0]


def test_a_hole_is_unknown_not_hidden():
    """Three answers: a reading at the point's depth (seen), only nearer readings (hidden), no
    reading in the window (unknown: a Kinect hole says nothing), and a pose without a frame."""
    from docking.view_check import HIDDEN, SEEN, UNKNOWN, depth_view_states

    poses = np.stack([_camera_looking_along_x(0.0)] * 5)
    holey = np.full((180, 320), 2.0, np.float32)
    holey[80:100, 150:170] = 0.0  # a hole around the projection (u, v) = (159.5, 89.5)
    half = np.full((180, 320), 1.0, np.float32)
    half[:, 160:] = 0.0  # the window reads only something 1 m nearer, and holes
    frames = {0: np.full((180, 320), 2.0, np.float32), 1: np.full((180, 320), 1.0, np.float32), 2: holey, 3: half}
    states = depth_view_states(np.array([2.0, 0.0, 1.0]), np.arange(5), poses, K, frames.get)
    assert states.tolist() == [SEEN, HIDDEN, UNKNOWN, HIDDEN, UNKNOWN]
    # the yes/no answer counts only a reading as a confirmation
    assert depth_confirms_view(np.array([2.0, 0.0, 1.0]), np.arange(5), poses, K, frames.get).tolist() == [True, False, False, False, False]
