"""The depth cleaning before TSDF integration (`mapping.depth_filter`) and the robust floor
(`mapping.reconstruct.estimate_floor_z`): flying pixels go, both sides of an edge and slanted
surfaces stay; the floor is the lowest plane, not a dominant sofa seat, and never far from the
cameras' nominal height."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.build_config import ReconstructConfig
from mapping.depth_filter import filter_depth_mm
from mapping.reconstruct import estimate_floor_z

CFG = ReconstructConfig()
FX = 178.0  # AVD's Kinect at 320 px wide: a 2-pixel window


def _edge_frame() -> np.ndarray:
    """uint16 mm: a box face at 1.5 m on the left half, the wall at 3 m on the right, and a column of
    mixed pixels between them."""
    d = np.full((40, 60), 3000, dtype=np.uint16)
    d[:, :30] = 1500
    d[:, 30] = 2200  # flying pixels
    return d


def test_flying_pixels_go_and_both_sides_of_the_edge_stay() -> None:
    d = _edge_frame()
    out = filter_depth_mm(d, FX, CFG)
    assert not out[:, 30].any()
    np.testing.assert_array_equal(out[:, :30], d[:, :30])  # the near side: the object's silhouette
    np.testing.assert_array_equal(out[:, 31:], d[:, 31:])  # the far side: the background
    assert d[:, 30].all()  # the input is not changed


def test_a_slanted_plane_is_no_edge() -> None:
    # A wall seen at 70 degrees: depth grows by tan(70 deg) / fx, ~1.5 %, per pixel across the row.
    z = 1500.0 * 1.015 ** np.arange(60)
    d = np.tile(np.round(z).astype(np.uint16), (40, 1))
    np.testing.assert_array_equal(filter_depth_mm(d, FX, CFG), d)


def test_speckle_in_a_hole_goes_and_the_filter_can_be_turned_off() -> None:
    d = np.zeros((40, 60), dtype=np.uint16)
    d[10:30, 10:50] = 2000
    d[35, 5] = 2000  # an isolated reading
    d[2, 2:4] = 2500  # a pair: one neighbour each
    out = filter_depth_mm(d, FX, CFG)
    assert out[35, 5] == 0 and not out[2, 2:4].any() and (out[10:30, 10:50] == 2000).all()
    off = ReconstructConfig(edge_jump_m=0.0, edge_jump_rel=0.0, min_valid_neighbours=0)
    np.testing.assert_array_equal(filter_depth_mm(_edge_frame(), FX, off), _edge_frame())


def _patch(z: float, x0: float, y0: float, size: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A horizontal n x n vertex grid at height z, triangulated, wound to face up."""
    xs, ys = np.meshgrid(np.linspace(x0, x0 + size, n), np.linspace(y0, y0 + size, n))
    v = np.stack([xs.ravel(), ys.ravel(), np.full(n * n, z)], axis=1).astype(np.float32)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    t = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int32)
    return v, t


def _mesh(*patches: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    vs, ts, off = [], [], 0
    for v, t in patches:
        vs.append(v)
        ts.append(t + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(ts)


def test_floor_is_the_lowest_plane_not_the_dominant_sofa_seat() -> None:
    # A glossy floor leaves ~150 floor vertices; sofa seats at 0.45 m give thousands.
    sofa = _patch(0.45, 0.0, 0.0, 2.0, 60)
    floor = _patch(0.0, 3.0, 0.0, 1.0, 13)
    z, source = estimate_floor_z(*_mesh(sofa, floor), camera_plane_z_m=1.0, fallback_z_m=0.0, cfg=CFG)
    assert source == "lowest-plane" and z == pytest.approx(0.0, abs=0.01)
    z, source = estimate_floor_z(*_mesh(sofa), camera_plane_z_m=1.0, fallback_z_m=0.0, cfg=CFG)
    assert source == "cameras" and z == 0.0  # 0.45 m below the prior: not believed
    z, source = estimate_floor_z(*_mesh(_patch(0.02, 0.0, 0.0, 3.0, 40)), camera_plane_z_m=1.0, fallback_z_m=0.0, cfg=CFG)
    assert source == "ransac" and z == pytest.approx(0.02, abs=1e-3)


def _reference_filter(raw: np.ndarray, fx: float, cfg: ReconstructConfig) -> np.ndarray:
    """The rule of the module docstring, written out in float64 over the whole frame."""
    import cv2

    from mapping.depth_filter import edge_radius_px

    out = raw.copy()
    valid = raw > 0
    k = 2 * edge_radius_px(fx, cfg) + 1
    big = np.where(valid, raw, 65535).astype(np.uint16)
    nearest = cv2.erode(big, np.ones((k, k), np.uint8), borderType=cv2.BORDER_REPLICATE).astype(np.float64)
    farthest = cv2.dilate(raw, np.ones((k, k), np.uint8), borderType=cv2.BORDER_REPLICATE).astype(np.float64)
    z = raw.astype(np.float64)
    threshold = cfg.edge_jump_m * 1000.0 + cfg.edge_jump_rel * z
    out[valid & (z - nearest > threshold) & (farthest - z > threshold)] = 0
    padded = np.pad(out > 0, 1)
    neighbours = sum(padded[1 + dy : padded.shape[0] - 1 + dy, 1 + dx : padded.shape[1] - 1 + dx].astype(int)
                     for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx)  # fmt: skip
    out[(out > 0) & (neighbours < cfg.min_valid_neighbours)] = 0
    return out


@pytest.mark.parametrize("cfg", [CFG, ReconstructConfig(edge_jump_m=0.0, edge_jump_rel=0.04), ReconstructConfig(edge_jump_m=0.1, edge_jump_rel=0.0, min_valid_neighbours=5)])
def test_the_screened_filter_decides_like_the_float64_rule(cfg: ReconstructConfig) -> None:
    """The filter screens in float32 before deciding in float64: on random frames with jumps that
    sit exactly on the threshold (whole millimetres) its output equals the rule's, pixel for pixel."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        base = rng.choice([1000, 1250, 1500, 2000, 3000, 4000], size=(48, 64)).astype(np.int64)
        jitter = rng.choice([0, 0, 0, 30, 70, 110, 140, 170, -70], size=base.shape)  # 30 + 0.04 z lands on whole mm here
        raw = np.clip(base + jitter, 0, 65535).astype(np.uint16)
        raw[rng.random(raw.shape) < 0.1] = 0
        np.testing.assert_array_equal(filter_depth_mm(raw, FX, cfg), _reference_filter(raw, FX, cfg))
