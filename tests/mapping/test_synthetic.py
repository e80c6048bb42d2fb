"""Synthetic AVD scenes: files in AVD's format, read back by the real reader, with a known answer."""

from __future__ import annotations

import json
import re
from collections import deque
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from click.testing import CliRunner

from mapping.avd import load_scene
from mapping.grid import Label, LabelledGrid
from mapping.posegraph import ACTION_NAMES, POMP_ACTIONS
from mapping.synthetic import PRESET_NAMES, SceneOptions, make_scene, plan_scene, true_grid
from mapping.synthetic.avd_writer import R_AVD_FROM_INTERNAL, avd_pose
from mapping.synthetic.lattice import ClearanceMap
from mapping.synthetic.render import SceneRenderer, avd_difficulty
from tests.conftest import TINY_SCENE_ARGS

NAME_RE = re.compile(r"^0(\d{3})1(\d{6})0101\.jpg$")


def _plan():
    a = TINY_SCENE_ARGS
    return plan_scene(a["preset"], a["seed"], a["width"], a["height"])


# ---------------------------------------------------------------------------------------------
# Layout of the files


def test_files_follow_avd_layout(tiny_scene: Path) -> None:
    ann = json.loads((tiny_scene / "annotations.json").read_text())
    assert len(ann) == 12 * json.loads((tiny_scene / "ground_truth" / "scene.json").read_text())["n_positions"]
    for name, entry in ann.items():
        m = NAME_RE.match(name)
        assert m and m.group(1) == "900"
        assert (tiny_scene / "jpg_rgb" / name).is_file()
        assert (tiny_scene / "high_res_depth" / (name[:13] + "03.png")).is_file()
        assert set(entry) == {"bounding_boxes", *ACTION_NAMES}
        for b in entry["bounding_boxes"]:
            assert len(b) == 6 and 0 <= b[0] <= b[2] < 320 and 0 <= b[1] <= b[3] < 180 and 1 <= b[5] <= 5
    cam = [ln for ln in (tiny_scene / "cameras.txt").read_text().splitlines() if not ln.startswith("#")]
    assert cam[0].split()[:4] == ["1", "PINHOLE", "320", "180"]
    for sub in ("AVDB/destination_images.json", "AVDB/AOS_initial_positions.json", "AVDB/shortest_path_lengths.json",
                "ground_truth/mesh.ply", "ground_truth/objects.json", "ground_truth/scene.json", "ground_truth/grid.npz",
                "instance_id_map.txt", "present_instance_names.txt"):
        assert (tiny_scene / sub).is_file(), sub
    assert not list(tiny_scene.parent.glob(".*partial*"))


def test_image_structs_mimic_real_types(tiny_scene: Path) -> None:
    mat = scipy.io.loadmat(str(tiny_scene / "image_structs.mat"))
    assert mat["scale"].dtype == np.uint16 and mat["scale"].shape == (1, 1)
    st = mat["image_structs"]
    assert st.shape[0] == 1 and {"image_name", "t", "R", "world_pos", "direction", "quat", "scaled_world_pos", "image_id",
                                 "camera_id", "cluster_id", "rotate_cw", "rotate_ccw", "translate_forward",
                                 "translate_backward", "translate_left", "translate_right"} == set(st.dtype.names)
    entries = st[0]
    empty = [e for e in entries if e["R"].size == 0]
    assert 1 <= len(empty) <= 0.06 * len(entries)
    assert all(e["t"].shape == (0, 0) and e["quat"].size == 0 and e["world_pos"].shape == (3, 1) for e in empty)
    blocked = [e["translate_forward"] for e in entries if e["translate_forward"].dtype.kind != "U"]
    assert blocked and all(b.dtype == np.int16 and b.shape == (1, 1) and b[0, 0] == -1 for b in blocked)
    scale = float(mat["scale"][0, 0])
    for e in entries:
        if e["R"].size:
            R, t = e["R"], e["t"].ravel()
            np.testing.assert_allclose(-R.T @ t, e["world_pos"].ravel(), atol=1e-9)
            np.testing.assert_allclose(R.T @ [0, 0, 1], e["direction"].ravel(), atol=1e-12)
            w, x, y, z = e["quat"].ravel()
            Rq = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                           [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                           [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
            np.testing.assert_allclose(Rq, R, atol=1e-9)
        np.testing.assert_allclose(e["scaled_world_pos"], e["world_pos"] * scale)
        # AVD's y is down: the camera centres lie at y = -camera height / (scale / 1000).
        assert e["world_pos"][1, 0] == pytest.approx(-1.0 / (scale / 1000.0))


def test_avd_frame_conversion_is_the_documented_one() -> None:
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, 1.0], [-1.0, 0, 0], [0, -1.0, 0]])  # level camera looking along +x
    T[:3, 3] = [1.2, 3.4, 1.0]
    p = avd_pose(T, 300.0)
    np.testing.assert_allclose(p["world_pos"].ravel(), np.array([1.2, -1.0, 3.4]) / 0.3)
    np.testing.assert_allclose(p["direction"].ravel(), R_AVD_FROM_INTERNAL @ [1.0, 0, 0])
    np.testing.assert_allclose(p["R"] @ (p["world_pos"].ravel()) + p["t"].ravel(), 0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Round trip through the real reader


def test_round_trip_poses_boxes_graph(tiny_scene: Path) -> None:
    scene = load_scene(tiny_scene)
    plan = _plan()
    index = {n: i for i, n in enumerate(plan.names)}
    assert len(scene.images) == len(plan.names)
    assert scene.floor_z_m == pytest.approx(0.0, abs=1e-9)
    for im in scene.images:
        np.testing.assert_allclose(im.T_world_cam, plan.poses[index[im.name]], atol=1e-6)
    assert sum(not im.pose_from_colmap for im in scene.images) == int(plan.no_colmap.sum()) > 0
    k = scene.intrinsics
    assert (k.width, k.height) == (320, 180)
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy], [plan.intrinsics.fx, plan.intrinsics.fy, plan.intrinsics.cx, plan.intrinsics.cy], atol=1e-5)

    # Same graph: every move pointer the reader sees is the lattice's.
    graph = scene.pose_graph()
    for i, name in enumerate(graph.image_names):
        expected = plan.views.next_image[index[name]]
        got = graph.next_pose[i]
        for a in range(len(ACTION_NAMES)):
            assert (got[a] < 0 and expected[a] < 0) or graph.image_names[got[a]] == plan.names[expected[a]]
    assert len(set(graph.position_id.tolist())) == len(plan.views.positions_xy_m)

    # Same boxes: re-render a few frames and compare with what the reader returns.
    renderer = SceneRenderer(plan.layout, plan.intrinsics, texture_seed=TINY_SCENE_ARGS["seed"])
    inst = np.array([s.instance_id if s.kind == "target" else -1 for s in plan.layout.solids])
    from mapping.synthetic.render import instance_boxes

    names_with_boxes = [im.name for im in scene.images if im.boxes][:6] + [scene.images[0].name]
    batch = renderer.render(plan.poses[[index[n] for n in names_with_boxes]])
    for b, n in enumerate(names_with_boxes):
        expected = [tuple(x) for x in instance_boxes(batch.solid_index[b], inst, SceneOptions().min_box_pixels)]
        got = [(x.xmin, x.ymin, x.xmax, x.ymax, x.instance_id, x.difficulty) for x in scene.image(n).boxes]
        assert got == expected
        # Depth: the reader's metres equal the exact render up to the mild noise, mm rounding, drops.
        depth = scene.load_depth_m(n)
        exact = batch.depth_m[b]
        both = (depth > 0) & (exact > 0)
        assert both.mean() > 0.97
        tol = 5 * SceneOptions().depth_noise_m_per_m2 * exact[both] ** 2 + 0.0006
        assert np.all(np.abs(depth[both] - exact[both]) <= tol)
    assert set(scene.present_instances) == {t.name for t in plan.layout.targets}
    assert all(scene.instance_names[t.instance_id] == t.name for t in plan.layout.targets)


def test_poses_json_matches_reader(tiny_scene: Path) -> None:
    poses = json.loads((tiny_scene / "ground_truth" / "poses.json").read_text())
    scene = load_scene(tiny_scene)
    for im in scene.images:
        np.testing.assert_allclose(np.array(poses[im.name]["T_world_cam"]), im.T_world_cam, atol=1e-6)


def test_same_seed_gives_identical_files(tiny_scene: Path, tmp_path: Path) -> None:
    again = make_scene(tmp_path / "again", **TINY_SCENE_ARGS)
    for f in ("annotations.json", "image_structs.mat", "cameras.txt", "AVDB/destination_images.json",
              "AVDB/AOS_initial_positions.json", "AVDB/shortest_path_lengths.json", "ground_truth/scene.json"):
        assert (tiny_scene / f).read_bytes() == (again.out_dir / f).read_bytes(), f
    for sub in ("high_res_depth", "jpg_rgb"):
        a = sorted(p.name for p in (tiny_scene / sub).iterdir())
        assert a == sorted(p.name for p in (again.out_dir / sub).iterdir())
        for name in a:
            assert (tiny_scene / sub / name).read_bytes() == (again.out_dir / sub / name).read_bytes(), name
    assert np.array_equal(LabelledGrid.load_npz(str(tiny_scene / "ground_truth/grid.npz")).labels,
                          LabelledGrid.load_npz(str(again.out_dir / "ground_truth/grid.npz")).labels)


def test_other_seed_gives_another_scene(tmp_path: Path) -> None:
    a = plan_scene("tiny", 0)
    b = plan_scene("tiny", 1)
    assert [t.min_xyz_m for t in a.layout.targets] != [t.min_xyz_m for t in b.layout.targets]


# ---------------------------------------------------------------------------------------------
# Geometry rules the map slice relies on


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_layout_heights_and_target_placement(preset: str) -> None:
    plan = plan_scene(preset, 3)
    lo, hi = plan.layout.params["map_band_m"]
    solids = {s.name: s for s in plan.layout.solids}
    for s in plan.layout.solids:
        if s.kind == "furniture":
            top = s.max_xyz_m[2]
            assert top < lo or top > hi, f"{s.name} top {top} inside the band"
        if s.kind == "wall":
            assert s.max_xyz_m[2] > hi
    for t in plan.layout.targets:
        size = t.size_m
        assert 0.06 - 1e-9 <= min(size[:2]) and max(size) <= 0.3 + 1e-9 and size[2] >= 0.08 - 1e-9
        assert t.max_xyz_m[2] < lo
        if t.surface == "floor":
            assert t.min_xyz_m[2] == 0.0
        else:
            s = solids[t.surface]
            assert s.category in plan.layout.params["surface_categories"] and s.max_xyz_m[2] < lo
            assert t.min_xyz_m[2] == pytest.approx(s.max_xyz_m[2])
            assert np.all(np.asarray(t.min_xyz_m[:2]) >= np.asarray(s.min_xyz_m[:2])) and np.all(np.asarray(t.max_xyz_m[:2]) <= np.asarray(s.max_xyz_m[:2]))
        for o in plan.layout.solids:  # never inside a tall item's footprint
            if o.kind in ("wall", "furniture") and o.max_xyz_m[2] > hi:
                overlap = np.all(np.asarray(t.min_xyz_m[:2]) < o.max_xyz_m[:2]) and np.all(np.asarray(o.min_xyz_m[:2]) < t.max_xyz_m[:2])
                assert not overlap, f"{t.name} inside {o.name}"
    # Viewpoints keep their clearance.
    cmap = ClearanceMap(plan.layout)
    assert np.all(cmap.at(plan.views.positions_xy_m) >= plan.layout.params["clearance_m"] - 1e-9)


def test_true_grid_labels(tiny_scene: Path) -> None:
    grid = LabelledGrid.load_npz(str(tiny_scene / "ground_truth" / "grid.npz"))
    sj = json.loads((tiny_scene / "ground_truth" / "scene.json").read_text())
    again = true_grid(tiny_scene)
    assert np.array_equal(grid.labels, again.labels) and grid.spec == again.spec
    # Targets' cells are candidates; viewpoints' cells are empty.
    for obj in json.loads((tiny_scene / "ground_truth" / "objects.json").read_text()):
        rc = grid.spec.world_to_cell(np.array(obj["centre_m"][:2]))
        assert grid.labels[rc[0], rc[1]] == Label.CANDIDATE, obj["name"]
    rc = grid.spec.world_to_cell(np.array(sj["viewpoints_xy_m"]))
    assert np.all(grid.labels[rc[:, 0], rc[:, 1]] == Label.EMPTY)
    # Tall furniture and walls occlude, low furniture is candidate, outside is unknown.
    for f in sj["furniture"]:
        c = grid.spec.world_to_cell(np.mean([f["min_xyz_m"][:2], f["max_xyz_m"][:2]], axis=0))
        assert grid.labels[c[0], c[1]] == (Label.OCCLUSION if f["cut_by_band"] else Label.CANDIDATE), f["name"]
    assert grid.labels[0, 0] == Label.UNKNOWN
    wall = next(s for s in sj["solids"] if s["kind"] == "wall")
    c = grid.spec.world_to_cell(np.mean([wall["min_xyz_m"][:2], wall["max_xyz_m"][:2]], axis=0))
    assert grid.labels[c[0], c[1]] == Label.OCCLUSION
    # Another band: a cut through the tables and counters occludes more; above the walls nothing.
    low = true_grid(sj, band_m=(0.5, 0.8))
    assert (low.labels == Label.OCCLUSION).sum() > (grid.labels == Label.OCCLUSION).sum()
    assert (true_grid(sj, band_m=(2.6, 2.7)).labels == Label.OCCLUSION).sum() == 0
    assert (true_grid(sj, footprint_radius_m=0.3).labels == Label.EMPTY).sum() > (grid.labels == Label.EMPTY).sum()


# ---------------------------------------------------------------------------------------------
# Moves


def test_moves_follow_the_lattice_rules() -> None:
    plan = plan_scene("easy", 0)
    v = plan.views
    yaw = v.yaw_rad
    col = {a: i for i, a in enumerate(ACTION_NAMES)}
    for i in range(v.n_images):
        for action, dyaw in (("rotate_cw", -np.pi / 6), ("rotate_ccw", np.pi / 6)):
            j = v.next_image[i, col[action]]
            assert v.position_of[j] == v.position_of[i]
            assert np.isclose(np.cos(yaw[j] - yaw[i] - dyaw), 1.0)
        for action, off in (("forward", 0.0), ("backward", np.pi), ("left", np.pi / 2), ("right", -np.pi / 2)):
            j = v.next_image[i, col[action]]
            if j < 0:
                continue
            assert v.heading_index[j] == v.heading_index[i]
            d = v.positions_xy_m[v.position_of[j]] - v.positions_xy_m[v.position_of[i]]
            assert np.linalg.norm(d) == pytest.approx(0.3) or np.linalg.norm(d) == pytest.approx(0.3 * np.sqrt(2))
            ang = np.arctan2(d[1], d[0]) - (yaw[i] + off)
            assert abs((ang + np.pi) % (2 * np.pi) - np.pi) <= np.radians(15) + 1e-9
    fwd = v.next_image[:, col["forward"]]
    assert 0.3 < np.mean(fwd >= 0) < 0.95  # some moves blocked, most not
    # Rotations run through the 12 views of a position in AVD's order: image k+1 = rotate_ccw(k).
    assert np.all(v.next_image[np.arange(0, v.n_images, 12), col["rotate_ccw"]] == np.arange(1, v.n_images, 12))


# ---------------------------------------------------------------------------------------------
# AVDB files


def _bfs(next_image: np.ndarray, dests: set[int]) -> dict[int, int]:
    """Brute-force reverse BFS over the benchmark moves."""
    cols = [ACTION_NAMES.index(a) for a in POMP_ACTIONS]
    reverse: dict[int, list[int]] = {}
    for i in range(next_image.shape[0]):
        for c in cols:
            j = int(next_image[i, c])
            if j >= 0:
                reverse.setdefault(j, []).append(i)
    dist = {d: 0 for d in dests}
    q = deque(dests)
    while q:
        u = q.popleft()
        for w in reverse.get(u, []):
            if w not in dist:
                dist[w] = dist[u] + 1
                q.append(w)
    return dist


def test_benchmark_files(tiny_scene: Path) -> None:
    """AVD's three files, keyed by str(instance id); lengths checked against a brute-force BFS."""
    d = json.loads((tiny_scene / "AVDB" / "destination_images.json").read_text())
    init = json.loads((tiny_scene / "AVDB" / "AOS_initial_positions.json").read_text())
    sp = json.loads((tiny_scene / "AVDB" / "shortest_path_lengths.json").read_text())
    ann = json.loads((tiny_scene / "annotations.json").read_text())
    objects = {str(o["id"]): o for o in json.loads((tiny_scene / "ground_truth" / "objects.json").read_text())}
    plan = _plan()
    index = {n: i for i, n in enumerate(plan.names)}
    assert set(d) == set(init) == set(sp) == set(objects)
    xy = plan.poses[:, :2, 3]
    for key, obj in objects.items():
        assert d[key], key
        for im in d[key]:
            assert any(b[4] == obj["id"] for b in ann[im]["bounding_boxes"])
        assert 1 <= len(init[key]) <= 10 and set(sp[key]) == set(init[key])
        brute = _bfs(plan.views.next_image, {index[n] for n in d[key]})
        for im in init[key]:
            assert not any(b[4] == obj["id"] for b in ann[im]["bounding_boxes"])
            nearest, closest = sp[key][im]
            assert nearest == brute[index[im]] > 0 and closest >= nearest
            s = index[im]
            closest_dest = min(d[key], key=lambda n: (round(float(np.hypot(*(xy[index[n]] - xy[s]))), 3), n))
            assert closest == _bfs(plan.views.next_image, {index[closest_dest]})[s]


def test_difficulty_rule_matches_avd_thresholds() -> None:
    # shorter side in 1080p pixels: >=100 → 1, >=75 → 2, >=50 → 3, >=30 → 4, else 5
    assert [avd_difficulty(w, w, 1920, 1080) for w in (300, 100, 99, 75, 50, 49, 30, 29, 4)] == [1, 1, 2, 2, 3, 4, 4, 5, 5]
    assert avd_difficulty(20, 20, 320, 180) == 1  # 120 px at 1080p


# ---------------------------------------------------------------------------------------------
# Command, errors, atomic writes


def test_command_writes_scene_and_refuses_non_empty_out(tmp_path: Path) -> None:
    from pipelines.cli.make_scene import command

    out = tmp_path / "scene"
    runner = CliRunner()
    r = runner.invoke(command, [str(out), "--preset", "tiny", "--width", "64", "--height", "36", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert f"scene written to {out}" in r.output and "positions" in r.output
    assert load_scene(out).intrinsics.width == 64
    r = runner.invoke(command, [str(out), "--preset", "tiny", "--width", "64", "--height", "36", "--no-progress"])
    assert r.exit_code == 1 and "not empty" in r.output and len(r.output.strip().splitlines()) == 1
    r = runner.invoke(command, [str(out), "--preset", "tiny", "--seed", "1", "--width", "64", "--height", "36", "--force", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "ground_truth" / "scene.json").read_text())["seed"] == 1
    r = runner.invoke(command, [str(out), "--preset", "huge"])
    assert r.exit_code == 2


def test_bad_arguments_are_config_errors(tmp_path: Path) -> None:
    from common.errors import ConfigError

    with pytest.raises(ConfigError, match="preset"):
        make_scene(tmp_path / "x", "huge")
    with pytest.raises(ConfigError, match="seed"):
        make_scene(tmp_path / "x", "tiny", seed=-1)
    with pytest.raises(ConfigError):
        SceneOptions(missing_depth_fraction=2.0)
    assert not (tmp_path / "x").exists()


def test_interrupted_run_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import mapping.synthetic.avd_writer as writer

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(writer, "write_image_structs", boom)
    with pytest.raises(KeyboardInterrupt):
        make_scene(tmp_path / "scene", "tiny", width=32, height=18)
    assert list(tmp_path.iterdir()) == []


def test_presets_use_avd_instance_ids() -> None:
    from data_manifests import load_manifest
    from mapping.datasets import default_avd_root

    path = default_avd_root() / "instance_id_map.txt"
    if not path.is_file():
        pytest.skip(f"{path} not available")
    real = dict(line.split() for line in path.read_text().splitlines() if line.strip())
    manifest = load_manifest("synthetic_presets")
    for name, iid in manifest["instances"].items():
        assert int(real[name]) == iid, name
    for p in manifest["presets"].values():
        assert set(p["targets"]) <= set(manifest["instances"])


# ---------------------------------------------------------------------------------------------
# Every preset at a small image size (slow: renders ~1000-1900 frames each)


@pytest.mark.slow
@pytest.mark.parametrize("preset, lo, hi", [("easy", 50, 90), ("medium", 90, 130), ("hard", 110, 160)])
def test_preset_round_trip(tmp_path: Path, preset: str, lo: int, hi: int) -> None:
    summary = make_scene(tmp_path / preset, preset, seed=0, width=64, height=36)
    assert lo <= summary.n_positions <= hi
    scene = load_scene(summary.out_dir)
    plan = plan_scene(preset, 0, 64, 36)
    index = {n: i for i, n in enumerate(plan.names)}
    for im in scene.images:
        np.testing.assert_allclose(im.T_world_cam, plan.poses[index[im.name]], atol=1e-6)
    graph = scene.pose_graph()
    assert graph.n_poses == 12 * summary.n_positions
    d = json.loads((summary.out_dir / "AVDB" / "destination_images.json").read_text())
    assert {scene.instance_names[int(k)] for k in d} == set(scene.present_instances) and all(d.values())
