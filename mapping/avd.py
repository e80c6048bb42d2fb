"""Reading an Active Vision Dataset scene folder (real or synthetic) into typed objects in SI units.

`load_scene` combines what the per-file readers of `mapping.avd_files` return (``annotations.json``,
``image_structs.mat``, ``cameras.txt``, ``instance_id_map.txt``, ``present_instance_names.txt``)
into an `AvdScene`:

- poses from COLMAP ``R``, ``t``, or from ``world_pos``/``direction`` where ``R``/``t`` is empty;
- intrinsics from ``cameras.txt`` when present, else AVD's Kinect intrinsics
  (`mapping.intrinsics.AVD_KINECT_1080P`) scaled proportionally to the first colour image's size;
- instance names from ``instance_id_map.txt``, the scene's instances from
  ``present_instance_names.txt`` (else from the instance ids in the boxes);
- ``jpg_rgb/<name>.jpg`` and ``high_res_depth/<name[:13]>03.png`` (16-bit, mm, 0 = missing) are read
  only when asked for (`AvdScene.load_rgb`, `AvdScene.load_depth_m`).

Frames and units. AVD's reconstruction frame has an arbitrary scale and y roughly down. The reader's
*world* frame is that frame scaled to metres (``* scale / 1000``) and rotated so that world +z is
"up": the normal of the plane through the camera centres (the robot drives on a flat floor),
signed to agree with the cameras' up axes. Cameras follow OpenCV: x right, y down, z forward.
``T_world_cam`` maps camera-frame points to world points. The ground plane is ``z = floor_z_m``
(the camera plane minus `NOMINAL_CAMERA_HEIGHT_M`; the map builder refines it from depth).

Every problem with the input raises `DataError` with one line naming the file and what is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from mapping.avd_files import (
    DEPTH_DIR,
    RGB_DIR,
    Box,
    depth_file_name,
    find_instance_id_map,
    read_annotations,
    read_cameras_txt,
    read_image_structs,
    read_instance_id_map,
    read_present_instance_names,
)
from common.errors import DataError
from mapping.intrinsics import AVD_KINECT_1080P, CameraIntrinsics
from mapping.posegraph import ACTION_NAMES, BLOCKED, PoseGraph

#: Height of the camera centre above the floor assumed when no depth is available, metres.
NOMINAL_CAMERA_HEIGHT_M = 1.0
#: Depth PNG scale: AVD depth is in millimetres.
DEPTH_UNITS_PER_M = 1000.0


@dataclass(frozen=True)
class AvdImage:
    """One AVD image (= one pose).

    Attributes:
        name: file name, e.g. ``000520000010101.jpg``.
        T_world_cam: float64 (4, 4) camera-to-world transform, metres.
        boxes: ground-truth boxes in this image.
        moves: AVD move → image name reached, None where blocked.
        pose_from_colmap: True if the pose came from R, t; False if from world_pos/direction.
    """

    name: str
    T_world_cam: np.ndarray
    boxes: tuple[Box, ...]
    moves: dict[str, str | None] = field(hash=False)
    pose_from_colmap: bool = True

    @property
    def position_m(self) -> np.ndarray:
        return self.T_world_cam[:3, 3]

    @property
    def depth_name(self) -> str:
        return depth_file_name(self.name)


@dataclass(frozen=True)
class AvdScene:
    """A scene folder, read.

    Attributes:
        name: scene folder name (e.g. ``Home_005_2``).
        root: the scene folder.
        images: all annotated images, sorted by name.
        intrinsics: colour-camera intrinsics (depth is registered to colour in AVD).
        intrinsics_source: ``cameras.txt`` or ``avd-kinect-default``.
        instance_names: instance id → name, from instance_id_map.txt.
        present_instances: names listed in present_instance_names.txt; without that file, the names
            of the instance ids in the boxes, by id.
        scale_mm_per_unit: AVD's ``scale``.
        R_world_avd: float64 (3, 3) rotation from AVD axes to the world frame.
        up_world: world "up" (always (0, 0, 1) by construction).
        camera_plane_z_m: median world z of the camera centres, metres.
        floor_z_m: world z of the floor assumed from the cameras, metres.
    """

    name: str
    root: Path
    images: tuple[AvdImage, ...]
    intrinsics: CameraIntrinsics
    intrinsics_source: str
    instance_names: dict[int, str]
    present_instances: tuple[str, ...]
    scale_mm_per_unit: float
    R_world_avd: np.ndarray
    camera_plane_z_m: float
    floor_z_m: float
    up_world: tuple[float, float, float] = (0.0, 0.0, 1.0)

    @cached_property
    def index(self) -> dict[str, int]:
        return {im.name: i for i, im in enumerate(self.images)}

    def image(self, name: str) -> AvdImage:
        try:
            return self.images[self.index[name]]
        except KeyError:
            raise DataError(f"{self.root}: no image named {name!r} in this scene") from None

    @cached_property
    def instance_ids(self) -> dict[str, int]:
        return {n: i for i, n in self.instance_names.items()}

    def rgb_path(self, name: str) -> Path:
        return self.root / RGB_DIR / name

    def depth_path(self, name: str) -> Path:
        return self.root / DEPTH_DIR / depth_file_name(name)

    @cached_property
    def has_depth(self) -> bool:
        """True if the scene ships depth images (checked on the folder, not image by image)."""
        d = self.root / "high_res_depth"
        return d.is_dir() and any(d.glob("*.png"))

    @cached_property
    def has_rgb(self) -> bool:
        d = self.root / "jpg_rgb"
        return d.is_dir() and any(d.glob("*.jpg"))

    def load_depth_m(self, name: str) -> np.ndarray:
        """float32 (H, W) z-depth in metres of an image's depth frame; 0 where missing."""
        import cv2

        path = self.depth_path(name)
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise DataError(f"{path}: depth image missing or unreadable")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise DataError(f"{path}: depth must be single-channel 16-bit, got {raw.dtype} with shape {raw.shape}")
        return raw.astype(np.float32) / DEPTH_UNITS_PER_M

    def read_depth_mm(self, name: str) -> tuple[np.ndarray | None, str]:
        """(uint16 (H, W) raw z-depth in mm of an image's depth frame, 0 = no reading; "") or, for
        a frame the build skips, (None, why): missing, unreadable, not single-channel 16-bit, or
        not the intrinsics' size."""
        import cv2

        raw = cv2.imread(str(self.depth_path(name)), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            return None, "depth missing or unreadable"
        if raw.shape != (self.intrinsics.height, self.intrinsics.width):
            return None, "depth size differs from the intrinsics"
        return raw, ""

    def load_rgb(self, name: str) -> np.ndarray:
        """uint8 (H, W, 3) RGB of an image."""
        import cv2

        path = self.rgb_path(name)
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DataError(f"{path}: colour image missing or unreadable")
        return bgr[:, :, ::-1].copy()

    @cached_property
    def _pose_graph(self) -> PoseGraph:
        return _build_pose_graph(self.images)

    def pose_graph(self) -> PoseGraph:
        """The pose graph: nodes in `images` order, edges from annotations.json's move pointers."""
        return self._pose_graph


# ---------------------------------------------------------------------------------------------
# Geometry.


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b (Rodrigues)."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


#: AVD axes → z-up axes for a camera frame whose y is exactly down: (x, y, z) → (x, z, -y).
_R_ZUP_FROM_YDOWN = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _estimate_up_avd(centres: np.ndarray, camera_ups: np.ndarray) -> np.ndarray:
    """Unit "up" in AVD axes: normal of the camera-centre plane, signed like the cameras' up axes.

    `camera_ups` (M, 3) are the cameras' -y axes in AVD axes (from COLMAP rotations); with none, AVD's
    convention (y down) signs the normal. A degenerate plane (collinear centres) falls back to the
    cameras' mean up axis.
    """
    reference = camera_ups.mean(axis=0) if len(camera_ups) else np.array([0.0, -1.0, 0.0])
    reference /= np.linalg.norm(reference)
    if len(centres) >= 3:
        centred = centres - centres.mean(axis=0)
        _, s, vt = np.linalg.svd(centred, full_matrices=False)
        if s[1] > 1e-6 * max(s[0], 1e-12) and s[1] > 10 * s[2]:
            normal = vt[2]
            return normal if np.dot(normal, reference) >= 0 else -normal
    return reference


def _camera_rotation_from_direction(direction: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Camera-to-AVD rotation (columns x, y, z of the camera) for a level camera looking along `direction`."""
    z = direction / np.linalg.norm(direction)
    down = -up
    y = down - np.dot(down, z) * z
    if np.linalg.norm(y) < 1e-9:  # looking straight up or down: any roll will do
        y = np.cross(z, [1.0, 0.0, 0.0])
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def _build_pose_graph(images: tuple[AvdImage, ...]) -> PoseGraph:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    index = {im.name: i for i, im in enumerate(images)}
    n = len(images)
    next_pose = np.full((n, len(ACTION_NAMES)), BLOCKED, dtype=np.int32)
    for i, im in enumerate(images):
        for a, action in enumerate(ACTION_NAMES):
            target = im.moves.get(action)
            if target is not None:
                next_pose[i, a] = index[target]
    # Views of one physical position are linked by rotations: its connected components.
    rot = next_pose[:, [ACTION_NAMES.index("rotate_cw"), ACTION_NAMES.index("rotate_ccw")]]
    src = np.repeat(np.arange(n), 2)
    dst = rot.reshape(-1)
    keep = dst >= 0
    adjacency = coo_matrix((np.ones(int(keep.sum())), (src[keep], dst[keep])), shape=(n, n))
    _, position_id = connected_components(adjacency, directed=True, connection="weak")
    T = np.stack([im.T_world_cam for im in images])
    optical_axis = T[:, :3, 2]
    return PoseGraph(
        image_names=tuple(im.name for im in images),
        position_xy_m=T[:, :2, 3].copy(),
        camera_z_m=T[:, 2, 3].copy(),
        heading_rad=np.arctan2(optical_axis[:, 1], optical_axis[:, 0]),
        next_pose=next_pose,
        position_id=position_id.astype(np.int32),
    )


def _default_intrinsics(root: Path, first_image: str) -> CameraIntrinsics:
    """AVD's Kinect intrinsics for the size of the scene's first colour image (1920x1080 without one)."""
    w, h = AVD_KINECT_1080P.width, AVD_KINECT_1080P.height
    rgb = root / "jpg_rgb" / first_image
    if rgb.is_file():
        import cv2

        img = cv2.imread(str(rgb), cv2.IMREAD_UNCHANGED)
        if img is not None:
            h, w = img.shape[:2]
    return AVD_KINECT_1080P.scaled_to(w, h, convention="proportional")


# ---------------------------------------------------------------------------------------------


def load_scene(scene_dir: str | Path) -> AvdScene:
    """Read an AVD scene folder. Raises `DataError` (one line, naming the file) on bad input."""
    root = Path(scene_dir)
    if not root.is_dir():
        raise DataError(f"{root}: scene folder not found")
    ann_path, mat_path = root / "annotations.json", root / "image_structs.mat"
    if not ann_path.is_file():
        raise DataError(f"{root}: not an AVD scene folder (no annotations.json)")
    annotations = read_annotations(ann_path)
    structs, scale = read_image_structs(mat_path)
    missing = sorted(set(annotations) - set(structs))
    if missing:
        raise DataError(f"{mat_path}: {len(missing)} annotated images have no pose, e.g. {missing[0]!r}")

    names = sorted(annotations)
    s_m = scale / 1000.0
    colmap = [structs[n] for n in names if structs[n]["R"] is not None]
    camera_ups = np.array([-(s["R"].T @ np.array([0.0, 1.0, 0.0])) for s in colmap]).reshape(-1, 3)
    centres_avd = np.array([structs[n]["world_pos"] for n in names])
    up_avd = _estimate_up_avd(centres_avd, camera_ups)
    R_world_avd = _rotation_between(_R_ZUP_FROM_YDOWN @ up_avd, np.array([0.0, 0.0, 1.0])) @ _R_ZUP_FROM_YDOWN

    images = []
    for n in names:
        s = structs[n]
        if s["R"] is not None:
            R_avd_cam = s["R"].T
            centre = -R_avd_cam @ s["t"]
            if abs(np.linalg.det(R_avd_cam) - 1.0) > 1e-3:
                raise DataError(f"{mat_path}: image {n!r}: R is not a rotation (det {np.linalg.det(R_avd_cam):.3f})")
        else:
            R_avd_cam = _camera_rotation_from_direction(s["direction"], up_avd)
            centre = s["world_pos"]
        T = np.eye(4)
        T[:3, :3] = R_world_avd @ R_avd_cam
        T[:3, 3] = R_world_avd @ centre * s_m
        boxes, moves = annotations[n]
        images.append(AvdImage(n, T, boxes, moves, pose_from_colmap=s["R"] is not None))

    cameras_txt = root / "cameras.txt"
    if cameras_txt.is_file():
        intrinsics, source = read_cameras_txt(cameras_txt), "cameras.txt"
    else:
        intrinsics, source = _default_intrinsics(root, names[0]), "avd-kinect-default"

    instance_names = read_instance_id_map(find_instance_id_map(root))
    present_path = root / "present_instance_names.txt"
    if present_path.is_file():
        present = read_present_instance_names(present_path)
        known = set(instance_names.values())
        unknown = [p for p in present if p not in known]
        if unknown:
            raise DataError(f"{present_path}: instance {unknown[0]!r} is not in instance_id_map.txt")
    else:
        ids = sorted({b.instance_id for im in images for b in im.boxes})
        present = tuple(instance_names[i] for i in ids if i in instance_names)
    for im in images:
        for b in im.boxes:
            if b.instance_id not in instance_names:
                raise DataError(f"{ann_path}: image {im.name!r}: instance id {b.instance_id} is not in instance_id_map.txt")

    camera_z = float(np.median([im.T_world_cam[2, 3] for im in images]))
    return AvdScene(
        name=root.resolve().name,
        root=root,
        images=tuple(images),
        intrinsics=intrinsics,
        intrinsics_source=source,
        instance_names=instance_names,
        present_instances=tuple(present),
        scale_mm_per_unit=scale,
        R_world_avd=R_world_avd,
        camera_plane_z_m=camera_z,
        floor_z_m=camera_z - NOMINAL_CAMERA_HEIGHT_M,
    )
