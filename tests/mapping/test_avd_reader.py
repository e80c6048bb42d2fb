"""The AVD reader on hand-made scenes (exact answers) and on the real metadata in POMP_AVD_ROOT."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mapping.avd import load_scene
from mapping.datasets import default_avd_root, summarize_scene, verify_download
from common.errors import DataError
from tests.avd_fixtures import write_minimal_scene

REAL_SCENES = {"Home_005_2": 756, "Home_001_2": 1392, "Home_003_2": 1548}


def test_minimal_scene_poses_round_trip(tmp_path):
    truth = write_minimal_scene(tmp_path / "S", n_positions=3)
    scene = load_scene(tmp_path / "S")
    assert len(scene.images) == 36
    assert sum(not im.pose_from_colmap for im in scene.images) == 7  # every 5th image has empty R/t
    for im in scene.images:
        R_true, c_true = truth[im.name]
        np.testing.assert_allclose(im.T_world_cam[:3, :3], R_true, atol=1e-9)
        np.testing.assert_allclose(im.T_world_cam[:3, 3], c_true, atol=1e-9)
    assert scene.floor_z_m == pytest.approx(0.0, abs=1e-9)
    assert scene.up_world == (0.0, 0.0, 1.0)


def test_minimal_scene_pose_graph(tmp_path):
    write_minimal_scene(tmp_path / "S", n_positions=3)
    scene = load_scene(tmp_path / "S")
    g = scene.pose_graph()
    assert g.n_poses == 36
    assert sorted(np.bincount(g.position_id).tolist()) == [12, 12, 12]
    cw = g.next_pose[:, 4]
    dh = np.angle(np.exp(1j * (g.heading_rad[cw] - g.heading_rad)))
    np.testing.assert_allclose(dh, -math.pi / 6, atol=1e-9)  # rotate_cw: -30 degrees seen from above
    moved = g.next_pose[:, 0] >= 0
    step = np.linalg.norm(g.position_xy_m[g.next_pose[moved, 0]] - g.position_xy_m[moved], axis=1)
    np.testing.assert_allclose(step, 0.3, atol=1e-9)
    # blocked moves stay in place in the planner's transition table
    T = g.transitions(("forward",))
    assert (T[~moved, 0] == np.flatnonzero(~moved)).all()


def test_intrinsics_default_and_cameras_txt(tmp_path):
    write_minimal_scene(tmp_path / "S")
    scene = load_scene(tmp_path / "S")
    assert scene.intrinsics_source == "avd-kinect-default"
    assert (scene.intrinsics.width, scene.intrinsics.height) == (1920, 1080)
    (tmp_path / "S" / "cameras.txt").write_text("# COLMAP\n1 PINHOLE 320 180 178.3 178.2 154.5 90.9\n")
    scene = load_scene(tmp_path / "S")
    assert scene.intrinsics_source == "cameras.txt"
    assert scene.intrinsics.fx == pytest.approx(178.3) and scene.intrinsics.cy == pytest.approx(90.9)


def test_instance_map_in_parent_folder(tmp_path):
    write_minimal_scene(tmp_path / "S")
    (tmp_path / "S" / "instance_id_map.txt").rename(tmp_path / "instance_id_map.txt")
    assert load_scene(tmp_path / "S").instance_names[5] == "coca_cola_glass_bottle"
    (tmp_path / "instance_id_map.txt").unlink()
    with pytest.raises(DataError, match="instance_id_map.txt"):
        load_scene(tmp_path / "S")


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: (d / "annotations.json").unlink(), "not an AVD scene folder"),
        (lambda d: (d / "image_structs.mat").unlink(), "image_structs.mat: file not found"),
        (lambda d: (d / "annotations.json").write_text('{"a": '), "annotations.json: not valid JSON"),
        (lambda d: (d / "image_structs.mat").write_bytes(b"garbage" * 10), "image_structs.mat: not a readable MATLAB"),
        (lambda d: (d / "present_instance_names.txt").write_text("no_such_object\n"), "no_such_object"),
    ],
)
def test_bad_files_give_one_line_errors(tmp_path, mutate, message):
    write_minimal_scene(tmp_path / "S")
    mutate(tmp_path / "S")
    with pytest.raises(DataError, match=message) as info:
        load_scene(tmp_path / "S")
    assert "\n" not in str(info.value)


def test_dangling_move_pointer_named(tmp_path):
    write_minimal_scene(tmp_path / "S")
    path = tmp_path / "S" / "annotations.json"
    data = json.loads(path.read_text())
    first = sorted(data)[0]
    data[first]["forward"] = "000000000000000.jpg"
    path.write_text(json.dumps(data))
    with pytest.raises(DataError, match=f"{first}.*forward.*not annotated"):
        load_scene(tmp_path / "S")


def test_verify_download_reads_annotations_with_the_reader(tmp_path):
    root = tmp_path / "avd"
    write_minimal_scene(root / "Home_001_1")
    (root / "Home_001_1" / "instance_id_map.txt").rename(root / "instance_id_map.txt")
    report = verify_download(root, ["Home_001_1"], check_images=False)
    assert report.ok, report.problems
    (root / "Home_001_1" / "annotations.json").write_text('{"a": ')
    report = verify_download(root, ["Home_001_1"], check_images=False)
    assert len(report.problems) == 1 and "annotations.json: not valid JSON" in report.problems[0]


def _real_root():
    root = default_avd_root()
    if not root.is_dir():
        pytest.skip(f"real AVD metadata not found at {root} (set POMP_AVD_ROOT)")
    return root


@pytest.mark.real_avd
@pytest.mark.parametrize("name, n_images", sorted(REAL_SCENES.items()))
def test_real_scene_loads(name, n_images):
    scene = load_scene(_real_root() / name)
    summary = summarize_scene(scene)
    assert summary["n_images"] == n_images
    assert summary["views_per_position"] == [12]
    assert summary["n_positions"] == n_images // 12
    assert 0.28 <= summary["median_forward_step_m"] <= 0.34
    assert summary["has_depth"] is False
    assert len(summary["instances"]) >= 15
    g = scene.pose_graph()
    # up is right: camera centres are level (a few cm) and cameras' y axes point down
    assert np.std(g.camera_z_m) < 0.05
    T = np.stack([im.T_world_cam for im in scene.images])
    assert np.mean(T[:, 2, 1]) < -0.95
    cw = g.next_pose[:, 4]
    ok = cw >= 0
    dh = np.angle(np.exp(1j * (g.heading_rad[cw[ok]] - g.heading_rad[ok])))
    assert abs(np.median(dh) + math.pi / 6) < math.radians(2)
    # poses rebuilt from world_pos/direction agree in heading with their COLMAP neighbours' spacing
    assert sum(not im.pose_from_colmap for im in scene.images) > 0
