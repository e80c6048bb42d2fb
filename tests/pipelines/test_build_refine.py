"""The ``refine`` stage of `pomp-build-map` on a tiny synthetic kinect scene: the refined poses go
into cameras.npz and the pose graph (nearer the exact poses than image_structs.mat's), a rerun
skips the stage, ``refine.enabled=false`` and source ``posegraph`` keep the scene's poses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapping.avd import load_scene
from mapping.build_config import load_build_config
from mapping.bundle import FILES
from pipelines.mapbuild.orchestrator import build_map


@pytest.fixture(scope="module")
def kinect_scene(tmp_path_factory) -> Path:
    from mapping.synthetic import make_scene

    out = tmp_path_factory.mktemp("scene") / "tiny_kinect"
    make_scene(out, "tiny", seed=0, width=320, height=180, sensor="kinect")
    return out


@pytest.fixture(scope="module")
def built(kinect_scene, tmp_path_factory):
    return build_map(kinect_scene, tmp_path_factory.mktemp("bundle") / "b", source="rgbd", rrd=False)


def _centre_error_m(scene_dir: Path, names: tuple[str, ...], T: np.ndarray) -> np.ndarray:
    """x-y distance of each camera centre from the exact one, metres (the planar refinement leaves
    heights as they are)."""
    exact = json.loads((scene_dir / "ground_truth" / "poses.json").read_text())
    return np.array([np.linalg.norm(T[i, :2, 3] - np.asarray(exact[n]["T_world_cam"])[:2, 3]) for i, n in enumerate(names)])


def test_refined_poses_are_the_bundles_poses(kinect_scene, built) -> None:
    bundle = built.bundle
    info = bundle.manifest["stages"]["refine"]["info"]
    assert info["applied"] and bundle.manifest["stages"]["ingest"]["info"]["poses"] == "refined"
    with np.load(bundle.path / FILES["refined_poses"]) as z:
        assert np.array_equal(z["T_world_cam"], bundle.camera_poses)
    g = bundle.pose_graph
    assert np.array_equal(g.position_xy_m, bundle.camera_poses[:, :2, 3]) and np.array_equal(g.camera_z_m, bundle.camera_poses[:, 2, 3])
    scene = load_scene(kinect_scene)
    read = np.stack([im.T_world_cam for im in scene.images])
    before, after = _centre_error_m(kinect_scene, g.image_names, read), _centre_error_m(kinect_scene, g.image_names, bundle.camera_poses)
    # Per position 2 cm drift, 0.5 degree yaw and a 1 % scale are removed; the per-image 5 mm stays.
    assert np.median(after) < 0.5 * np.median(before) and np.percentile(after, 90) < 0.5 * np.percentile(before, 90)


def test_rerun_skips_refine_and_disabling_it_keeps_the_scene_poses(kinect_scene, built, tmp_path) -> None:
    import shutil

    out = tmp_path / "b"
    shutil.copytree(built.bundle.path, out)
    r = build_map(kinect_scene, out, source="rgbd", rrd=False)
    assert all(s.skipped for s in r.stages if s.name != "ingest"), r.table()
    r = build_map(kinect_scene, out, load_build_config(overrides=["refine.enabled=false"]), source="rgbd", rrd=False)
    assert "refine" not in r.bundle.manifest["stages"] and not (out / FILES["refined_poses"]).exists()
    read = np.stack([im.T_world_cam for im in load_scene(kinect_scene).images])
    assert np.array_equal(r.bundle.camera_poses, read) and r.bundle.manifest["stages"]["ingest"]["info"]["poses"] == "scene"


def test_posegraph_source_has_no_refine_stage(kinect_scene, tmp_path) -> None:
    r = build_map(kinect_scene, tmp_path / "pg", source="posegraph", rrd=False)
    assert "refine" not in r.bundle.manifest["stages"] and "refine" not in {s.name for s in r.stages}
    read = np.stack([im.T_world_cam for im in load_scene(kinect_scene).images])
    assert np.array_equal(r.bundle.camera_poses, read)
