"""Rerun logging of `pomp-build-map`: what the build made, for a person to look at in the viewer.

The entity tree is the one run.rrd shares (`pipelines.viz.rerun_world`; world frame z up, metres):

    world/camera                 Transform3D (camera→world) per frame + Pinhole, timeline ``frame``
    world/camera/image/rgb       EncodedImage (JPEG), subsampled frames
    world/camera/image/depth     DepthImage (uint16 mm, meter = 1000)
    world/trajectory             LineStrips3D through the camera centres (pose order), static
    world/reconstruction         Mesh3D of the TSDF mesh (rgbd bundles), static, cut away above head height
    world/pose_graph/edges       LineStrips3D, one segment per move
    world/pose_graph/nodes       Points3D, one per distinct position
    world/map                    the top-down camera; AnnotationContext of the grid classes
    world/map/grid               SegmentationImage of the labels; world/map/legend/grid names them
    world/map/visibility_count   Image: how many poses see each candidate cell (viridis), with
                                 world/map/legend/visibility giving its scale

The default blueprint: the 3-D view from three-quarter above (the reconstruction cut away, so the
trajectory, pose graph and camera show), the labelled grid with the pose graph over it, the
visibility heat map, and the frame's colour beside its depth. Algorithms return data; only this
module talks to Rerun, and `NullBuildLogger` stands in when logging is off.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from mapping.avd import AvdScene
from mapping.grid import GridSpec, Label, LabelledGrid
from mapping.posegraph import PoseGraph
from mapping.visibility import VisibilityCache
from pipelines.viz import rerun_world as world
from pipelines.viz.palette import OVERLAY
from pipelines.viz.rrd_file import RrdWriter


class NullBuildLogger:
    """Logs nothing (``--no-rrd``)."""

    def log_frames(self, scene: AvdScene, indices: list[int], max_width: int, jpeg_quality: int) -> None: ...
    def log_trajectory(self, T_world_cam: np.ndarray) -> None: ...
    def log_reconstruction(self, vertices_m: np.ndarray, triangles: np.ndarray, colours: np.ndarray | None, max_triangles: int) -> None: ...
    def log_grid(self, grid: LabelledGrid) -> None: ...
    def log_pose_graph(self, graph: PoseGraph) -> None: ...
    def log_visibility_count(self, grid: LabelledGrid, vis: VisibilityCache) -> None: ...


class RerunBuildLogger(NullBuildLogger):
    """Logs to an explicit `rerun.RecordingStream`; `floor_z_m` is the world z of the floor."""

    def __init__(self, rec: Any, floor_z_m: float) -> None:
        self.rec = rec
        self.floor = float(floor_z_m)
        world.log_world_frame(rec)

    def log_frames(self, scene: AvdScene, indices: list[int], max_width: int, jpeg_quality: int) -> None:
        import cv2

        k = scene.intrinsics
        w, h, _ = world.logged_size(k.width, k.height, max_width)
        world.log_pinhole(self.rec, k.scaled_to(w, h, convention="proportional").K, w, h, static=True)
        for step, i in enumerate(indices):
            im = scene.images[i]
            self.rec.set_time("frame", sequence=step)
            world.log_camera_pose(self.rec, im.T_world_cam)
            data = world.jpeg(scene.rgb_path(im.name), (w, h), jpeg_quality)
            if data is not None:
                self.rec.log("world/camera/image/rgb", rr.EncodedImage(contents=data, media_type="image/jpeg"))
            if scene.depth_path(im.name).is_file():
                raw = cv2.imread(str(scene.depth_path(im.name)), cv2.IMREAD_UNCHANGED)
                if raw is not None and raw.dtype == np.uint16 and raw.ndim == 2:
                    raw = cv2.resize(raw, (w, h), interpolation=cv2.INTER_NEAREST)
                    self.rec.log("world/camera/image/depth", rr.DepthImage(raw, meter=1000.0, colormap="turbo"))

    def log_trajectory(self, T_world_cam: np.ndarray) -> None:
        centres = np.asarray(T_world_cam)[:, :3, 3]
        self.rec.log("world/trajectory", rr.LineStrips3D([centres], colors=[OVERLAY["trajectory"]], radii=rr.Radius.ui_points(1.5)), static=True)

    def log_reconstruction(self, vertices_m: np.ndarray, triangles: np.ndarray, colours: np.ndarray | None, max_triangles: int) -> None:
        world.log_mesh(self.rec, vertices_m, triangles, colours, self.floor, max_triangles)

    def log_grid(self, grid: LabelledGrid) -> None:
        world.log_map_frame(self.rec, grid, self.floor)

    def log_pose_graph(self, graph: PoseGraph) -> None:
        xyz = np.column_stack([graph.position_xy_m, graph.camera_z_m])
        src, act = np.nonzero(graph.next_pose >= 0)
        dst = graph.next_pose[src, act]
        moved = graph.position_id[src] != graph.position_id[dst]  # rotations stay in place
        segs = np.stack([xyz[src[moved]], xyz[dst[moved]]], axis=1)
        self.rec.log("world/pose_graph/edges", rr.LineStrips3D(segs, colors=[OVERLAY["pose_graph_edges"]], radii=rr.Radius.ui_points(1.0)), static=True)
        _, first = np.unique(graph.position_id, return_index=True)
        self.rec.log("world/pose_graph/nodes", rr.Points3D(xyz[first], colors=[OVERLAY["pose_graph_nodes"]], radii=rr.Radius.ui_points(3.0)), static=True)

    def log_visibility_count(self, grid: LabelledGrid, vis: VisibilityCache) -> None:
        import cv2

        counts = np.bincount(vis.indices, minlength=vis.n_candidates)
        heat = np.zeros(grid.spec.n_cells, dtype=np.float64)
        heat[vis.candidate_cells] = counts
        heat = heat.reshape(grid.spec.shape)
        top = max(int(heat.max()), 1)
        scaled = (255.0 * heat / top).astype(np.uint8)
        rgb = cv2.applyColorMap(scaled, cv2.COLORMAP_VIRIDIS)[:, :, ::-1].copy()
        alpha = np.where(grid.labels == np.uint8(Label.CANDIDATE), 255, 0).astype(np.uint8)[..., None]
        rgba = np.ascontiguousarray(np.concatenate([rgb, alpha], axis=-1)[::-1])  # the grid shows through elsewhere
        self.rec.log("world/map/visibility_count", rr.Image(rgba, opacity=0.99, draw_order=-10.0), static=True)
        scale = cv2.applyColorMap(np.array([[0], [85], [170], [255]], np.uint8), cv2.COLORMAP_VIRIDIS)[:, 0, ::-1]
        names = ["0 poses", f"{top // 3}", f"{2 * top // 3}", f"{top} poses"]
        world.log_legend(self.rec, "world/map/legend/visibility", grid.spec, 0, names, colours=[tuple(int(v) for v in c) for c in scale])


def blueprint(spec: GridSpec, floor_z_m: float) -> rrb.Blueprint:
    """Default viewer layout: the 3-D world beside the two maps over the frame's colour and depth."""
    three_d = rrb.Spatial3DView(origin="world", contents=["$origin/**", "- world/map/**", "- world/camera/image/depth"],
                                name="3-D: reconstruction, trajectory, pose graph, camera",
                                eye_controls=world.eye_over(spec, floor_z_m))
    grid = rrb.Spatial2DView(origin="world/map", contents=["world/map/grid", "world/map/legend/grid/**", "world/pose_graph/**"],
                             name="labelled grid (hover: class) and pose graph")
    heat = rrb.Spatial2DView(origin="world/map", contents=["world/map/grid", "world/map/visibility_count", "world/map/legend/visibility/**"],
                             name="poses seeing each candidate cell")
    rgb = rrb.Spatial2DView(origin="world/camera", contents=["world/camera/image/rgb"], name="frame: colour")
    depth = rrb.Spatial2DView(origin="world/camera", contents=["world/camera/image/depth"], name="frame: depth")
    return rrb.Blueprint(
        rrb.Horizontal(three_d, rrb.Vertical(rrb.Horizontal(grid, heat), rrb.Horizontal(rgb, depth)), column_shares=[1.1, 1.0]),
        *world.panels(),
    )


def open_recording(recording_id: str, spec: GridSpec, floor_z_m: float) -> RrdWriter:
    """A recording with the default blueprint, logged in memory: log to its ``rec``, then
    ``write(path)`` it (plain file I/O, so a full disk is an OSError: `pipelines.viz.rrd_file`)."""
    return RrdWriter("pomp-build-map", recording_id, blueprint(spec, floor_z_m))
