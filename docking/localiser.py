"""The target localiser of an episode: which estimate a detection gets, in one fallback chain.

For a detection box in the frame of a pose, in order:

1. ``depth``: the frame's depth in the core of the box, back-projected, its closest point
   (`localise_in_box_core`: the paper's estimate, blind to background and occluders at the box's
   border), when at least `DENSE_CORE_FRACTION` of the core's pixels (and `MIN_CORE_PX`) have a
   reading;
   ``depth-sparse``: the same estimate from fewer readings (a dark or glossy object, a box half in
   the depth camera's blind side strip), when at least `MIN_CORE_PX` core pixels have one; else,
   when the core has none but the box has some (a transparent object: its edges and what it
   stands on), the closest of the whole box's readings (`localise_from_depth`). A real depth
   camera leaves such holes (Kinect v2: `mapping.synthetic.sensors`);
2. ``triangulation``: where the bearing rays of this and every earlier depth-less detection of the
   episode cross (`triangulate_bearings`; needs two rays spread by 10 degrees or more);
3. ``box-height``: along this bearing, at the distance the box height implies for an object of
   typical height, kept in front of the first wall the bearing meets on the grid (the wall cast,
   `localise_from_bearing`) and out of the grid's free space, within the visibility range
   (`localise_from_bearing_and_size`).

With ``fuse_depth`` (a localiser that sees one object only: a target hypothesis' own), a depth
estimate is the mean of the newest depth reading and the earlier ones within `FUSE_GATE_M` of it,
weighted by the inverse square of each reading's range (camera centre to point): the error grows
with the range (a pose's tilt error of a degree is 5 cm at 3 m; Kinect v2's axial noise grows
faster still, see `mapping.synthetic.sensors`), and the height of one far reading decides
docking's vertical field-of-view test (`docking.destination`). The gate keeps a gross miss out
of the mean: a half-hidden object's far box whose depth lands on the furniture in front of it
(0.8 m off, synthetic medium scene) would drag the next, right reading along.

Frames: world z up, metres; ``T_world_cam`` maps camera points to the world.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from docking.estimates import (
    bearing_ray_world,
    localise_from_bearing_and_size,
    localise_from_depth,
    localise_in_box_core,
    triangulate_bearings,
)
from mapping.grid import LabelledGrid
from mapping.intrinsics import CameraIntrinsics

#: The names of the estimates, in the order the chain tries them.
ESTIMATES = ("depth", "depth-sparse", "triangulation", "box-height")
#: The estimates read from the frame's depth (the others come from bearings alone).
DEPTH_ESTIMATES = ("depth", "depth-sparse")
#: Share of the box core's pixels that must have a reading for a ``depth`` estimate.
DENSE_CORE_FRACTION = 0.3
#: Fewest core pixels with a reading for a ``depth`` or ``depth-sparse`` estimate.
MIN_CORE_PX = 3
#: With ``fuse_depth``, earlier depth readings farther than this from the newest are left out of
#: its mean, metres (three times the Kinect-like scenes' median single-reading error, 0.06-0.12 m).
FUSE_GATE_M = 0.3


@dataclass(frozen=True)
class Localisation:
    """A localised target.

    Attributes:
        xyz_m: world float64 (3,) point, metres.
        estimate: which step of the chain gave it, one of `ESTIMATES`.
        depth_valid_fraction: share of the box core's pixels with a depth reading (0 without a
            depth frame); says how close a ``depth-sparse`` reading came to a ``depth`` one.
    """

    xyz_m: np.ndarray
    estimate: str
    depth_valid_fraction: float = 0.0

    @property
    def from_depth(self) -> bool:
        """Whether the frame's depth gave the point (``depth`` or ``depth-sparse``)."""
        return self.estimate in DEPTH_ESTIMATES


class TargetLocaliser:
    """Localises the detections of one episode (it keeps the bearings of depth-less detections).

    Args:
        intrinsics: colour-camera intrinsics (boxes are colour pixels; AVD depth is registered to colour).
        grid: the bundle's labelled grid (the wall cast of the box-height estimate).
        max_range_m: farthest plausible target, metres (the visibility cache's range).
        depth_of: image name → float (H, W) z-depth in metres (0 = missing), or None where the
            frame has no usable depth; None for a scene without depth frames.
        fuse_depth: a depth estimate fuses the depth readings so far within `FUSE_GATE_M` of the
            newest (module docstring); only for a localiser whose detections are all of one object.
        occluder_layer_m: None (the paper's closest point), or the depth-layer thickness of
            `localise_in_box_core`'s occluder rule, metres: a nearer layer holding under half the
            core's readings is an occluder's edge, not the object.
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        grid: LabelledGrid,
        max_range_m: float,
        depth_of: Callable[[str], np.ndarray | None] | None = None,
        fuse_depth: bool = False,
        occluder_layer_m: float | None = None,
    ) -> None:
        self.intrinsics = intrinsics
        self.grid = grid
        self.max_range_m = float(max_range_m)
        self.depth_of = depth_of
        self.fuse_depth = bool(fuse_depth)
        self.occluder_layer_m = occluder_layer_m
        self._rays: list[tuple[np.ndarray, np.ndarray]] = []
        self._readings: list[tuple[np.ndarray, float]] = []  # depth points (world, metres) and their weights

    def localise(self, image: str, T_world_cam: np.ndarray, box: Any) -> Localisation | None:
        """The target behind `box` in the frame of `image` taken at `T_world_cam`; None if no step of
        the chain gives a point."""
        depth = self.depth_of(image) if self.depth_of is not None else None
        fraction = 0.0
        if depth is not None:
            reading = localise_in_box_core(depth, box, self.intrinsics, T_world_cam, occluder_layer_m=self.occluder_layer_m)
            fraction = reading.valid_fraction
            if reading.xyz_m is not None and reading.core_valid_px >= MIN_CORE_PX:
                name = "depth" if fraction >= DENSE_CORE_FRACTION else "depth-sparse"
                return Localisation(self._fused(reading.xyz_m, T_world_cam), name, fraction)
            # The core has (almost) no reading: the closest of whatever the box holds (the object's
            # edges, what it stands on) still beats a guess from the box height.
            xyz = localise_from_depth(depth, box, self.intrinsics, T_world_cam)
            if xyz is not None:
                return Localisation(self._fused(xyz, T_world_cam), "depth-sparse", fraction)
        self._rays.append((np.asarray(T_world_cam)[:3, 3].copy(), bearing_ray_world(box, self.intrinsics, T_world_cam)))
        origins, directions = (np.array(v) for v in zip(*self._rays))
        crossing = triangulate_bearings(origins, directions, max_range_m=self.max_range_m)
        if crossing is not None:
            return Localisation(crossing, "triangulation", fraction)
        xyz = localise_from_bearing_and_size(box, self.intrinsics, T_world_cam, self.grid, max_range_m=self.max_range_m)
        return None if xyz is None else Localisation(xyz, "box-height", fraction)

    def _fused(self, xyz: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
        """`xyz` (world, metres) read from depth in a frame taken at `T_world_cam`; with `fuse_depth`,
        the inverse-square-range weighted mean of it and the depth readings before it within
        `FUSE_GATE_M` of it."""
        if not self.fuse_depth:
            return xyz
        xyz = np.asarray(xyz, dtype=np.float64)
        rng = max(float(np.linalg.norm(xyz - np.asarray(T_world_cam)[:3, 3])), 0.1)
        self._readings.append((xyz, 1.0 / rng**2))
        points, weights = (np.array(v) for v in zip(*self._readings))
        near = np.linalg.norm(points - xyz[None, :], axis=1) <= FUSE_GATE_M
        return weights[near] @ points[near] / weights[near].sum()
