"""The docking destination: the pose to stop at in front of a localised target.

Rule (the paper's "closest admissible pose that sees the target position, facing it"):

1. The target's grid cell is its world x-y point's cell. If that cell is no candidate column of
   the visibility cache (e.g. the point fell on an obstacle or a free cell), the nearest
   candidate cell within `DestinationConfig.snap_radius_m` stands for it.
2. Among the admissible poses that see that cell (visibility cache), keep those *facing* it: the
   bearing from the camera to the target differs from the heading by at most
   `max_heading_error_rad`; and, when the target point has a height (a 3-D point), whose camera
   has it inside the vertical field of view: ``|atan2(z_target - z_camera, distance)| <=
   vertical_fov_rad / 2 - vertical_margin_rad`` (cameras are level and at the camera plane's
   height, as on AVD's robot: `camera_heights_m`). The
   visibility cache is 2-D, so without this test the closest pose is often so near that an object
   on the floor or a low shelf lies below the image. The closest of those (ties: smaller heading
   error, then lower index) is the destination.
   Before step 2, when the caller knows which poses really see the 3-D point (their depth frames
   show it, `docking.view_check`), the closest facing, in-view one of those wins: the 2-D cache
   cannot see low furniture hiding an object. A pose whose frame has no reading where the point
   projects (a depth hole: `unknown`) counts as seeing it when the 2-D cache says so: a hole
   neither confirms nor contradicts, and the closest views are the ones a Kinect cannot read
   (nothing nearer than 0.5 m).
3. Fallbacks, in order, when step 2 finds nothing: the same without the vertical test; the
   admissible seeing pose with the smallest heading error (ties: closer); else the closest
   admissible pose facing the target point; else the admissible pose with the smallest heading
   error among the closest position (so a destination always exists when any pose is admissible).

Units: metres and radians; headings CCW from world +x (see `mapping.posegraph`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.grid import GridSpec
from mapping.intrinsics import AVD_KINECT_1080P
from mapping.posegraph import PoseGraph
from mapping.visibility import VisibilityCache


@dataclass(frozen=True)
class DestinationConfig:
    """How the docking destination is chosen."""

    max_heading_error_rad: float = math.radians(20.0)
    """A pose faces the target when |bearing to target - heading| is at most this, radians
    (AVD's headings are 30 degrees apart, so the best of 12 views is within 15 degrees)."""
    snap_radius_m: float = 1.0
    """If the target's cell is no candidate, the nearest candidate within this distance stands
    for it, metres."""
    min_distance_m: float = 0.0
    """Poses nearer the target than this (camera centre to target, metres) are not admissible."""
    vertical_fov_rad: float = AVD_KINECT_1080P.vertical_fov_rad
    """Full vertical field of view of the camera, radians (default: AVD's Kinect-1, 53.6 degrees;
    pass ``CameraIntrinsics`` 's value for other cameras); 0 disables the vertical test."""
    vertical_margin_rad: float = 0.0
    """The target point must lie this far inside the vertical field of view, radians. With 0, the
    localised point (the object's nearest surface point) just in view: the closest such pose
    gives the largest box."""
    replan_min_shift_m: float = 0.2
    """With replanning, a new single-view localisation closer than this to the plan's target keeps
    the plan, metres: the spread of single-view estimates of one object (a few centimetres with
    exact depth, 0.2-0.3 m with Kinect-like depth and COLMAP-like poses), below which re-picking
    the destination would make the agent oscillate between neighbours."""
    same_spot_m: float = 0.02
    """The views of one position (`PoseGraph.position_id`) whose camera centres all lie within
    this of their mean are one spot, ranked by the mean's distance, metres: the pose error of
    one turning robot (COLMAP-like noise moves its views millimetres apart,
    `mapping.synthetic.pose_noise`), far below the 6 cm by which real AVD's camera, off the
    turning axis, really moves between headings (there the nearer view is nearer)."""
    replan_closer_m: float = 0.15
    """With a fused target point (`docking.docker.Docker.on_detection`), a new destination pick
    replaces the plan's only when that qualifies by a worse rule or lies at least this much
    farther from the point, metres (half of AVD's 0.3 m position lattice)."""
    keep_vertical_slack_rad: float = math.radians(1.0)
    """With a fused target point, the plan's destination is held to a vertical field-of-view test
    this much wider than a new pick's, radians: the elevation error of a fused depth estimate (a
    floor object's success-set views show it on their bottom rows, and 1 degree is 3 cm of height
    at 1.7 m, the spread of fused readings of one object)."""
    view_check_radius_m: float = 2.5
    """Poses within this distance of the target point are checked against their depth frames
    (when the episode supplies a view check), metres."""

    def __post_init__(self) -> None:
        for name in ("max_heading_error_rad", "snap_radius_m", "min_distance_m", "vertical_fov_rad", "replan_min_shift_m",
                     "same_spot_m", "replan_closer_m", "keep_vertical_slack_rad", "view_check_radius_m"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"docking.{name} must be finite and >= 0, got {v}")
        if not math.isfinite(self.vertical_margin_rad):
            raise ValueError(f"docking.vertical_margin_rad must be finite, got {self.vertical_margin_rad}")


#: The steps of the rule (module docstring), best first: `DestinationChoice.rule` names one.
RULES = ("depth-confirmed", "in-view", "sees-and-faces", "sees", "faces", "nearest")


@dataclass(frozen=True)
class DestinationChoice:
    """The chosen pose and why.

    Attributes:
        pose: destination pose index.
        target_column: visibility column standing for the target, -1 if none.
        rule: which step of the module's rule chose it (`RULES`): ``depth-confirmed`` (as
            ``in-view``, and its depth frame shows the point), ``in-view`` (sees, faces and has it
            in the vertical field of view), ``sees-and-faces``, ``sees``, ``faces`` or ``nearest``.
        distance_m: camera-to-target distance in x-y, metres.
        heading_error_rad: |bearing - heading|, radians.
    """

    pose: int
    target_column: int
    rule: str
    distance_m: float
    heading_error_rad: float


def target_column(target_xy: np.ndarray, visibility: VisibilityCache, grid_spec: GridSpec, snap_radius_m: float) -> int:
    """Visibility column of the target's cell, or of the nearest candidate within the radius; -1 if none."""
    xy = np.asarray(target_xy, dtype=np.float64)[:2]
    rc = grid_spec.world_to_cell(xy)
    if bool(grid_spec.contains(rc)):
        col = visibility.column_of_cell(int(grid_spec.flat_index(rc)))
        if col >= 0:
            return col
    if visibility.n_candidates == 0:
        return -1
    centres = grid_spec.cell_to_world(grid_spec.unflatten(visibility.candidate_cells))
    d = np.linalg.norm(centres - xy, axis=1)
    j = int(np.argmin(d))
    return j if d[j] <= snap_radius_m else -1


def poses_seeing_column(visibility: VisibilityCache, column: int) -> np.ndarray:
    """int64 ascending pose indices whose row of the visibility cache contains `column`."""
    if column < 0:
        return np.zeros(0, dtype=np.int64)
    rows = np.repeat(np.arange(visibility.n_poses), np.diff(visibility.indptr))
    return np.unique(rows[visibility.indices == column]).astype(np.int64)


def _position_distance(xy: np.ndarray, pose_graph: PoseGraph, same_spot_m: float) -> np.ndarray:
    """float64 (N,) x-y distance from each pose to `xy`, metres: from its position's centre (the
    mean camera centre of the poses sharing its `PoseGraph.position_id`) when every view of that
    position lies within `same_spot_m` of it, else from its own camera centre."""
    pid = np.asarray(pose_graph.position_id, dtype=np.int64)
    own = pose_graph.position_xy_m
    count = np.bincount(pid).astype(np.float64)
    centre = np.stack([np.bincount(pid, own[:, k]) for k in (0, 1)], axis=1) / np.maximum(count, 1.0)[:, None]
    off = np.hypot(*(own - centre[pid]).T)
    spread = np.zeros(len(count))
    np.maximum.at(spread, pid, off)
    where = np.where((spread[pid] <= same_spot_m)[:, None], centre[pid], own)
    return np.hypot(*(where - xy[None, :]).T)


def camera_heights_m(pose_graph: PoseGraph, config: DestinationConfig) -> np.ndarray:
    """float64 (N,) world z of each camera for the vertical field-of-view test, metres: the median
    camera z (the camera plane) for every pose. AVD's robot carries its camera at one height over
    a flat floor, so the poses' z differences are pose error (COLMAP-like, `mapping.synthetic.pose_noise`:
    5 mm per position and per image), and a floor object's success-set views lie in a ring a few
    centimetres wide, where a camera 13 mm low passed the test one lattice step too far."""
    z = np.asarray(pose_graph.camera_z_m, dtype=np.float64)
    return np.full(len(z), float(np.median(z))) if len(z) else z


def view_geometry(point: np.ndarray, pose_graph: PoseGraph, config: DestinationConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """How every pose views a world target `point` ((2,) x-y or (3,) x-y-z, metres): float64 (N,)
    camera-to-target x-y distance (metres) and |bearing - heading| (radians), and bool (N,)
    *facing* (heading error at most `DestinationConfig.max_heading_error_rad`) and *in vertical
    view* (the module's vertical test; all True for a 2-D point or without the test)."""
    point = np.asarray(point, dtype=np.float64).reshape(-1)
    delta = point[None, :2] - pose_graph.position_xy_m
    dist = np.hypot(delta[:, 0], delta[:, 1])
    bearing = np.arctan2(delta[:, 1], delta[:, 0])
    err = np.abs(np.angle(np.exp(1j * (bearing - pose_graph.heading_rad))))
    facing = err <= config.max_heading_error_rad
    if point.shape[0] >= 3 and config.vertical_fov_rad > 0:
        elevation = np.arctan2(point[2] - camera_heights_m(pose_graph, config), dist)
        in_view_v = np.abs(elevation) <= config.vertical_fov_rad / 2.0 - config.vertical_margin_rad
    else:
        in_view_v = np.ones(pose_graph.n_poses, dtype=bool)
    return dist, err, facing, in_view_v


def choose_destination_detailed(
    target_xy: np.ndarray,
    pose_graph: PoseGraph,
    visibility: VisibilityCache,
    grid_spec: GridSpec,
    config: DestinationConfig = DestinationConfig(),
    admissible: np.ndarray | None = None,
    confirmed: np.ndarray | None = None,
    unknown: np.ndarray | None = None,
) -> DestinationChoice:
    """`choose_destination` with the reason; see the module docstring for the rule.

    Args:
        target_xy: world (2,) x-y or (3,) x-y-z target point, metres; with z, the vertical
            field-of-view test applies.
        admissible: optional bool (N,) mask of poses allowed as destination (e.g. those reachable
            from the current pose); all poses when None.
        confirmed: optional bool (N,) mask of poses known to really see the point (e.g. from
            their depth frames, `docking.view_check`); when given, the closest facing confirmed
            pose wins before the 2-D rules apply.
        unknown: optional bool (N,) mask of poses whose depth frame says nothing about the point
            (no reading where it projects); with `confirmed`, those the 2-D cache sees count as
            confirmed.
    Raises:
        ValueError: no pose is admissible.
    """
    point = np.asarray(target_xy, dtype=np.float64).reshape(-1)
    xy = point[:2]
    n = pose_graph.n_poses
    ok = np.ones(n, dtype=bool) if admissible is None else np.asarray(admissible, dtype=bool).copy()
    if ok.shape != (n,):
        raise ValueError(f"admissible must be bool ({n},), got shape {ok.shape}")
    dist, err, facing, in_view_v = view_geometry(point, pose_graph, config)
    ok &= dist >= config.min_distance_m
    if not ok.any():
        raise ValueError("no admissible pose for the docking destination")
    col = target_column(xy, visibility, grid_spec, config.snap_radius_m)
    seeing = np.zeros(n, dtype=bool)
    seeing[poses_seeing_column(visibility, col)] = True
    idx = np.arange(n)

    def pick(mask: np.ndarray, keys: tuple[np.ndarray, ...]) -> int | None:
        cand = np.flatnonzero(mask)
        if cand.size == 0:
            return None
        # np.lexsort sorts by the last key first.
        order = np.lexsort(tuple(k[cand] for k in reversed(keys)))
        return int(cand[order[0]])

    # Poses are ranked by the distance of their *position* (the mean camera centre of the views of
    # one spot, `DestinationConfig.same_spot_m`), at millimetre resolution: the views of a spot
    # then tie and the heading decides.
    dist_mm = np.rint(_position_distance(xy, pose_graph, config.same_spot_m) * 1000.0)
    sure = np.zeros(n, dtype=bool) if confirmed is None else np.asarray(confirmed, dtype=bool)
    if confirmed is not None and unknown is not None:
        sure = sure | (np.asarray(unknown, dtype=bool) & seeing)
    for rule, mask, keys in (
        ("depth-confirmed", ok & sure & facing & in_view_v, (dist_mm, err, idx)),
        ("in-view", ok & seeing & facing & in_view_v, (dist_mm, err, idx)),
        ("sees-and-faces", ok & seeing & facing, (dist_mm, err, idx)),
        ("sees", ok & seeing, (err, dist_mm, idx)),
        ("faces", ok & facing, (dist_mm, err, idx)),
        ("nearest", ok, (dist_mm, err, idx)),
    ):
        p = pick(mask, keys)
        if p is not None:
            return DestinationChoice(p, col, rule, float(dist[p]), float(err[p]))
    raise AssertionError("unreachable: some pose is admissible")


def choose_destination(
    target_xy: np.ndarray,
    pose_graph: PoseGraph,
    visibility: VisibilityCache,
    grid_spec: GridSpec,
    config: DestinationConfig = DestinationConfig(),
    admissible: np.ndarray | None = None,
    confirmed: np.ndarray | None = None,
    unknown: np.ndarray | None = None,
) -> int:
    """Destination pose index for a target at world `target_xy` (see the module docstring)."""
    return choose_destination_detailed(target_xy, pose_graph, visibility, grid_spec, config, admissible, confirmed, unknown).pose
