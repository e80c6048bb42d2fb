"""The readers of an AVD scene folder's metadata files: one validated reader per file.

Nothing else in the project opens these files; `mapping.avd.load_scene` combines what they return.
Each reader raises `DataError` with one line naming the file and what is wrong. Formats (the
README.md beside the AVD data, in `mapping.datasets.default_avd_root`, describes them as found in
the real files):

- ``annotations.json`` (`read_annotations`): per image, boxes ``[xmin, ymin, xmax, ymax,
  instance_id, difficulty]`` (pixels) and the move pointers ``forward, backward, left, right,
  rotate_cw, rotate_ccw`` (``""`` = blocked);
- ``image_structs.mat`` (`read_image_structs`): COLMAP ``R``, ``t`` (world-to-camera, AVD units),
  ``world_pos``, ``direction``, and the scalar ``scale`` (millimetres per AVD unit); fields are
  read by name (their order differs between scenes);
- ``cameras.txt`` (`read_cameras_txt`): COLMAP intrinsics, first camera line;
- ``instance_id_map.txt`` (`find_instance_id_map`, `read_instance_id_map`): ``name id`` per line,
  in the scene folder or, as in the AVD download, the folder above it;
- ``present_instance_names.txt`` (`read_present_instance_names`): one instance name per line.

Image names (``annotations.json``'s keys, hence its move targets, and ``image_structs``'
``image_name``) must be bare file names (`check_image_name`): no separator, ``..``, absolute path
or NUL, so no entry reaches a file outside the scene folder.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import DataError
from common.json_files import parse_json, read_user_bytes, read_user_text
from mapping.intrinsics import CameraIntrinsics
from mapping.posegraph import ACTION_NAMES


@dataclass(frozen=True)
class Box:
    """An AVD bounding box: pixel corners (inclusive), instance id, AVD difficulty (1 easiest)."""

    xmin: int
    ymin: int
    xmax: int
    ymax: int
    instance_id: int
    difficulty: int

    @property
    def area_px(self) -> int:
        return max(0, self.xmax - self.xmin + 1) * max(0, self.ymax - self.ymin + 1)

    @property
    def centre_px(self) -> tuple[float, float]:
        return ((self.xmin + self.xmax) / 2.0, (self.ymin + self.ymax) / 2.0)


#: What `read_annotations` gives per image name: its boxes and its moves (target image, None = blocked).
Annotation = tuple[tuple[Box, ...], dict[str, str | None]]
#: What `read_image_structs` gives per image name: ``R`` (3, 3) and ``t`` (3,) (both None when the
#: COLMAP pose is missing), ``world_pos`` (3,) and ``direction`` (3,), float64, AVD units.
ImageStruct = dict[str, np.ndarray | None]


# ---------------------------------------------------------------------------------------------
# annotations.json


def _read_json(path: Path) -> Any:
    # A regular file of at most 64 MiB, bounded JSON (`common.json_files`): a FIFO, a device or a
    # file nested 100 000 deep is a one-line DataError, never a hang or a traceback.
    text = read_user_text(path, DataError, "scene file")
    if text is None:
        raise DataError(f"{path}: file not found")
    return parse_json(text, str(path), DataError)


def check_image_name(name: str) -> None:
    """ValueError unless `name` is a bare file name: the reader joins image names to the scene's
    ``jpg_rgb/`` and ``high_res_depth/`` folders, so a separator, ``..``, an absolute path or a NUL
    would reach files outside the scene folder."""
    if not name:
        raise ValueError("image name is empty")
    for bad, what in (("/", "a '/'"), ("\\", "a '\\'"), ("\0", "a NUL")):
        if bad in name:
            raise ValueError(f"image name contains {what}: it would escape the scene folder")
    if name in (".", ".."):
        raise ValueError("image name is '.' or '..': it would escape the scene folder")


def _as_int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or int(value) != value:
        raise ValueError(f"{what} is {value!r}, expected an integer")
    return int(value)


def read_annotations(path: Path) -> dict[str, Annotation]:
    """annotations.json → {image name: (boxes, moves)}; every move must point to an annotated image."""
    data = _read_json(path)
    if not isinstance(data, dict) or not data:
        raise DataError(f"{path}: expected a non-empty object of image name → annotation")
    out: dict[str, Annotation] = {}
    for name, entry in data.items():
        try:
            check_image_name(name)
            if not isinstance(entry, dict):
                raise ValueError("entry is not an object")
            raw_boxes = entry.get("bounding_boxes", [])
            if not isinstance(raw_boxes, list):
                raise ValueError("bounding_boxes is not a list")
            boxes = []
            for k, b in enumerate(raw_boxes):
                if not isinstance(b, list) or len(b) != 6:
                    raise ValueError(f"box {k} is {b!r}, expected [xmin, ymin, xmax, ymax, instance_id, difficulty]")
                xmin, ymin, xmax, ymax, iid, diff = (_as_int(v, f"box {k} field {j}") for j, v in enumerate(b))
                if xmin > xmax or ymin > ymax or min(xmin, ymin) < 0:
                    raise ValueError(f"box {k} has corners {b[:4]} (need 0 <= min <= max)")
                boxes.append(Box(xmin, ymin, xmax, ymax, iid, diff))
            moves: dict[str, str | None] = {}
            for action in ACTION_NAMES:
                target = entry.get(action, "")
                if not isinstance(target, str):
                    raise ValueError(f"move {action!r} is {target!r}, expected an image name or \"\"")
                moves[action] = target or None
        except ValueError as exc:
            raise DataError(f"{path}: image {name!r}: {exc}") from None
        out[str(name)] = (tuple(boxes), moves)
    for name, (_, moves) in out.items():
        for action, target in moves.items():
            if target is not None and target not in out:
                raise DataError(f"{path}: image {name!r}: move {action!r} points to {target!r}, which is not annotated")
    return out


# ---------------------------------------------------------------------------------------------
# image_structs.mat


def _mat_string(value: Any) -> str:
    arr = np.asarray(value)
    if arr.size == 0:
        return ""
    if arr.dtype.kind in "US":
        return str(arr.reshape(-1)[0])
    return ""


def _mat_vector(value: Any, n: int) -> np.ndarray | None:
    arr = np.asarray(value)
    if arr.size == 0:
        return None
    if arr.dtype.kind not in "fiu" or arr.size != n:
        raise ValueError(f"expected {n} numbers, got shape {arr.shape} of {arr.dtype}")
    out = arr.astype(np.float64).reshape(-1)
    if not np.all(np.isfinite(out)):
        raise ValueError("contains non-finite numbers")
    return out


def read_image_structs(path: Path) -> tuple[dict[str, ImageStruct], float]:
    """image_structs.mat → ({image name: pose fields}, ``scale``). A half-empty COLMAP pose (only one
    of ``R``, ``t``) counts as none: the caller falls back to ``world_pos``/``direction``."""
    import scipy.io

    data = read_user_bytes(path, DataError, "scene file")
    if data is None:
        raise DataError(f"{path}: file not found")
    try:
        mat = scipy.io.loadmat(io.BytesIO(data))
    except Exception as exc:  # scipy raises many types for corrupt files; all mean "not a .mat"
        raise DataError(f"{path}: not a readable MATLAB file ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    if "image_structs" not in mat or "scale" not in mat:
        raise DataError(f"{path}: needs variables 'image_structs' and 'scale', has {sorted(k for k in mat if not k.startswith('__'))}")
    try:
        scale = float(np.asarray(mat["scale"], dtype=np.float64).reshape(-1)[0])
    except (TypeError, ValueError, IndexError):
        raise DataError(f"{path}: 'scale' is not a number") from None
    if not math.isfinite(scale) or scale <= 0:
        raise DataError(f"{path}: 'scale' is {scale}, expected a positive number (mm per AVD unit)")
    structs = mat["image_structs"]
    names = structs.dtype.names or ()
    missing = [f for f in ("image_name", "R", "t", "world_pos", "direction") if f not in names]
    if missing:
        raise DataError(f"{path}: image_structs lacks fields {missing}")
    out: dict[str, ImageStruct] = {}
    for k, entry in enumerate(structs.reshape(-1)):
        name = _mat_string(entry["image_name"])
        try:
            check_image_name(name)
            R = _mat_vector(entry["R"], 9)
            t = _mat_vector(entry["t"], 3)
            world_pos = _mat_vector(entry["world_pos"], 3)
            direction = _mat_vector(entry["direction"], 3)
            if world_pos is None or direction is None:
                raise ValueError("world_pos and direction must not be empty")
            if np.linalg.norm(direction) < 1e-9:
                raise ValueError("direction is zero")
        except ValueError as exc:
            raise DataError(f"{path}: image_structs[{k}] ({name or '?'}): {exc}") from None
        if (R is None) != (t is None):
            R = t = None  # half a COLMAP pose is no pose: fall back to world_pos/direction
        out[name] = {
            # MATLAB stores column-major; loadmat gives the matrix as written, so reshape row-major.
            "R": None if R is None else np.asarray(entry["R"], dtype=np.float64).reshape(3, 3),
            "t": t,
            "world_pos": world_pos,
            "direction": direction,
        }
    return out, scale


# ---------------------------------------------------------------------------------------------
# cameras.txt


def read_cameras_txt(path: Path) -> CameraIntrinsics:
    """COLMAP cameras.txt → the intrinsics of its first camera line (distortion is ignored)."""
    text = read_user_text(path, DataError, "scene file")
    if text is None:
        raise DataError(f"{path}: file not found")
    lines = [ln.strip() for ln in text.splitlines()]
    rows = [ln.split() for ln in lines if ln and not ln.startswith("#")]
    if not rows:
        raise DataError(f"{path}: no camera line")
    row = rows[0]
    try:
        model, w, h = row[1], int(row[2]), int(row[3])
        p = [float(v) for v in row[4:]]
        if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE"):
            fx = fy = p[0]
            cx, cy = p[1], p[2]
        elif model in ("PINHOLE", "OPENCV", "OPENCV_FISHEYE", "FULL_OPENCV", "FOV", "THIN_PRISM_FISHEYE"):
            fx, fy, cx, cy = p[:4]
        else:
            raise ValueError(f"unsupported camera model {model!r}")
    except (IndexError, ValueError) as exc:
        raise DataError(f"{path}: bad camera line {' '.join(row)!r} ({exc})") from None
    if w <= 0 or h <= 0 or fx <= 0 or fy <= 0:
        raise DataError(f"{path}: camera size and focal lengths must be positive")
    return CameraIntrinsics(w, h, fx, fy, cx, cy)


# ---------------------------------------------------------------------------------------------
# instance_id_map.txt and present_instance_names.txt


def _read_lines(path: Path) -> tuple[str, ...]:
    """The non-blank lines of a text file, stripped."""
    text = read_user_text(path, DataError, "scene file")
    if text is None:
        raise DataError(f"{path}: file not found")
    return tuple(ln.strip() for ln in text.splitlines() if ln.strip())


def find_instance_id_map(scene_dir: Path) -> Path:
    """instance_id_map.txt of a scene: in the scene folder, else one folder up (AVD's layout)."""
    for candidate in (scene_dir / "instance_id_map.txt", scene_dir.parent / "instance_id_map.txt"):
        if candidate.is_file():
            return candidate
    raise DataError(f"{scene_dir}: no instance_id_map.txt in the scene folder or the folder above it")


def read_instance_id_map(path: Path) -> dict[int, str]:
    """instance_id_map.txt (``name id`` per line) → {id: name}."""
    out: dict[int, str] = {}
    for k, line in enumerate(_read_lines(path), start=1):
        parts = line.split()
        if len(parts) != 2 or not parts[1].lstrip("-").isdigit():
            raise DataError(f"{path}: line {k} is {line!r}, expected 'name id'")
        out[int(parts[1])] = parts[0]
    if not out:
        raise DataError(f"{path}: empty")
    return out


def read_present_instance_names(path: Path) -> tuple[str, ...]:
    """present_instance_names.txt → the instance names, in file order."""
    return _read_lines(path)


#: The frame folders of a scene: colour (``<name>``) and 16-bit depth in mm (`depth_file_name`).
RGB_DIR, DEPTH_DIR = "jpg_rgb", "high_res_depth"


def depth_file_name(image_name: str) -> str:
    """The depth frame's file name of an image (in `DEPTH_DIR`): ``name[:13] + "03.png"``."""
    return image_name[:13] + "03.png"


#: A scene folder's metadata files (what `mapping.avd.load_scene` reads besides the frames), where present.
METADATA_FILES = ("annotations.json", "image_structs.mat", "cameras.txt", "present_instance_names.txt")


def metadata_files(scene_dir: Path) -> dict[str, Path]:
    """The metadata files of a scene folder that exist, by name, with ``instance_id_map.txt`` found
    where `find_instance_id_map` finds it (the scene folder or its parent)."""
    root = Path(scene_dir)
    out = {name: root / name for name in METADATA_FILES if (root / name).is_file()}
    out["instance_id_map.txt"] = find_instance_id_map(root)
    return out
