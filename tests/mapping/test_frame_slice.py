"""mapping.frame_zband: a depth frame as a mesh (back-projection, depth edges, normals to the
camera) cut by the z-band rules; and the online map fed with sliced frames of the tiny synthetic
scene (its labels agree with the bundle's grid where it knows them)."""

from __future__ import annotations

import math

import numpy as np

from mapping.build_config import SliceConfig
from mapping.frame_zband import floor_and_raised, frame_mesh, frame_slicer, slice_frame
from mapping.grid import GridSpec, Label
from mapping.intrinsics import CameraIntrinsics
from mapping.online_map import OnlineMap
from pipelines.episode.context import bundle_and_scene

K = CameraIntrinsics(width=64, height=48, fx=40.0, fy=40.0, cx=31.5, cy=23.5)
# camera at (0, 0, 1) m looking along world +x: camera z → world +x, x → world -y, y → world -z
T = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.0], [0, 0, 0, 1]], dtype=np.float64)
SPEC = GridSpec((-1.0, -2.0), 0.1, (40, 40))


def test_a_flat_wall_backprojects_in_front_with_normals_to_the_camera():
    depth = np.full((48, 64), 2.0)
    v, t = frame_mesh(depth, T, K, (0.2, 4.0), stride=2)
    assert np.allclose(v[:, 0], 2.0)  # constant z-depth: the plane x = 2 m
    assert v[:, 2].max() > 1.5 and v[:, 2].min() < 0.5  # spans heights above and below the camera
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    assert (n[:, 0] < 0).all()  # facing back toward the camera (at x = 0)


def test_depth_edges_and_missing_or_far_pixels_make_no_triangles():
    depth = np.full((48, 64), 2.0)
    depth[:, 32:] = 3.0  # a step: two surfaces
    depth[:4, :] = 0.0  # missing
    depth[-4:, :] = 9.0  # beyond range
    v, t = frame_mesh(depth, T, K, (0.2, 4.0), stride=2)
    x = v[t][:, :, 0]  # world x = depth here
    assert (x.max(1) <= 1.1 * x.min(1)).all()  # no triangle bridges the step
    assert set(np.round(np.unique(v[:, 0]), 6)) == {2.0, 3.0}


def test_slice_marks_the_band_as_occlusion_and_every_surface_as_observed():
    depth = np.full((48, 64), 2.0)
    v, t = frame_mesh(depth, T, K, (0.2, 4.0), stride=2)
    cfg = SliceConfig(band_m=(0.95, 1.25), surface_offset_m=0.03)
    occ, observed, _, _ = slice_frame(v, t, 0.0, SPEC, cfg)  # floor at z = 0: the band is z in [0.95, 1.25]
    centres = SPEC.cell_to_world(np.argwhere(occ))
    assert occ.any() and (np.abs(centres[:, 0] - 2.05) < 0.06).all()  # the wall's cells, pushed into the solid
    assert (observed | ~occ).all() and observed.sum() >= occ.sum()
    occ_low = slice_frame(v, t, 5.0, SPEC, cfg)[0]  # the band far above the wall's top: nothing occludes
    assert not occ_low.any()


def test_open_floor_is_floor_seen_with_nothing_on_it():
    """A camera 1 m up, pitched 40° down, over a floor with a box top 0.5 m high on it: the floor's
    cells are floor, the box's cells raised, and no cell under the box is open floor."""
    c, s = np.cos(np.deg2rad(40.0)), np.sin(np.deg2rad(40.0))
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0, -s, c], [-1, 0, 0], [0, -c, -s]])  # columns: camera x, y, z in the world
    pose[:3, 3] = (0.0, 0.0, 1.0)
    rr, cc = np.mgrid[0:48, 0:64]
    ray = np.stack([(cc - K.cx) / K.fx, (rr - K.cy) / K.fy, np.ones((48, 64))], -1) @ pose[:3, :3].T  # world, per metre of z-depth
    down = ray[..., 2] < -1e-3
    depth = np.where(down, 1.0 / np.where(down, -ray[..., 2], 1.0), 0.0)  # the floor z = 0
    top = np.where(down, 0.5 / np.where(down, -ray[..., 2], 1.0), 0.0)  # the plane z = 0.5
    hit = ray * top[..., None] + pose[:3, 3]
    on_box = down & (hit[..., 0] > 1.0) & (hit[..., 0] < 1.3) & (np.abs(hit[..., 1]) < 0.3)
    depth[on_box] = top[on_box]
    v, t = frame_mesh(depth, pose, K, (0.2, 4.0), stride=1)
    floor, raised = slice_frame(v, t, 0.0, SPEC, SliceConfig())[2:]
    open_ = SPEC.cell_to_world(np.argwhere(floor & ~raised))
    box = SPEC.cell_to_world(np.argwhere(raised))
    assert len(open_) > 20 and len(box) > 2 and (np.abs(box[:, 1]) < 0.4).all() and ((box[:, 0] > 0.9) & (box[:, 0] < 1.4)).all()
    assert not ((np.abs(open_[:, 1]) < 0.25) & (open_[:, 0] > 1.0) & (open_[:, 0] < 1.3)).any()


def test_a_skirt_bridging_furniture_to_the_floor_counts_by_its_vertices():
    """A box top 0.45 m up at x 1.0-1.2 m, and a skirt triangle from its far edge down to the
    floor at x = 2.0 m (a depth edge the mesh bridged): the floor between is not raised."""
    v = np.array([[1.0, 0.0, 0.45], [1.0, 0.3, 0.45], [1.2, 0.0, 0.45], [1.2, 0.3, 0.45], [2.0, 0.0, 0.0], [2.0, 0.3, 0.0], [2.6, 0.0, 0.0]])
    t = np.array([[0, 2, 1], [1, 2, 3], [2, 4, 3], [4, 6, 5]])
    floor, raised = floor_and_raised(v, t, 0.0, 1.25, SPEC)
    x = SPEC.cell_to_world(np.argwhere(raised))[:, 0]
    assert raised.any() and (x < 1.3).all()  # the box only, not the floor the skirt spans
    xf = SPEC.cell_to_world(np.argwhere(floor))[:, 0]
    assert (xf > 1.9).all() and xf.max() > 2.4  # the floor triangle, rasterised


def test_online_map_from_sliced_frames_agrees_with_the_bundle(tiny_bundle):
    bundle, scene = bundle_and_scene(tiny_bundle)
    m = OnlineMap(bundle.grid, bundle.pose_graph, float(bundle.hfov_rad), tuple(bundle.visibility_range_m),
                  frames=frame_slicer(bundle, scene.load_depth_m), footprint_radius_m=0.15)  # fmt: skip
    changed, seen = m.observe(0)
    for p in range(1, 12):  # the start spot's views, turning in place
        _, seen_last = m.observe(p)
    assert np.array_equal(m.predicted_view(11), seen_last)  # what a visited pose saw is what it is predicted to see
    lab, truth = m.labels.ravel(), bundle.grid.labels.ravel()
    assert changed.size > 0 and m.n_known_cells > changed.size  # more views, more cells
    empty = lab == Label.EMPTY
    # the footprint of known poses, and open floor (the bundle calls floor away from every position CANDIDATE)
    assert empty.any() and (truth[empty] != Label.OCCLUSION).all() and (truth[empty] == Label.EMPTY).mean() > 0.5
    occ = lab == Label.OCCLUSION
    assert occ.sum() > 10 and (truth[occ] == Label.OCCLUSION).mean() > 0.5  # band cells: mostly the bundle's walls
    # the fan's hypothesis cells: CANDIDATE, or UNKNOWN where the frame showed nothing (the floor below the view)
    assert ((lab[seen_last] == Label.CANDIDATE) | (lab[seen_last] == Label.UNKNOWN)).all() and (lab[seen_last] == Label.CANDIDATE).any()
    hyp = m.hypothesis_mask()
    assert not hyp[empty | occ].any()
    assert math.isclose(float(np.mean(lab != Label.UNKNOWN)), m.n_known_cells / lab.size)
