"""Rerun logging of one search episode (`run.rrd`). Algorithms return data; only this module logs.

The entity tree is build.rrd's (`pipelines.viz.rerun_world`: world frame z up, metres), on the
``step`` timeline:

- ``world/camera`` (the agent's camera: Transform3D per step, Pinhole), ``world/camera/image/rgb``
  (the frame, JPEG) and ``world/camera/image/detections`` (boxes);
- ``world/reconstruction``: the bundle's mesh (rgbd bundles; static, cut away above head height);
- ``world/map`` (the top-down camera), ``world/map/grid`` (labels, static), ``world/map/belief``
  (the belief as a translucent heat layer over the candidate cells, every step: it stays as it was
  through docking, which does not plan), ``world/map/known`` (``pomp-online``: the agent's own
  map, logged at each step it grew, drawn over the bundle's grid so the unknown part stays
  hidden), ``world/map/legend/*`` (static);
- ``world/agent`` (arrow along the heading), ``world/trail`` (the poses visited so far),
  ``world/target_estimate``, ``world/destination``, ``world/planned_path`` (docking): drawn just
  above the floor, so the map view shows them projected and the 3-D view in place;
- ``metrics/belief_entropy``, ``metrics/action_value`` (the planner's best action value),
  ``metrics/planning_seconds``: scalars of the search steps.

The default blueprint puts the map view, the camera view, the 3-D view and the three time series
side by side. `NullRunLogger` stands in when logging is off: its methods take the same arguments
and compute nothing (the belief is passed as a callable for that reason).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from mapping.avd import AvdScene
from mapping.bundle import MapBundle
from pipelines.viz import rerun_world as world
from pipelines.viz.null_logger import NullRunLogger  # noqa: F401 (its do-nothing twin, for callers that import it here)
from pipelines.viz.palette import OVERLAY, belief_rgba
from pipelines.viz.rrd_file import RrdWriter

#: Logged frames are downscaled to at most this width, pixels; JPEG quality of re-encoded frames.
FRAME_MAX_WIDTH = 640
FRAME_JPEG_QUALITY = 85
#: The reconstruction logged into run.rrd is decimated to at most this many triangles.
RUN_MESH_TRIANGLES = 120_000
#: Time series: entity name → view title.
SERIES = {"belief_entropy": "belief entropy (nats)", "action_value": "best action value (planner)", "planning_seconds": "planning time (s)"}
OVERLAYS = ["world/trail", "world/agent", "world/planned_path", "world/destination", "world/target_estimate"]
LEGEND = (("agent", "agent"), ("trail", "trail"), ("planned_path", "docking path"), ("target_estimate", "target estimate"), ("belief", "belief"))


def blueprint(bundle: MapBundle, target: str) -> rrb.Blueprint:
    """The default layout: map from above | camera over 3-D | time series."""
    spec, floor = bundle.grid.spec, bundle.floor_z_m
    three_d = rrb.Spatial3DView(origin="world", contents=["$origin/**", "- world/map/**"], name="3-D: reconstruction, camera, trail",
                                eye_controls=world.eye_over(spec, floor))
    series = [rrb.TimeSeriesView(origin=f"metrics/{k}", name=v, plot_legend=rrb.PlotLegend(visible=False)) for k, v in SERIES.items()]
    return rrb.Blueprint(
        rrb.Horizontal(
            world.map_view("map from above: grid, belief, agent, trail, docking", OVERLAYS),
            rrb.Vertical(rrb.Spatial2DView(origin="world/camera", name=f"camera: detections of {target}"), three_d),
            rrb.Vertical(*series),
            column_shares=[3.0, 2.4, 1.6],
        ),
        *world.panels(),
    )


class RunLogger:
    """Writes run.rrd for one episode. Use `NullRunLogger` when logging is off."""

    def __init__(self, path: Path, bundle: MapBundle, scene: AvdScene, target: str, recording_id: str) -> None:
        # Logged in memory and written to `path` by `close` (`pipelines.viz.rrd_file`); the caller
        # passes a temporary path (`common.atomic.atomic_path`) and renames it once the episode
        # finished, so a failed or interrupted run leaves no run.rrd.
        self._writer = RrdWriter("pomp-run", recording_id, blueprint(bundle, target))
        self.rec = self._writer.rec
        self.path = Path(path)
        self.bundle, self.scene = bundle, scene
        self.floor = bundle.floor_z_m
        grid = bundle.grid
        rows, _ = grid.spec.shape
        rc = grid.spec.unflatten(bundle.visibility.candidate_cells)
        self._belief_px = (rows - 1 - rc[:, 0], rc[:, 1])
        self._known: np.ndarray | None = None
        k = scene.intrinsics
        w, h, self._scale = world.logged_size(k.width, k.height, FRAME_MAX_WIDTH)
        self._size = (w, h)
        self._log_static(grid, k.scaled_to(w, h, convention="proportional").K)

    def _log_static(self, grid: Any, K: np.ndarray) -> None:
        rec = self.rec
        world.log_world_frame(rec)
        world.log_map_frame(rec, grid, self.floor)
        world.log_legend(rec, "world/map/legend/overlays", grid.spec, 1, [t for _, t in LEGEND], colours=[OVERLAY[k] for k, _ in LEGEND])
        world.log_pinhole(rec, K, self._size[0], self._size[1], static=True)
        for name, title in SERIES.items():
            rec.log(f"metrics/{name}", rr.SeriesLines(names=title), static=True)
        ply = self.bundle.reconstruction_path
        if ply is not None and Path(ply).is_file():
            from mapping.reconstruct import load_mesh_ply

            v, t, c = load_mesh_ply(ply)
            world.log_mesh(rec, v, t, c, self.floor, RUN_MESH_TRIANGLES)

    def step(self, step: int) -> None:
        self.rec.set_time("step", sequence=step)

    def agent(self, pose: int, trail: Sequence[int]) -> None:
        """The agent at pose index `pose`, having visited the pose indices `trail` (start first)."""
        g = self.bundle.pose_graph
        world.log_camera_pose(self.rec, self.bundle.camera_poses[pose])
        p = world.on_map(g.position_xy_m[pose], self.floor)
        heading = float(g.heading_rad[pose])
        arrow = 0.45 * np.array([np.cos(heading), np.sin(heading), 0.0])
        self.rec.log("world/agent", rr.Arrows3D(origins=[p], vectors=[arrow], colors=[OVERLAY["agent"]], radii=rr.Radius.ui_points(3.5)))
        xyz = world.on_map(g.position_xy_m[np.asarray(trail, dtype=np.int64)], self.floor)
        self.rec.log("world/trail", rr.LineStrips3D([xyz], colors=[OVERLAY["trail"]], radii=rr.Radius.ui_points(2.5)))

    def belief(self, probabilities: Callable[[], np.ndarray | None]) -> None:
        """The belief `probabilities()` (over the candidate cells), if the policy has one."""
        p = probabilities()
        if p is None:
            return
        rows, cols = self.bundle.grid.spec.shape
        heat = np.zeros((rows, cols), dtype=np.float32)
        heat[self._belief_px] = p / max(float(np.max(p)), 1e-12)
        self.rec.log("world/map/belief", rr.Image(belief_rgba(heat), opacity=0.99, draw_order=-10.0))  # < 1: alpha-blended

    def known_map(self, labels: Callable[[], np.ndarray | None]) -> None:
        """The agent's own map `labels()` (uint8 (rows, cols) grid labels, UNKNOWN where
        unobserved), for a method that grows one (``pomp-online``); logged when it changed, over
        the bundle's grid (whose unknown part it hides)."""
        lab = labels()
        if lab is None or (self._known is not None and np.array_equal(lab, self._known)):
            return
        self._known = np.array(lab, dtype=np.uint8, copy=True)
        self.rec.log("world/map/known", rr.SegmentationImage(np.ascontiguousarray(self._known[::-1]), opacity=1.0, draw_order=-15.0))

    def frame(self, image_path: Path | None, detections: Sequence[Any]) -> None:
        """The frame at `image_path` and the detector's boxes on it (`Detection`s)."""
        if image_path is not None:
            data = world.jpeg(Path(image_path), self._size, FRAME_JPEG_QUALITY)
            if data is not None:
                self.rec.log("world/camera/image/rgb", rr.EncodedImage(contents=data, media_type="image/jpeg"))
        boxes = np.asarray([d.box_xyxy for d in detections], dtype=np.float32).reshape(-1, 4) * self._scale
        labels = [f"{d.score:.2f}" for d in detections]
        self.rec.log("world/camera/image/detections", rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYXY, labels=labels,
                                                                 colors=[OVERLAY["target_estimate"]], radii=rr.Radius.ui_points(1.5)))

    def docking(self, target_xy_m: np.ndarray | None, destination_xy_m: np.ndarray | None, path_xy_m: np.ndarray | None) -> None:
        big = rr.Radius.ui_points(6.0)
        if target_xy_m is not None:
            self.rec.log("world/target_estimate", rr.Points3D([world.on_map(target_xy_m, self.floor)], colors=[OVERLAY["target_estimate"]], radii=big))
        if destination_xy_m is not None:
            self.rec.log("world/destination", rr.Points3D([world.on_map(destination_xy_m, self.floor)], colors=[OVERLAY["destination"]], radii=big))
        if path_xy_m is not None and len(path_xy_m) >= 1:
            xyz = world.on_map(np.asarray(path_xy_m), self.floor)
            self.rec.log("world/planned_path", rr.LineStrips3D([xyz], colors=[OVERLAY["planned_path"]], radii=rr.Radius.ui_points(2.0)))

    def scalars(self, belief_entropy: float | None, planning_seconds: float | None, action_value: float | None) -> None:
        for name, value in (("belief_entropy", belief_entropy), ("planning_seconds", planning_seconds), ("action_value", action_value)):
            if value is not None and np.isfinite(value):
                self.rec.log(f"metrics/{name}", rr.Scalars([float(value)]))

    def close(self) -> None:
        """Write everything logged to the file (OSError if that fails) and end the stream."""
        self._writer.write(self.path)
