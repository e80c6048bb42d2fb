from __future__ import annotations

import json

import pytest

from docking.path import MoveGraph
from mapping.avd import load_scene
from common.errors import DataError
from mapping.posegraph import POMP_ACTIONS
from pipelines.avdb.files import scene_benchmark_files
from pipelines.avdb.success_set import (
    SuccessRuleConfig,
    closest_success_pose,
    shortest_path_length,
    shortest_paths,
    success_images,
    success_set,
)
from tests.pipelines.scenes import COKE, SOFTSOAP, write_box_scene

# Minimal-scene images are 1920x1080 (AVD's default intrinsics, no JPEGs).
W, H = 1920, 1080


def _boxes(i, name):
    """Image i: a coke box of side 20 + 10 i; centred for even i, at the left edge for odd i."""
    s = 20 + 10 * i
    if i % 2 == 0:
        x0, y0 = W // 2 - s // 2, H // 2 - s // 2
    else:
        x0, y0 = 0, H // 2 - s // 2
    out = [[x0, y0, x0 + s - 1, y0 + s - 1, COKE, 1]]
    if i == 3:
        out.append([0, 0, 9, 9, SOFTSOAP[1], 3])
    return out


@pytest.fixture()
def scene_dir(tmp_path):
    return write_box_scene(tmp_path / "Home_902_1", n_positions=2, boxes_per_image=_boxes)


def test_default_rule_is_the_five_largest_centred_boxes(scene_dir):
    scene = load_scene(scene_dir)
    names = [im.name for im in scene.images]
    ds = success_set(scene, frozenset({COKE}))
    assert ds.images == tuple(names[i] for i in (22, 20, 18, 16, 14))  # the odd images' boxes are at the left edge
    assert ds.source == "rule:largest-centred,n=5,min_area=0,max_offset=0.5"


@pytest.mark.parametrize("rule", [SuccessRuleConfig(derived="largest"), SuccessRuleConfig(max_centre_offset=1.0)])
def test_the_old_rule_is_selectable_by_name(scene_dir, rule):
    """``success_rule.derived=largest`` (the default before issue 21): the five largest boxes
    anywhere in the frame; ``max_centre_offset=1`` is the same set."""
    scene = load_scene(scene_dir)
    names = [im.name for im in scene.images]
    assert success_images(scene, frozenset({COKE}), rule) == [names[i] for i in (23, 22, 21, 20, 19)]
    assert success_set(scene, frozenset({COKE}), SuccessRuleConfig(derived="largest")).source == "rule:largest,n=5,min_area=0"


def test_the_rule_name_is_a_setting_with_a_clear_error():
    from common.errors import ConfigError
    from pipelines.episode.settings import episode_settings

    assert episode_settings(["success_rule.derived=largest"]).success_rule.derived == "largest"
    with pytest.raises((ConfigError, ValueError), match="largest"):
        episode_settings(["success_rule.derived=biggest"])


def test_rule_filters_on_centre_offset_and_area(scene_dir):
    scene = load_scene(scene_dir)
    names = [im.name for im in scene.images]
    centred = SuccessRuleConfig(n_images=3, max_centre_offset=0.2)
    assert success_images(scene, frozenset({COKE}), centred) == [names[22], names[20], names[18]]
    big = SuccessRuleConfig(min_box_area_fraction=(230 * 230) / (W * H), max_centre_offset=0.2)
    assert success_images(scene, frozenset({COKE}), big) == [names[22]]  # side 240 passes, 220 fails
    # Nothing passes: still one destination, the largest box anywhere.
    none = SuccessRuleConfig(min_box_area_fraction=0.9)
    assert success_images(scene, frozenset({COKE}), none) == [names[23]]
    assert success_images(scene, frozenset(SOFTSOAP)) == [names[3]]


def test_benchmark_file_wins_and_groups_take_the_union(scene_dir):
    scene = load_scene(scene_dir)
    names = [im.name for im in scene.images]
    (scene_dir / "AVDB").mkdir()
    (scene_dir / "AVDB" / "destination_images.json").write_text(json.dumps({str(COKE): [names[1], names[0]], "23": [names[5]], "24": [names[0], names[7]]}))
    scene = load_scene(scene_dir)
    ds = success_set(scene, frozenset({COKE}))
    assert ds.images == (names[1], names[0]) and ds.source == "AVDB/destination_images.json"
    assert success_images(scene, frozenset(SOFTSOAP)) == [names[5], names[0], names[7]]
    assert success_set(scene, frozenset({COKE}), SuccessRuleConfig(use_benchmark_files=False)).source.startswith("rule")


@pytest.mark.parametrize("file, content, what", [
    ("destination_images.json", "[]", "not a JSON object"),
    ("destination_images.json", '{"5": "x"}', "entry '5' is not a list"),
    ("destination_images.json", '{"5": ["nope.jpg"]}', "lists 'nope.jpg', which is not an image"),
    ("destination_images.json", "{", "not valid JSON"),
    ("destination_images.json", '{"coca_cola_glass_bottle": []}', "key 'coca_cola_glass_bottle' is not an instance id"),
    ("destination_images.json", '{"9999": []}', "instance 9999 is not in the scene"),
    ("AOS_initial_positions.json", '{"5": ["nope.jpg"]}', "AOS_initial_positions.json: entry '5' lists 'nope.jpg'"),
    ("shortest_path_lengths.json", '{"5": {"nope.jpg": [1, 2]}}', "shortest_path_lengths.json: entry '5' lists 'nope.jpg'"),
    ("shortest_path_lengths.json", '{"5": {"START": [1]}}', "expected \\[moves to any destination"),
    ("shortest_path_lengths.json", '{"5": {"START": [-1, 2]}}', "expected \\[moves to any destination"),
])
def test_bad_benchmark_file(scene_dir, file, content, what):
    """Every AVDB file is checked whole; the one-line error names the file and the entry."""
    (scene_dir / "AVDB").mkdir()
    start = load_scene(scene_dir).images[0].name
    (scene_dir / "AVDB" / file).write_text(content.replace("START", start))
    with pytest.raises(DataError, match=what) as err:
        success_images(load_scene(scene_dir), frozenset({COKE}))
    assert file in str(err.value) and "\n" not in str(err.value)


def test_shortest_path_length_in_moves(scene_dir):
    scene = load_scene(scene_dir)
    g = scene.pose_graph()
    names = [im.name for im in scene.images]
    # Fixture: 2 positions x 12 views; forward only from view 0 of position 0 to view 0 of position 1.
    assert shortest_path_length(g, names[0], [names[12]]) == 1
    assert shortest_path_length(g, names[3], [names[12]]) == 4  # 3 rotations back to view 0, then forward
    assert shortest_path_length(g, 5, [5, 12]) == 0
    assert shortest_path_length(g, 0, []) == -1


def test_agrees_with_the_synthetic_benchmark_files(tiny_scene):
    """Our BFS (both variants) reproduces AVDB/shortest_path_lengths.json of a synthetic scene, and
    the file's numbers are what an episode uses."""
    scene = load_scene(tiny_scene)
    g = scene.pose_graph()
    mg = MoveGraph(g, POMP_ACTIONS)
    lengths = scene_benchmark_files(scene).shortest_path_lengths
    checked = 0
    for iid, per_start in lengths.items():
        dests = success_images(scene, frozenset({iid}))
        for start, (nearest, closest) in per_start.items():
            assert shortest_path_length(g, start, dests, move_graph=mg) == nearest, (iid, start)
            assert shortest_path_length(g, start, [closest_success_pose(g, start, dests)], move_graph=mg) == closest, (iid, start)
            sp = shortest_paths(scene, g, frozenset({iid}), start, dests, mg)
            assert (sp.nearest, sp.closest, sp.source) == (nearest, closest, "AVDB/shortest_path_lengths.json")
            checked += 1
    assert checked > 0


@pytest.mark.real_avd
def test_real_eat_targets_have_reachable_derived_destinations():
    """Real AVD metadata (no AVDB files): every EAT episode's target resolves, gets the default 5
    destinations and a finite shortest path from its start."""
    import csv

    from mapping.datasets import default_avd_root

    root = default_avd_root()
    episodes = root / "eat_test_setups" / "exploration_familiar_objects_familiar_scenes.csv"
    if not episodes.is_file():
        pytest.skip(f"real AVD metadata not found at {root} (set POMP_AVD_ROOT)")
    from pipelines.episode.targets import resolve_target

    rows = [r for r in csv.reader(episodes.open()) if r and r[0] == "Home_005_2"]
    scene = load_scene(root / "Home_005_2")
    g = scene.pose_graph()
    mg = MoveGraph(g)
    for target in sorted({r[1] for r in rows}):
        ds = success_set(scene, resolve_target(target, scene))
        assert len(ds.images) == 5 and ds.source.startswith("rule:")
        lengths = [shortest_path_length(g, r[2], ds.images, move_graph=mg) for r in rows if r[1] == target]
        assert len(lengths) == 100 and min(lengths) >= 0
