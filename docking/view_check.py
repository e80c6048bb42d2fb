"""Which poses really see a 3-D point, checked against their own depth frames.

The visibility cache is 2-D: low furniture below the z-band does not block it, so a pose can "see"
a target's cell while a counter hides the object itself. AVD captured a depth frame at every pose,
so a candidate destination can be checked directly: project the point into the pose's camera; it
is seen if it falls inside the image and the depth there is not much nearer than the point
(nothing in front of it). Pure numpy; frames are read through a caller-supplied loader.

A real depth camera leaves holes (Kinect v2: nothing nearer than 0.5 m, dark or glossy surfaces,
depth edges; `mapping.synthetic.sensors`), so a frame has three answers, not two
(`depth_view_states`): `SEEN` (a reading at the point's depth or beyond), `HIDDEN` (readings, all
nearer: something stands in front) and `UNKNOWN` (no reading at all where the point projects: the
frame says nothing either way). Counting a hole as "not seen" rejected the very views a docking
destination wants: an object 0.4 m ahead is always a hole to a Kinect, while a pose turned 20
degrees away reads the wall beside it and "confirms" (on the easy synthetic kinect scene, single-
detection docking landed in the success set 0.61 of the time instead of 0.98 with ideal depth).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from mapping.intrinsics import CameraIntrinsics


def project_point(xyz_world: np.ndarray, T_world_cam: np.ndarray, intrinsics: CameraIntrinsics) -> tuple[float, float, float]:
    """Pixel (u, v) and z-depth (metres) of a world point in a camera; z <= 0 means behind it."""
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    p = R.T @ (np.asarray(xyz_world, dtype=np.float64) - t)
    if p[2] <= 1e-9:
        return float("nan"), float("nan"), float(p[2])
    u, v = intrinsics.project(p)
    return u, v, float(p[2])


#: `depth_view_states`' answers.
SEEN, HIDDEN, UNKNOWN = 1, 0, -1


def depth_confirms_view(xyz_world: np.ndarray, candidates: np.ndarray, camera_poses: np.ndarray, intrinsics: CameraIntrinsics,
                        load_depth_m: Callable[[int], np.ndarray | None], **tolerances: float) -> np.ndarray:
    """bool (len(candidates),): whether each candidate pose's depth frame shows the point
    (`depth_view_states` is `SEEN`, with its `tolerances`; a hole is not a confirmation)."""
    return depth_view_states(xyz_world, candidates, camera_poses, intrinsics, load_depth_m, **tolerances) == SEEN


def depth_view_states(
    xyz_world: np.ndarray,
    candidates: np.ndarray,
    camera_poses: np.ndarray,
    intrinsics: CameraIntrinsics,
    load_depth_m: Callable[[int], np.ndarray | None],
    tolerance_m: float = 0.15,
    window_px: int = 2,
    extent_m: float = 0.05,
) -> np.ndarray:
    """int8 (len(candidates),): what each candidate pose's depth frame says about the point:
    `SEEN`, `HIDDEN` (also: behind the camera, outside the image) or `UNKNOWN` (it projects
    into the image but the window there has no reading, or the pose has no depth frame).

    Args:
        xyz_world: (3,) world point, metres.
        candidates: int pose indices to check.
        camera_poses: (N, 4, 4) T_world_cam per pose.
        intrinsics: colour intrinsics (depth registered to colour; rescaled if the frame differs).
        load_depth_m: pose index → float (H, W) z-depth in metres (0 = missing), or None.
        tolerance_m: the frame may read this much nearer than the point and still count as
            seeing it (the point is the object's near surface, localised from another view).
        window_px: half-size of the pixel window read around the projection; the farthest valid
            reading wins, so one foreground pixel at the object's edge does not hide it.
        extent_m: the point stands for an object this large around it, metres: a projection up
            to ``f * extent_m / z`` pixels outside the image still counts (the object reaches
            into the frame) and is read at the nearest border pixel. The localised point is the
            object's nearest surface point seen from another pose, so without this slack an
            object at the bottom edge of a frame (objects on the floor, seen from afar) is lost.
    """
    out = np.full(len(candidates), HIDDEN, dtype=np.int8)
    for k, pose in enumerate(np.asarray(candidates, dtype=np.int64)):
        u, v, z = project_point(xyz_world, camera_poses[pose], intrinsics)
        if not z > 0:
            continue
        mu, mv = intrinsics.fx * extent_m / z, intrinsics.fy * extent_m / z
        if not (-mu <= u < intrinsics.width + mu and -mv <= v < intrinsics.height + mv):
            continue
        u = min(max(u, 0.0), intrinsics.width - 1.0)
        v = min(max(v, 0.0), intrinsics.height - 1.0)
        depth = load_depth_m(int(pose))
        if depth is None:
            out[k] = UNKNOWN
            continue
        sy, sx = depth.shape[0] / intrinsics.height, depth.shape[1] / intrinsics.width
        r, c = int(v * sy), int(u * sx)
        win = depth[max(0, r - window_px) : r + window_px + 1, max(0, c - window_px) : c + window_px + 1]
        valid = win[win > 0]
        # Missing depth (0) says nothing either way: only a reading can confirm or contradict.
        if valid.size == 0:
            out[k] = UNKNOWN
        else:
            out[k] = SEEN if float(valid.max()) >= z - tolerance_m else HIDDEN
    return out


def depth_view_check(
    camera_poses: np.ndarray, intrinsics: CameraIntrinsics, load_depth_m: Callable[[int], np.ndarray | None]
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A `docking.docker.Docker` view check, ``(xyz, candidate poses) -> int8 states``
    (`depth_view_states`), over the poses' depth frames (`camera_poses`: float (N, 4, 4)
    ``T_world_cam`` in pose order)."""

    def check(xyz_world: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        return depth_view_states(xyz_world, candidates, camera_poses, intrinsics, load_depth_m)

    return check
