"""What an agent outside the toolkit sees and does: the actions in AVD's numbering, the observation
of a frame, and the public part of ``info``. One definition, used by the Gymnasium environment
(`pipelines.env.avd_search`) and by outside policies inside ``pomp-eval`` (`pipelines.methods.outside`).

Actions (`ACTIONS`, AVD's numbering): 0 forward, 1 backward, 2 rotate_cw, 3 rotate_ccw, 4 stop.

The observation is a `dict` (a `gymnasium.spaces.Dict`, `observation_space`):

- ``pose``: int, the pose index (a node of the bundle's pose graph; the bundle is the agent's map);
- ``boxes``: float64 (`ObservationConfig.max_boxes`, 6), the detector's boxes of the target in the
  frame, best first, rows ``[xmin, ymin, xmax, ymax, instance_id, score]`` in the *full* frame's
  pixels (``info["frame_size"]``), zero rows after the first ``n_boxes``;
- ``n_boxes``: int, how many rows of ``boxes`` hold a box (a frame with more keeps its best ones);
- ``rgb``: uint8 (height, width, 3) the frame downscaled to `ObservationConfig.image_size`, only
  where the scene has colour frames (the key is *absent* otherwise, e.g. AVD's metadata-only scenes);
- ``depth``: float32 (height, width) z-depth in metres at the same size (nearest pixel; 0: no
  reading), only where the scene has depth frames;
- ``known_map``: uint8 (rows, cols) with `ObservationConfig.online`: the grid labels the agent has
  observed so far (`mapping.online_map.OnlineMap`'s simulated sensor; 255 unknown, 0 empty,
  1 occlusion, 2 candidate).

Nothing in it comes from the success set or the ground-truth boxes: the boxes are the detector's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from common.errors import PompError
from mapping.avd import DEPTH_UNITS_PER_M, AvdScene
from mapping.bundle import MapBundle
from pipelines.episode.context import EpisodeContext, cached_depth_m
from pipelines.episode.stepper import Frame

#: The actions, in AVD's numbering (``env.step(i)`` takes ``ACTIONS[i]``).
ACTIONS = ("forward", "backward", "rotate_cw", "rotate_ccw", "stop")
#: The index of ``stop``.
STOP = ACTIONS.index("stop")
#: The largest depth a frame can hold (AVD's 16-bit depth images), metres.
MAX_DEPTH_M = float(np.float32(65535 / DEPTH_UNITS_PER_M))


@dataclass(frozen=True)
class ObservationConfig:
    """Which parts the observation has, and their sizes."""

    image_size: tuple[int, int] | None = (160, 90)
    """(width, height) of ``rgb`` and ``depth``, pixels; None: neither (no frame is read)."""
    depth: bool = True
    """Add ``depth`` where the scene has depth frames."""
    max_boxes: int = 8
    """Rows of ``boxes``, count (a frame with more detections keeps its best ones)."""
    online: bool = False
    """Add ``known_map``, the map the agent has observed so far (the online setting)."""

    def __post_init__(self) -> None:
        if self.image_size is not None and (len(self.image_size) != 2 or min(self.image_size) < 1):
            raise PompError(f"image_size must be (width, height) in pixels, got {self.image_size!r}")
        if self.max_boxes < 1:
            raise PompError(f"max_boxes must be >= 1, got {self.max_boxes}")


def observation_space(bundle: MapBundle, scene: AvdScene, config: ObservationConfig) -> spaces.Dict:
    """The observation's space on a bundle (see the module)."""
    cam = scene.intrinsics
    # AVD's corners reach the frame's width and height; ids are non-negative ints; scores any confidence
    row_high = np.array([cam.width, cam.height, cam.width, cam.height, 2**31 - 1, np.finfo(np.float64).max])
    parts: dict[str, spaces.Space] = {
        "pose": spaces.Discrete(bundle.pose_graph.n_poses),
        "boxes": spaces.Box(np.zeros((config.max_boxes, 6)), np.tile(row_high, (config.max_boxes, 1)), dtype=np.float64),
        "n_boxes": spaces.Discrete(config.max_boxes + 1),
    }
    if config.image_size is not None:
        w, h = config.image_size
        if scene.has_rgb:
            parts["rgb"] = spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8)
        if config.depth and scene.has_depth:
            parts["depth"] = spaces.Box(0.0, MAX_DEPTH_M, shape=(h, w), dtype=np.float32)
    if config.online:
        parts["known_map"] = spaces.Box(0, 255, shape=bundle.grid.spec.shape, dtype=np.uint8)
    return spaces.Dict(parts)


def move_index(ctx: EpisodeContext, action: int) -> int:
    """The episode's move index (``ctx.actions``) of a move in AVD's numbering (not ``stop``)."""
    name = ACTIONS[action]
    if name not in ctx.actions:
        raise PompError(f"action {action} ({name}) is not among the episode's moves {list(ctx.actions)} (planner.actions)")
    return ctx.actions.index(name)


def boxes_array(frame: Frame, max_boxes: int) -> tuple[np.ndarray, int]:
    """float64 (max_boxes, 6) the frame's detections as rows, zero-padded, and how many there are."""
    out = np.zeros((max_boxes, 6), dtype=np.float64)
    rows = [d.row() for d in frame.detections[:max_boxes]]
    if rows:
        out[: len(rows)] = rows
    return out, len(rows)


class Observer:
    """The observations of one episode, frame by frame (see the module): call `observe` once per
    frame, in order."""

    def __init__(self, ctx: EpisodeContext, config: ObservationConfig = ObservationConfig()) -> None:
        self.ctx = ctx
        self.config = config
        self.space = observation_space(ctx.bundle, ctx.scene, config)
        self._map = None
        if config.online:
            from mapping.online_map import OnlineMap

            b = ctx.bundle
            self._map = OnlineMap(b.grid, b.pose_graph, float(b.hfov_rad), tuple(b.visibility_range_m), footprint_radius_m=b.footprint_radius_m)

    def observe(self, frame: Frame) -> dict[str, Any]:
        """The observation of `frame`."""
        boxes, n = boxes_array(frame, self.config.max_boxes)
        obs: dict[str, Any] = {"pose": np.int64(frame.pose), "boxes": boxes, "n_boxes": np.int64(n)}
        if "rgb" in self.space.spaces:
            obs["rgb"] = self._resize(self.ctx.scene.load_rgb(frame.image), nearest=False)
        if "depth" in self.space.spaces:
            depth = cached_depth_m(str(self.ctx.scene.root.resolve()), frame.image)
            w, h = self.config.image_size
            obs["depth"] = np.zeros((h, w), np.float32) if depth is None else self._resize(depth.astype(np.float32), nearest=True)
        if self._map is not None:
            self._map.observe(frame.pose)
            obs["known_map"] = self._map.labels.copy()
        return obs

    def _resize(self, image: np.ndarray, nearest: bool) -> np.ndarray:
        import cv2

        w, h = self.config.image_size
        if image.shape[1] == w and image.shape[0] == h:
            return image.copy()
        # area averaging for colour; depth keeps real readings (an average would mix near and far)
        return cv2.resize(image, (w, h), interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)

    def info(self, frame: Frame, moved: bool = True) -> dict[str, Any]:
        """The public ``info`` of a step: moves made, the image name, whether the move (if
        `moved`: a move led here this step) was blocked."""
        return {"step": frame.step, "image": frame.image, "blocked": frame.blocked and moved}

    def reset_info(self, frame: Frame) -> dict[str, Any]:
        """``info`` at the start: `info`, and what the agent is told (the target, the budget, the map)."""
        spec, cam = self.ctx.spec, self.ctx.scene.intrinsics
        return {
            **self.info(frame, moved=False),
            "target": spec.target,
            "target_ids": sorted(int(i) for i in self.ctx.target_ids),
            "start_image": spec.start_image,
            "max_steps": spec.max_steps,
            "bundle_dir": spec.bundle_dir,
            "frame_size": (int(cam.width), int(cam.height)),
            "actions": ACTIONS,
        }
