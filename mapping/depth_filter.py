"""Cleaning a raw depth frame before TSDF integration: flying pixels, edge shadows, speckle.

A time-of-flight depth camera (AVD's Kinect v2) returns mixed ("flying") readings along object
edges: depths between the near and the far surface, floating in free space. Integrated once, a
flying pixel leaves a zero crossing that no later frame carves away (the TSDF only updates voxels
within the truncation distance of each frame's surface), and the z-band cut turns it into an
OCCLUSION cell. `filter_depth_mm` drops, in a uint16 millimetre frame (0 = no reading):

- every reading that floats between two surfaces: with a valid neighbour (within
  `edge_window_rad`, at least 2 pixels) nearer *and* one farther, each by more than
  ``edge_jump_m + edge_jump_rel * z``. A flying pixel lies between the near and the far side of an
  edge; both sides themselves are kept (the background right behind an edge may be all a view
  shows of it), and so is a smooth slanted surface, unless seen so obliquely (beyond ~80 degrees)
  that its depth jumps like an edge;
- every reading with fewer than `min_valid_neighbours` valid readings among its 8 neighbours
  (isolated speckle left in a hole).

Pure numpy / OpenCV; the window is an angle, so a frame at any resolution is filtered alike.
"""

from __future__ import annotations

import numpy as np

from mapping.build_config import ReconstructConfig


def edge_radius_px(fx_px: float, cfg: ReconstructConfig) -> int:
    """Half-size of the flying-pixel filter's square window, pixels: `edge_window_rad` at focal length `fx_px`, at least 2."""
    return max(2, int(np.ceil(cfg.edge_window_rad * fx_px)))


def filter_depth_mm(raw_mm: np.ndarray, fx_px: float, cfg: ReconstructConfig) -> np.ndarray:
    """uint16 (H, W) `raw_mm` with flying pixels and speckle set to 0 (a copy).

    Args:
        raw_mm: uint16 (H, W) z-depth, millimetres, 0 = no reading.
        fx_px: the frame's horizontal focal length, pixels (sizes the edge window).
        cfg: ``edge_jump_m``, ``edge_jump_rel``, ``edge_window_rad``, ``min_valid_neighbours``.
    """
    import cv2

    raw = np.asarray(raw_mm)
    out = raw.copy()
    valid = raw > 0
    if not valid.any():
        return out
    if cfg.edge_jump_rel > 0 or cfg.edge_jump_m > 0:
        k = 2 * edge_radius_px(fx_px, cfg) + 1
        kernel = np.ones((k, k), dtype=np.uint8)
        big = raw.copy()
        big[~valid] = 65535
        nearest = cv2.erode(big, kernel, borderType=cv2.BORDER_REPLICATE)  # <= raw where valid
        farthest = cv2.dilate(raw, kernel, borderType=cv2.BORDER_REPLICATE)  # >= raw
        # Screened in float32 with a 1 mm margin (float32 rounding of these mm values is below
        # 0.01 mm), then only the edge pixels that pass are decided in float64: a whole frame in
        # float64 cost as much as integrating it, and the decisions stay the same bit for bit.
        z32 = raw.astype(np.float32)
        margin_mm = np.float32(cfg.edge_jump_m * 1000.0 - 1.0) + np.float32(cfg.edge_jump_rel) * z32
        v, u = np.nonzero(valid & (z32 - nearest > margin_mm) & (farthest - z32 > margin_mm))
        z = raw[v, u].astype(np.float64)
        threshold_mm = cfg.edge_jump_m * 1000.0 + cfg.edge_jump_rel * z
        flying = (z - nearest[v, u] > threshold_mm) & (farthest[v, u] - z > threshold_mm)
        out[v[flying], u[flying]] = 0
    if cfg.min_valid_neighbours > 0:
        kept = (out > 0).astype(np.uint8)
        count = cv2.boxFilter(kept, cv2.CV_16S, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
        out[(kept > 0) & (count - 1 < cfg.min_valid_neighbours)] = 0
    return out
