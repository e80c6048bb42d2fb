"""The pose graph G of a scene: nodes are AVD images (poses), edges are AVD moves.

Frames and units: positions are world x-y in metres (world +z up, see `mapping.avd`); headings are
the yaw of the camera's optical axis in the world x-y plane, radians, counter-clockwise from +x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: AVD's move pointers, in the column order of `PoseGraph.next_pose`.
ACTION_NAMES: tuple[str, ...] = ("forward", "backward", "left", "right", "rotate_cw", "rotate_ccw")
#: The moves the POMP paper plans with (AVD's left/right excluded).
POMP_ACTIONS: tuple[str, ...] = ("forward", "backward", "rotate_cw", "rotate_ccw")
BLOCKED = -1


@dataclass(frozen=True)
class PoseGraph:
    """Poses and the moves between them.

    Attributes:
        image_names: (N,) AVD image file names, one per pose; the pose index is the position here.
        position_xy_m: float64 (N, 2) world x-y of the camera centre, metres.
        camera_z_m: float64 (N,) world z of the camera centre, metres.
        heading_rad: float64 (N,) yaw of the optical axis, radians in (-pi, pi].
        next_pose: int32 (N, len(ACTION_NAMES)) pose reached by each move; BLOCKED (-1) if blocked.
        position_id: int32 (N,) index of the physical position (the 12 views of one spot share it).
    """

    image_names: tuple[str, ...]
    position_xy_m: np.ndarray
    camera_z_m: np.ndarray
    heading_rad: np.ndarray
    next_pose: np.ndarray
    position_id: np.ndarray

    @property
    def n_poses(self) -> int:
        return len(self.image_names)

    def index_of(self, image_name: str) -> int:
        """Pose index of an image name; KeyError with the name if absent."""
        try:
            return self._index[image_name]
        except KeyError:
            raise KeyError(f"image {image_name!r} is not a pose of this graph") from None

    @property
    def _index(self) -> dict[str, int]:
        cached = self.__dict__.get("_index_cache")
        if cached is None:
            cached = {n: i for i, n in enumerate(self.image_names)}
            object.__setattr__(self, "_index_cache", cached)
        return cached

    def action_columns(self, actions: tuple[str, ...]) -> np.ndarray:
        """Column indices of `next_pose` for the given action names."""
        unknown = [a for a in actions if a not in ACTION_NAMES]
        if unknown:
            raise ValueError(f"unknown actions {unknown}; valid: {list(ACTION_NAMES)}")
        return np.array([ACTION_NAMES.index(a) for a in actions], dtype=np.int64)

    def transitions(self, actions: tuple[str, ...] = POMP_ACTIONS) -> np.ndarray:
        """int32 (N, len(actions)) next pose per action, with a blocked move staying in place."""
        nxt = self.next_pose[:, self.action_columns(actions)].copy()
        stay = np.broadcast_to(np.arange(self.n_poses, dtype=np.int32)[:, None], nxt.shape)
        return np.where(nxt == BLOCKED, stay, nxt).astype(np.int32)

    def save_npz(self, path: str) -> None:
        with open(path, "wb") as f:
            np.savez_compressed(
                f,
                image_names=np.asarray(self.image_names, dtype=np.str_),
                position_xy_m=self.position_xy_m,
                camera_z_m=self.camera_z_m,
                heading_rad=self.heading_rad,
                next_pose=self.next_pose,
                position_id=self.position_id,
                action_names=np.asarray(ACTION_NAMES, dtype=np.str_),
            )

    @staticmethod
    def load_npz(path: str) -> "PoseGraph":
        try:
            with np.load(path, allow_pickle=False) as z:
                if tuple(str(a) for a in z["action_names"]) != ACTION_NAMES:
                    raise ValueError("action columns differ from this version's ACTION_NAMES")
                graph = PoseGraph(
                    image_names=tuple(str(n) for n in z["image_names"]),
                    position_xy_m=np.asarray(z["position_xy_m"], dtype=np.float64),
                    camera_z_m=np.asarray(z["camera_z_m"], dtype=np.float64),
                    heading_rad=np.asarray(z["heading_rad"], dtype=np.float64),
                    next_pose=np.asarray(z["next_pose"], dtype=np.int32),
                    position_id=np.asarray(z["position_id"], dtype=np.int32),
                )
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"{path}: not a pose-graph file ({exc})") from None
        n = graph.n_poses
        if graph.position_xy_m.shape != (n, 2) or graph.next_pose.shape != (n, len(ACTION_NAMES)):
            raise ValueError(f"{path}: pose-graph arrays disagree in length")
        return graph
