"""TSDF reconstruction of a tiny synthetic scene: the mesh lies on the true surfaces, bad frames
(missing, unreadable, too sparse for Open3D, nothing within range) are skipped and counted, the mesh survives a PLY round trip, normals face free space."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.avd import load_scene
from mapping.build_config import ReconstructConfig
from mapping.reconstruct import load_mesh_ply, reconstruct, save_mesh_ply


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from mapping.synthetic import make_scene

    out = tmp_path_factory.mktemp("recon") / "tiny"
    make_scene(out, "tiny", seed=1, width=128, height=72)
    depth = sorted((out / "high_res_depth").glob("*.png"))
    depth[0].unlink()
    depth[1].write_bytes(b"garbage")
    import cv2

    sliver = np.zeros((72, 128), dtype=np.uint16)
    sliver[1:71, 65] = 600  # one column of valid depth: Open3D's strided block search finds nothing
    cv2.imwrite(str(depth[2]), sliver)
    cv2.imwrite(str(depth[3]), np.full((72, 128), 9000, dtype=np.uint16))  # nothing within range
    return load_scene(out)


@pytest.fixture(scope="module")
def rec(scene):
    return reconstruct(scene, ReconstructConfig(voxel_size_m=0.04, sdf_trunc_m=0.16))


def test_mesh_lies_on_the_true_surfaces(scene, rec) -> None:
    import open3d as o3d

    gt = o3d.t.io.read_triangle_mesh(str(scene.root / "ground_truth" / "mesh.ply"))
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(gt)
    d = rs.compute_distance(o3d.core.Tensor(rec.vertices_m)).numpy()
    assert len(rec.triangles) > 1000
    assert np.median(d) < 0.02 and np.quantile(d, 0.95) < 0.06


def test_bad_frames_are_skipped_and_counted(scene, rec) -> None:
    assert rec.skip_counts.get("depth missing or unreadable") == 2
    assert rec.skip_counts.get("depth too sparse to integrate") == 1
    assert rec.skip_counts.get("depth empty (nothing within range)") == 1
    assert len(rec.frames_integrated) + len(rec.skipped) == len(scene.images)


def test_floor_and_orientation(scene, rec) -> None:
    assert abs(rec.floor_z_m - 0.0) < 0.05
    t = rec.vertices_m[rec.triangles].astype(np.float64)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    tops = (t[:, :, 2].mean(1) < 0.9) & (np.abs(n[:, 2]) > 0.9 * np.linalg.norm(n, axis=1))
    assert (n[tops, 2] > 0).mean() > 0.9  # horizontal surfaces below the camera face up


def test_ply_round_trip(rec, tmp_path) -> None:
    save_mesh_ply(tmp_path / "m.ply", rec)
    v, t, c = load_mesh_ply(tmp_path / "m.ply")
    np.testing.assert_allclose(v, rec.vertices_m, atol=1e-6)
    np.testing.assert_array_equal(t, rec.triangles)
    assert c is not None and c.shape == v.shape


def test_same_frames_give_the_same_mesh_bytes(scene, rec, tmp_path) -> None:
    """Open3D lists a mesh's vertices in its threaded hash map's order, which changes from run to
    run; the reconstruction sorts them, so a second run writes the same file."""
    again = reconstruct(scene, ReconstructConfig(voxel_size_m=0.04, sdf_trunc_m=0.16))
    np.testing.assert_array_equal(again.vertices_m, rec.vertices_m)
    np.testing.assert_array_equal(again.triangles, rec.triangles)
    assert again.floor_z_m == rec.floor_z_m
    save_mesh_ply(tmp_path / "a.ply", rec)
    save_mesh_ply(tmp_path / "b.ply", again)
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()
    order = np.lexsort((rec.vertices_m[:, 2], rec.vertices_m[:, 1], rec.vertices_m[:, 0]))
    assert np.array_equal(order, np.arange(len(order)))
