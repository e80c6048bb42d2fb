"""pomp-build-map end to end on a tiny synthetic scene and a real pose-graph scene: bundle round
trip, stage cache, interruption, --force, bad inputs, quality floors, build.rrd read back."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mapping.build_config import BuildConfig, load_build_config
from mapping.bundle import SCHEMA_VERSION, load_bundle
from common.errors import BundleError
from mapping.grid import Label
from pipelines.mapbuild.orchestrator import build_map
from pipelines.cli.build_map import command

AVD_ROOT = Path(os.environ.get("POMP_AVD_ROOT", Path(__file__).resolve().parents[2] / ".." / "shared" / "avd"))


@pytest.fixture(scope="module")
def tiny_scene_dir(tmp_path_factory) -> Path:
    from mapping.synthetic import make_scene

    out = tmp_path_factory.mktemp("scene") / "tiny"
    make_scene(out, "tiny", seed=0, width=160, height=90)
    return out


@pytest.fixture(scope="module")
def tiny_bundle(tiny_scene_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle") / "b"
    report = build_map(tiny_scene_dir, out, BuildConfig(), rrd=True)
    return report


def test_bundle_round_trip_and_contents(tiny_bundle) -> None:
    b = tiny_bundle.bundle
    again = load_bundle(b.path)
    assert again.source == "rgbd" and b.manifest["schema_version"] == SCHEMA_VERSION
    np.testing.assert_array_equal(again.grid.labels, b.grid.labels)
    assert again.pose_graph.n_poses == again.visibility.n_poses == again.camera_poses.shape[0]
    np.testing.assert_array_equal(again.visibility.candidate_cells, again.grid.candidate_cells)
    assert again.reconstruction_path is not None and again.reconstruction_path.is_file()
    assert set(np.unique(again.grid.labels)) <= {int(x) for x in Label}
    for name in ("manifest.json", "config.json", "grid.npz", "posegraph.npz", "cameras.npz", "visibility.npz", "reconstruction.ply", "build.rrd"):
        assert (b.path / name).is_file(), name
    for stage in ("ingest", "reconstruct", "slice", "visibility", "quality", "rrd"):
        st = b.manifest["stages"][stage]
        assert st["status"] == "complete" and "config" in st and "inputs" in st and "seconds" in st
    assert b.manifest["label_meanings"] == {"EMPTY": 0, "OCCLUSION": 1, "CANDIDATE": 2, "UNKNOWN": 255}
    assert abs(again.hfov_rad - again.intrinsics.horizontal_fov_rad) < 1e-9
    # The frames without a COLMAP pose are counted, not fatal.
    info = b.manifest["stages"]["reconstruct"]["info"]
    assert info["frames_integrated"] > 0 and info["frames_skipped"] == sum(info["skip_reasons"].values())


def test_quality_floors_on_tiny(tiny_bundle) -> None:
    q = tiny_bundle.bundle.quality
    assert q is not None
    assert q["occlusion_iou"] >= 0.8
    assert q["visibility_f1"] >= 0.9
    assert q["candidate_precision"] >= 0.8 and q["candidate_recall"] >= 0.8


def test_rerun_skips_unchanged_stages_and_reruns_changed_ones(tiny_scene_dir, tiny_bundle, tmp_path) -> None:
    out = tmp_path / "b"
    shutil.copytree(tiny_bundle.bundle.path, out)
    r = build_map(tiny_scene_dir, out, BuildConfig())
    assert all(s.skipped for s in r.stages if s.name != "ingest"), r.table()
    cfg = load_build_config(overrides=["visibility.range_m=[0.3, 1.5]"])
    r = build_map(tiny_scene_dir, out, cfg)
    ran = {s.name for s in r.stages if not s.skipped}
    assert {"visibility", "quality", "rrd"} <= ran and "reconstruct" not in ran and "slice" not in ran
    assert r.bundle.visibility_range_m == (0.3, 1.5)
    r = build_map(tiny_scene_dir, out, cfg, force=True, rrd=False)
    assert not any(s.skipped for s in r.stages)
    assert not (out / "build.rrd").exists() and r.bundle.rrd_path is None


def test_interrupted_build_is_refused_then_finished(tiny_scene_dir, tiny_bundle, tmp_path, monkeypatch) -> None:
    import mapping.line_of_sight as vc

    out = tmp_path / "b"
    shutil.copytree(tiny_bundle.bundle.path, out)

    def killed(*args, **kwargs):
        raise KeyboardInterrupt  # as if the process died mid-stage

    monkeypatch.setattr(vc, "compute_visibility", killed)
    with pytest.raises(KeyboardInterrupt):
        build_map(tiny_scene_dir, out, load_build_config(overrides=["visibility.range_m=[0.3, 2.5]"]), rrd=False)
    with pytest.raises(BundleError, match="incomplete"):
        load_bundle(out)
    assert not any(p.name.startswith(".tmp-") for p in out.iterdir())
    monkeypatch.undo()
    r = build_map(tiny_scene_dir, out, load_build_config(overrides=["visibility.range_m=[0.3, 2.5]"]), rrd=False)
    ran = {s.name for s in r.stages if not s.skipped}
    assert "visibility" in ran and "reconstruct" not in ran
    assert load_bundle(out).visibility_range_m == (0.3, 2.5)


def test_tampered_output_is_refused(tiny_bundle, tmp_path) -> None:
    out = tmp_path / "b"
    shutil.copytree(tiny_bundle.bundle.path, out)
    (out / "grid.npz").write_bytes(b"not a grid")
    with pytest.raises(BundleError, match="grid.npz"):
        load_bundle(out)


def test_rrd_holds_the_entities(tiny_bundle) -> None:
    from rerun.chunk import RrdReader

    store = RrdReader(str(tiny_bundle.bundle.rrd_path)).store()
    paths = {str(p) for p in store.schema().entity_paths()}
    for want in (
        "/world/camera",
        "/world/camera/image/rgb",
        "/world/camera/image/depth",
        "/world/trajectory",
        "/world/reconstruction",
        "/world/pose_graph/edges",
        "/world/pose_graph/nodes",
        "/world/map",
        "/world/map/grid",
        "/world/map/visibility_count",
    ):
        assert want in paths or want.lstrip("/") in paths, (want, sorted(paths))


# -- the command and bad input ------------------------------------------------------------------


def _run(args: list[str]):
    return CliRunner().invoke(command, args, catch_exceptions=False)


def test_cli_builds_and_reports(tiny_scene_dir, tmp_path) -> None:
    res = _run([str(tiny_scene_dir), "-o", str(tmp_path / "b"), "--no-rrd", "--no-progress", "--set", "reconstruct.voxel_size_m=0.04"])
    assert res.exit_code == 0, res.output
    assert "written to" in res.output and "visibility F1" in res.output
    assert load_bundle(tmp_path / "b").manifest["stages"]["reconstruct"]["config"]["voxel_size_m"] == 0.04


def test_cli_not_avd_folder(tmp_path) -> None:
    (tmp_path / "x").mkdir()
    res = _run([str(tmp_path / "x"), "-o", str(tmp_path / "b")])
    assert res.exit_code != 0 and "not an AVD scene folder" in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "b").exists()


def test_cli_unknown_config_key_names_the_nearest(tiny_scene_dir, tmp_path) -> None:
    res = _run([str(tiny_scene_dir), "-o", str(tmp_path / "b"), "--set", "slice.cel_size_m=0.2"])
    assert res.exit_code != 0 and "slice.cell_size_m" in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_cli_other_schema_version(tiny_bundle, tiny_scene_dir, tmp_path) -> None:
    out = tmp_path / "b"
    shutil.copytree(tiny_bundle.bundle.path, out)
    m = json.loads((out / "manifest.json").read_text())
    m["schema_version"] = SCHEMA_VERSION + 1
    (out / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="schema version"):
        load_bundle(out)
    res = _run([str(tiny_scene_dir), "-o", str(out), "--no-rrd"])
    assert res.exit_code != 0 and "schema version" in res.output and len(res.output.strip().splitlines()) == 1
    res = _run([str(tiny_scene_dir), "-o", str(out), "--no-rrd", "--force", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert load_bundle(out).manifest["schema_version"] == SCHEMA_VERSION


def test_cli_rgbd_without_depth_and_missing_frames(tiny_scene_dir, tmp_path) -> None:
    scene = tmp_path / "scene"
    shutil.copytree(tiny_scene_dir, scene)
    depth = sorted((scene / "high_res_depth").glob("*.png"))
    for p in depth[:3]:
        p.unlink()  # listed images whose depth is missing
    depth[3].write_bytes(b"corrupt")
    res = _run([str(scene), "-o", str(tmp_path / "b"), "--no-rrd", "--no-progress"])
    assert res.exit_code == 0, res.output
    rec = load_bundle(tmp_path / "b").manifest["stages"]["reconstruct"]["info"]
    assert rec["skip_reasons"].get("depth missing or unreadable") == 4
    assert "frames not integrated" in res.output
    shutil.rmtree(scene / "high_res_depth")
    res = _run([str(scene), "-o", str(tmp_path / "c"), "--source", "rgbd"])
    assert res.exit_code != 0 and "no depth images" in res.output
    res = _run([str(scene), "-o", str(tmp_path / "c"), "--no-rrd"])  # auto → posegraph
    assert res.exit_code == 0, res.output
    assert load_bundle(tmp_path / "c").source == "posegraph"


def test_cli_refuses_a_directory_that_is_not_a_bundle(tiny_scene_dir, tmp_path) -> None:
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "notes.txt").write_text("mine")
    res = _run([str(tiny_scene_dir), "-o", str(tmp_path / "b")])
    assert res.exit_code != 0 and "not a map bundle" in res.output
    assert (tmp_path / "b" / "notes.txt").read_text() == "mine"


@pytest.mark.real_avd
def test_posegraph_bundle_of_a_real_scene(tmp_path) -> None:
    scene = AVD_ROOT / "Home_005_2"
    if not scene.is_dir():
        pytest.skip(f"real AVD metadata not found at {AVD_ROOT} (set POMP_AVD_ROOT)")
    r = build_map(scene, tmp_path / "b", BuildConfig())
    b = r.bundle
    assert b.source == "posegraph" and b.reconstruction_path is None
    assert "pose graph alone" in b.manifest["source_note"]
    assert b.pose_graph.n_poses == 756 and b.visibility.n_poses == 756
    # Every viewpoint stands in an EMPTY cell; candidates exist and are seen.
    rc = b.grid.spec.world_to_cell(b.pose_graph.position_xy_m)
    assert np.all(b.grid.labels[rc[:, 0], rc[:, 1]] == Label.EMPTY)
    assert b.visibility.n_candidates > 0 and b.visibility.indices.size > 0
    assert any("empty R/t" in w for w in r.warnings)
