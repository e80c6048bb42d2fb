"""Pinhole camera intrinsics: the type, AVD's Kinect v2 colour values, and the one way to rescale them.

AVD's colour camera (a Kinect v2: 1920x1080 colour, depth registered to it) is defined once
here, at its native 1920x1080, as `AVD_KINECT_1080P`; every other size comes from
`CameraIntrinsics.scaled_to`.

Two conventions for rescaling to another image size are in use, and they differ in the principal
point by ``(1 - s) / 2`` pixels (``s`` the scale factor), so a caller names the one it means:

- ``"proportional"``: every parameter times the scale, ``c' = c * s``. Exact when pixel corners
  sit at integer coordinates; what the AVD reader uses for a scene without ``cameras.txt``, and
  the default (docking and the build recording call it without naming a convention).
- ``"centre-aligned"``: ``c' = (c + 0.5) * s - 0.5``. Exact under OpenCV's convention (pixel ``u``
  centred at ``u``, the image spanning ``[-0.5, W - 0.5]``), i.e. for an image resized with
  ``cv2.resize``; what the synthetic scene writer renders with.

Focal lengths scale as ``f' = f * s`` in both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

#: How `CameraIntrinsics.scaled_to` moves the principal point (see the module docstring).
ScalingConvention = Literal["proportional", "centre-aligned"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels, OpenCV convention (pixel (0, 0) centred at (0, 0))."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        """3x3 float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def horizontal_fov_rad(self) -> float:
        """Full horizontal field of view, radians."""
        return 2.0 * math.atan2(self.width / 2.0, self.fx)

    @property
    def vertical_fov_rad(self) -> float:
        """Full vertical field of view, radians."""
        return 2.0 * math.atan2(self.height / 2.0, self.fy)

    def back_project(self, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
        """float64 (..., 3) camera-frame points (x right, y down, z forward; metres) of pixels
        (`u`, `v`) at z-depth `z` (metres): ``((u - cx) / fx * z, (v - cy) / fy * z, z)``. The one
        pinhole back-projection of the project (`project` is its inverse); ``z = 1`` gives a ray."""
        u, v, z = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64), np.asarray(z, dtype=np.float64)
        return np.stack([(u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z], axis=-1)

    def project(self, p_cam: np.ndarray) -> tuple[float, float]:
        """Pixel (u, v) of a camera-frame (3,) point in front of the camera (z > 0, metres)."""
        return self.fx * p_cam[0] / p_cam[2] + self.cx, self.fy * p_cam[1] / p_cam[2] + self.cy

    def scaled_to(self, width: int, height: int, convention: ScalingConvention = "proportional") -> "CameraIntrinsics":
        """These intrinsics for a `width` x `height` image of the same view, by `convention`."""
        sx, sy = width / self.width, height / self.height
        if convention == "proportional":
            cx, cy = self.cx * sx, self.cy * sy
        elif convention == "centre-aligned":
            cx, cy = (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5
        else:
            raise ValueError(f"unknown scaling convention {convention!r}; valid: 'proportional', 'centre-aligned'")
        return CameraIntrinsics(width, height, self.fx * sx, self.fy * sy, cx, cy)


#: AVD's Kinect v2 colour intrinsics at its native 1920x1080, pixels.
AVD_KINECT_1080P = CameraIntrinsics(1920, 1080, 1070.00, 1069.12, 927.27, 545.76)
