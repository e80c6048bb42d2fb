"""build.rrd read back: the shared entity tree and class table, colour and depth in separate
views, a 3-D view with an eye above the scene and the ceiling cut away, the blueprint saved."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from mapping.avd import load_scene
from mapping.build_config import RrdConfig
from mapping.bundle import load_bundle
from mapping.grid import Label
from pipelines.mapbuild.stages.rrd import write_build_rrd
from pipelines.viz.rerun_world import CUTAWAY_ABOVE_FLOOR_M
from tests.viz.rrd import archetypes, blueprint_views, component_values, logged_at, view_entities


@pytest.fixture(scope="module")
def build_rrd(tiny_scene, tiny_bundle, tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle_copy")
    for f in tiny_bundle.iterdir():
        if f.suffix in (".npz", ".ply"):
            shutil.copy(f, out / f.name)
    scene = load_scene(tiny_scene)
    write_build_rrd(out, scene, True, RrdConfig(max_frames=6, max_mesh_triangles=20_000))
    return out / "build.rrd", scene


def test_entities(build_rrd):
    path, _ = build_rrd
    a = archetypes(path)
    want = {
        "/world": {"ViewCoordinates"},
        "/world/camera": {"Pinhole", "Transform3D"},
        "/world/camera/image/rgb": {"EncodedImage"},
        "/world/camera/image/depth": {"DepthImage"},
        "/world/trajectory": {"LineStrips3D"},
        "/world/reconstruction": {"Mesh3D"},
        "/world/pose_graph/edges": {"LineStrips3D"},
        "/world/pose_graph/nodes": {"Points3D"},
        "/world/map": {"Pinhole", "Transform3D", "AnnotationContext"},
        "/world/map/grid": {"SegmentationImage"},
        "/world/map/visibility_count": {"Image"},
        "/world/map/legend/grid": {"Points2D"},
        "/world/map/legend/visibility": {"Points2D"},
    }
    missing = {e: sorted(w - a.get(e, set())) for e, w in want.items() if not w <= a.get(e, set())}
    assert not missing, missing
    assert logged_at(path, "/world/camera", "frame", "Transform3D:translation") == list(range(6))
    (row,) = component_values(path, "/world/map", "AnnotationContext:context")
    assert {c["class_id"]: c["class_description"]["info"]["label"] for c in row[0]} == {int(lab): lab.name.lower() for lab in Label}


def test_mesh_is_cut_away_above_head_height(build_rrd, tiny_bundle):
    path, scene = build_rrd
    (v,) = component_values(path, "/world/reconstruction", "Mesh3D:vertex_positions")
    (t,) = component_values(path, "/world/reconstruction", "Mesh3D:triangle_indices")
    v, t = np.asarray(v, dtype=np.float64), np.asarray(t, dtype=np.int64)
    assert len(t) > 0
    assert v[t.ravel(), 2].max() <= scene.floor_z_m + CUTAWAY_ABOVE_FLOOR_M + 0.05  # vertex clustering moves vertices a little
    assert load_bundle(tiny_bundle).reconstruction_path is not None


def test_blueprint(build_rrd):
    path, _ = build_rrd
    views = blueprint_views(path)
    entities = set(archetypes(path))
    (three_d,) = [v for v in views if v.kind == "3D"]
    assert three_d.origin == "world" and "EyeControls3D" in three_d.properties
    assert "- world/camera/image/depth" in three_d.contents and "- world/map/**" in three_d.contents
    frames = {tuple(view_entities(v)) for v in views if v.origin == "world/camera"}
    assert frames == {("/world/camera/image/rgb",), ("/world/camera/image/depth",)}  # beside each other, not one over the other
    maps = [v for v in views if v.origin == "world/map"]
    assert {"/world/map/grid", "/world/map/legend/grid", "/world/pose_graph"} <= set(view_entities(maps[0]) + view_entities(maps[1]))
    for v in views:
        missing = [e for e in view_entities(v) if e not in entities and not any(x.startswith(e + "/") for x in entities)]
        assert not missing, (v.name, missing)
