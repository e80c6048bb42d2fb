"""Synthetic AVD scenes: procedural apartments rendered into AVD's exact on-disk format.

`make_scene` draws an apartment of a preset (``data_manifests/synthetic_presets.json``) from a seed,
puts viewpoints on a lattice with AVD's move pointers, renders RGB-D frames headless with Open3D's
RaycastingScene and writes (see ``data_manifests/synthetic_scenes.md`` for every file)::

    OUT/jpg_rgb/<name>.jpg                 colour, JPEG
    OUT/high_res_depth/<name[:13]>03.png   z-depth, uint16 mm, 0 = missing
    OUT/annotations.json                   boxes and move pointers (AVD's format)
    OUT/image_structs.mat                  COLMAP poses in AVD units and `scale` (AVD's format)
    OUT/cameras.txt                        COLMAP PINHOLE intrinsics of the rendered size
    OUT/present_instance_names.txt, OUT/instance_id_map.txt
    OUT/AVDB/{destination_images,AOS_initial_positions,shortest_path_lengths}.json   (AVD's format)
    OUT/ground_truth/{mesh.ply, objects.json, scene.json, poses.json, grid.npz}

Everything is a function of (preset, seed, size, options, sensor): the same inputs give
byte-identical annotations.json, image_structs.mat, depth PNGs and JPEGs. The ``ideal`` sensor (the
default) writes exactly what earlier versions wrote; ``kinect`` (`mapping.synthetic.sensors`) adds
Kinect v2 depth artefacts and COLMAP-like pose errors. Frames: internal world z-up metres,
floor at z = 0, which is what `mapping.avd.load_scene` reads back for these level cameras.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from common.errors import ConfigError
from mapping.synthetic.layout import PRESET_NAMES, Layout, build_layout, presets_manifest
from mapping.synthetic.scene_dir import PARTIAL_INFIX, dump_json, finish_out, imwrite, os_error, prepare_out, remove_created
from mapping.synthetic.sensors import SENSOR_NAMES
from mapping.synthetic.truth import DEFAULT_BAND_M, load_scene_json, true_grid

if TYPE_CHECKING:
    from mapping.synthetic.lattice import Viewpoints
    from mapping.intrinsics import CameraIntrinsics

__all__ = ["PARTIAL_INFIX", "PRESET_NAMES", "SENSOR_NAMES", "SceneOptions", "ScenePlan", "SceneSummary", "make_scene", "plan_scene", "true_grid", "load_scene_json", "DEFAULT_BAND_M"]


@dataclass(frozen=True)
class SceneOptions:
    """Rendering and writing knobs of a synthetic scene (defaults: mild realism)."""

    depth_noise_m_per_m2: float = 0.0012
    """Std of Gaussian depth noise per squared metre of depth (Kinect-like: 1.2 mm at 1 m)."""
    missing_depth_fraction: float = 0.002
    """Fraction of depth pixels dropped at random (set to 0 = missing)."""
    max_depth_m: float = 10.0
    """Depth beyond this is missing (0), metres."""
    no_colmap_pose_fraction: float = 0.03
    """Fraction of images whose R, t, quat are empty in image_structs.mat (as in real AVD scenes)."""
    scale_mm_per_unit: int = 300
    """AVD's ``scale``: millimetres per AVD reconstruction unit."""
    jpeg_quality: int = 90
    """JPEG quality of the colour frames, 1-100."""
    min_box_pixels: int = 2
    """A target is annotated in a frame when at least this many of its pixels are visible."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.missing_depth_fraction < 1.0 or not 0.0 <= self.no_colmap_pose_fraction < 1.0:
            raise ConfigError("missing_depth_fraction and no_colmap_pose_fraction must lie in [0, 1)")
        if self.depth_noise_m_per_m2 < 0 or self.max_depth_m <= 0 or self.scale_mm_per_unit <= 0:
            raise ConfigError("depth_noise_m_per_m2 must be >= 0; max_depth_m and scale_mm_per_unit > 0")
        if not 1 <= self.jpeg_quality <= 100 or self.min_box_pixels < 1:
            raise ConfigError("jpeg_quality must lie in 1..100 and min_box_pixels be >= 1")


@dataclass(frozen=True)
class SceneSummary:
    """What `make_scene` wrote."""

    out_dir: Path
    preset: str
    seed: int
    n_positions: int
    n_images: int
    n_targets: int
    n_boxes: int
    seconds: float

    def line(self) -> str:
        return (
            f"{self.preset} seed {self.seed}: {self.n_positions} positions, {self.n_images} images, "
            f"{self.n_targets} targets, {self.n_boxes} boxes in {self.seconds:.1f} s"
        )


@dataclass(frozen=True)
class ScenePlan:
    """Everything about a synthetic scene that is decided before rendering (a function of the seed).

    Attributes:
        layout: the apartment's solids.
        views: lattice positions, headings and AVD moves (image indices).
        intrinsics: the rendered camera (AVD's Kinect scaled to the image size, centre-aligned).
        names: (N,) AVD image names, in image-index order.
        poses: float64 (N, 4, 4) T_world_cam of each image (internal z-up frame, metres).
        no_colmap: bool (N,) images written without R, t, quat (like some real AVD images).
        seeds: the five child seed sequences (layout, views, poses, render noise, benchmark).
    """

    layout: Layout
    views: "Viewpoints"
    intrinsics: "CameraIntrinsics"
    names: list[str]
    poses: np.ndarray
    no_colmap: np.ndarray
    seeds: tuple[np.random.SeedSequence, ...]


def plan_scene(preset: str, seed: int = 0, width: int = 320, height: int = 180, options: SceneOptions = SceneOptions()) -> ScenePlan:
    """The layout, viewpoints, names and poses `make_scene` would write for these arguments."""
    from mapping.intrinsics import AVD_KINECT_1080P
    from mapping.synthetic.avd_writer import image_name
    from mapping.synthetic.lattice import build_viewpoints

    if preset not in PRESET_NAMES:
        raise ConfigError(f"unknown preset {preset!r}; valid: {list(PRESET_NAMES)}")
    if not (16 <= width <= 4096 and 9 <= height <= 4096):
        raise ConfigError(f"image size {width}x{height} out of range (16..4096 x 9..4096)")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    seeds = tuple(np.random.SeedSequence(int(seed)).spawn(5))
    layout = build_layout(preset, np.random.default_rng(seeds[0]), int(seed))
    views = build_viewpoints(layout, np.random.default_rng(seeds[1]))
    n = views.n_images
    names = [image_name(layout.scene_number, i + 1) for i in range(n)]
    poses = np.stack([views.T_world_cam(i) for i in range(n)])
    no_colmap = np.zeros(n, dtype=bool)
    n_missing = int(round(options.no_colmap_pose_fraction * n))
    no_colmap[np.random.default_rng(seeds[2]).choice(n, size=n_missing, replace=False)] = True
    # Centre-aligned: a frame rendered at this size is a 1920x1080 Kinect frame resized with cv2.resize.
    intrinsics = AVD_KINECT_1080P.scaled_to(int(width), int(height), convention="centre-aligned")
    return ScenePlan(layout, views, intrinsics, names, poses, no_colmap, seeds)


def check_render_memory(plan: ScenePlan) -> None:
    """ConfigError (one line, naming ``--resolution``) if rendering `plan` would need more memory
    than the budget (`mapping.memory.render_estimate`: the views of one position are rendered in
    one batch; budget ``POMP_MEMORY_BUDGET_GB``, else half the machine's memory)."""
    from mapping.memory import check_within_budget, memory_budget_bytes, render_estimate

    k = plan.intrinsics
    per_position = int(np.bincount(plan.views.position_of).max()) if plan.views.n_images else 1
    check_within_budget([render_estimate(k.width, k.height, per_position)], memory_budget_bytes())


def make_scene(
    out_dir: str | Path,
    preset: str = "easy",
    seed: int = 0,
    width: int = 320,
    height: int = 180,
    *,
    force: bool = False,
    progress: bool = False,
    options: SceneOptions = SceneOptions(),
    sensor: str = "ideal",
) -> SceneSummary:
    """Generate a synthetic AVD scene into `out_dir` (written beside it, then renamed into place).

    Args:
        out_dir: the scene folder to create; an existing non-empty one needs `force`.
        preset: ``tiny`` (16-19 positions, for tests), ``easy`` (a kitchen), ``medium`` (living room
            and open kitchen), ``hard`` (large living room, half-open kitchen, dining area).
        seed: seeds every random choice (furniture jitter, colours, targets, headings, noise, the
            benchmark's start images).
        width, height: rendered image size in pixels (AVD's 16:9 keeps the intrinsics' aspect).
        force: replace an existing non-empty `out_dir`.
        progress: show a tqdm progress bar while rendering.
        options: realism and format knobs (the ``ideal`` sensor's depth noise among them).
        sensor: ``ideal`` (`options`' mild depth noise, exact poses: the files of earlier versions,
            byte for byte) or ``kinect`` (`mapping.synthetic.sensors`: Kinect v2 depth, dark /
            glossy / transparent surfaces, COLMAP-like pose errors in image_structs.mat; the
            exact poses stay in ground_truth/poses.json and the model in scene.json's ``sensor``).

    Raises:
        ConfigError: unknown preset or sensor, bad size/options, a size whose rendering would not
            fit the memory budget (`check_render_memory`). PompError: `out_dir` not empty, locked by
            another pomp-make-scene, or not writable (nothing is left behind: neither the temporary
            folder nor parents it created).
    """
    from mapping.synthetic import avd_writer as writer
    from mapping.synthetic.benchmark_files import FILE_NAMES, benchmark_files
    from mapping.synthetic.geometry import scene_mesh
    from mapping.synthetic.render import SceneRenderer
    from mapping.synthetic.sensors import sensor_model

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    model = sensor_model(sensor)
    plan = plan_scene(preset, seed, width, height, options)
    layout, views, k, names, poses = plan.layout, plan.views, plan.intrinsics, plan.names, plan.poses
    n = views.n_images

    check_render_memory(plan)  # before anything is written or rendered
    tmp, created, lock = prepare_out(out_dir, force)
    try:
        renderer = SceneRenderer(layout, k, texture_seed=int(seed))
        frames = _FrameWriter(tmp, plan, options, model, int(seed))
        boxes = frames.render_all(renderer, progress)
        written = poses if frames.pose_noise is None else frames.pose_noise.poses
        # Looked up on the module at call time (tests replace writers to simulate a full disk).
        writer.write_annotations(tmp / "annotations.json", names, boxes, views.next_image)
        writer.write_image_structs(tmp / "image_structs.mat", names, written, views.next_image, plan.no_colmap, int(options.scale_mm_per_unit))
        writer.write_cameras_txt(tmp / "cameras.txt", k)
        writer.write_instance_files(tmp, presets_manifest()["instances"], [t.name for t in layout.targets])

        targets = layout.targets
        solid_idx = [layout.solids.index(t) for t in targets]
        bench = benchmark_files(targets, solid_idx, renderer, poses, names, boxes, views.next_image, np.random.default_rng(plan.seeds[4]))
        (tmp / "AVDB").mkdir()
        for key, file_name in FILE_NAMES.items():
            dump_json(tmp / "AVDB" / file_name, bench[key])

        gt = tmp / "ground_truth"
        gt.mkdir()
        scene_json = _scene_json(layout, views, k, options, width, height)
        if model is not None:
            scene_json["sensor"] = frames.sensor_json()
        dump_json(gt / "scene.json", scene_json)
        dump_json(gt / "objects.json", [_object_json(t) for t in targets])
        dump_json(gt / "poses.json", {names[i]: {"T_world_cam": np.round(poses[i], 12).tolist(), "position_index": int(views.position_of[i]), "heading_index": int(views.heading_index[i])} for i in range(n)})
        scene_mesh(layout).export(str(gt / "mesh.ply"))
        true_grid(scene_json).save_npz(str(gt / "grid.npz"))
        finish_out(tmp, out_dir)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        remove_created(created)
        if isinstance(exc, OSError):
            raise os_error(out_dir, exc) from None
        raise
    finally:
        lock.release()
    n_pos = len(views.positions_xy_m)
    return SceneSummary(out_dir, preset, int(seed), n_pos, n, len(layout.targets), int(sum(len(b) for b in boxes)), time.perf_counter() - t0)


class _FrameWriter:
    """Renders every frame of a plan and writes its colour and depth (``ideal``: `degrade_depth`
    with `SceneOptions`' noise; ``kinect``: `kinect_depth`), and draws the sensor's materials and
    pose errors. The ``kinect`` draws come from two extra children of the scene's seed sequence
    (children 5 and 6; the five of `ScenePlan.seeds` are untouched, so the ideal files never change)."""

    def __init__(self, out: Path, plan: ScenePlan, options: SceneOptions, model, seed: int) -> None:
        from mapping.synthetic.pose_noise import perturb_poses
        from mapping.synthetic.sensors import assign_materials, material_codes

        self.out, self.plan, self.options, self.model = out, plan, options, model
        self.pose_noise = None
        self.materials: dict[str, str] = {}
        if model is not None:
            ss_depth, ss_scene = np.random.SeedSequence(seed).spawn(7)[5:]
            ss_materials, ss_poses = ss_scene.spawn(2)
            self.materials = assign_materials(plan.layout, np.random.default_rng(ss_materials), model.materials)
            self._codes = material_codes(plan.layout, self.materials)
            self.pose_noise = perturb_poses(plan.poses, plan.views.position_of, np.random.default_rng(ss_poses), model.poses)
            self.rng = np.random.default_rng(ss_depth)
        else:
            self.rng = np.random.default_rng(plan.seeds[3])

    def render_all(self, renderer, progress: bool) -> list[list[list[int]]]:
        """Render and write every frame; the AVD boxes of each image, in image order."""
        import cv2
        from tqdm import tqdm

        from mapping.synthetic.avd_writer import depth_name
        from mapping.synthetic.render import instance_boxes

        plan, options = self.plan, self.options
        (self.out / "jpg_rgb").mkdir()
        (self.out / "high_res_depth").mkdir()
        instance_of_solid = np.array([s.instance_id if s.kind == "target" else -1 for s in plan.layout.solids], dtype=np.int64)
        boxes: list[list[list[int]]] = [[] for _ in range(plan.views.n_images)]
        desc = f"rendering {plan.layout.preset}"
        for p in tqdm(range(len(plan.views.positions_xy_m)), desc=desc, unit="position", disable=not progress):
            idx = np.flatnonzero(plan.views.position_of == p)
            batch = renderer.render(plan.poses[idx], with_incidence=self.model is not None)
            for b, i in enumerate(idx):
                boxes[i] = instance_boxes(batch.solid_index[b], instance_of_solid, options.min_box_pixels)
                imwrite(self.out / "high_res_depth" / depth_name(plan.names[i]), self._depth_png(batch, b))
                bgr = np.ascontiguousarray(batch.rgb[b][:, :, ::-1])
                imwrite(self.out / "jpg_rgb" / plan.names[i], bgr, [cv2.IMWRITE_JPEG_QUALITY, int(options.jpeg_quality)])
        return boxes

    def _depth_png(self, batch, b: int) -> np.ndarray:
        from mapping.synthetic.kinect_depth import kinect_depth
        from mapping.synthetic.render import degrade_depth, depth_to_png_mm

        o = self.options
        if self.model is None:
            depth = degrade_depth(batch.depth_m[b], self.rng, o.depth_noise_m_per_m2, o.missing_depth_fraction, o.max_depth_m)
        else:
            depth = kinect_depth(batch.depth_m[b], batch.solid_index[b], batch.cos_incidence[b], self._codes, self.plan.intrinsics, self.rng, self.model.depth)
        return depth_to_png_mm(depth)

    def sensor_json(self) -> dict:
        """scene.json's ``sensor``: the model's settings, the materials drawn, the pose errors."""
        exact = self.plan.poses
        return {
            **self.model.to_json(),
            "materials": dict(sorted(self.materials.items())),
            "pose_errors": {k: round(v, 6) for k, v in self.pose_noise.errors(exact).items()},
            "pose_noise_scale_centroid_m": [round(float(v), 6) for v in self.pose_noise.centroid_m],
        }


def _object_json(t) -> dict:
    return {
        "name": t.name,
        "id": t.instance_id,
        "shape": t.shape,
        "centre_m": [round(float(v), 6) for v in t.centre_m],
        "size_m": [round(float(v), 6) for v in t.size_m],
        "top_z_m": round(float(t.max_xyz_m[2]), 6),
        "surface": t.surface,
    }


def _scene_json(layout: Layout, views, k, options: SceneOptions, width: int, height: int) -> dict:
    p = layout.params
    band = tuple(float(v) for v in p["map_band_m"])
    return {
        "format": "pomp-synthetic-scene",
        "version": 1,
        "preset": layout.preset,
        "seed": layout.seed,
        "scene_number": layout.scene_number,
        "image_size": [int(width), int(height)],
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
        "floor_z_m": 0.0,
        "camera_height_m": float(p["camera_height_m"]),
        "footprint_radius_m": float(p["footprint_radius_m"]),
        "clearance_m": float(p["clearance_m"]),
        "lattice_step_m": float(p["lattice_step_m"]),
        "map_band_m": list(band),
        "wall_height_m": float(p["wall_height_m"]),
        "interior": {
            "size_m": list(layout.size_m),
            "rooms": [{"name": r.name, "kind": r.kind, "min_xy_m": list(r.min_xy_m), "max_xy_m": list(r.max_xy_m)} for r in layout.rooms],
        },
        "furniture": [
            {
                "name": s.name, "category": s.category, "min_xyz_m": list(s.min_xyz_m), "max_xyz_m": list(s.max_xyz_m),
                "height_m": float(s.max_xyz_m[2]), "cut_by_band": bool(s.max_xyz_m[2] > band[0] and s.min_xyz_m[2] < band[1]),
            }
            for s in layout.solids if s.kind == "furniture"
        ],
        "solids": [s.to_json() for s in layout.solids],
        "viewpoints_xy_m": np.round(views.positions_xy_m, 9).tolist(),
        "n_positions": int(len(views.positions_xy_m)),
        "n_images": int(views.n_images),
        "options": dataclasses.asdict(options),
    }
