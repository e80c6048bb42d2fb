"""Probes of issue 25 (cases 3, 5, 6, 7, 17, 21 and the smaller ones of 22): the AVD benchmark
files, ``pomp-data score-aos``, the EAT list and settings that make no sense. Each ends in a
one-line error naming the file and entry (or the key), or in a fallback the report names."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from common.errors import ConfigError, DataError, PompError
from pipelines.cli.data import command as data_command
from pipelines.cli.eval import command as eval_command
from pipelines.cli.run import command as run_command
from tests.reliability.hostile import exact_one_line_error as _one_line_error


def _eval(bundle: Path, out: Path, *extra: str):
    args = [str(bundle), "--protocol", "avdb", "--episodes", "2", "--workers", "1", "--methods", "random", "--no-progress",
            "--no-rrd", "-o", str(out), *extra]  # fmt: skip
    return CliRunner().invoke(eval_command, args)


@pytest.fixture()
def scene(tiny_scene, tmp_path) -> Path:
    out = tmp_path / "Tiny_1"  # not "scene": an EAT list's header names its first column so
    shutil.copytree(tiny_scene, out)
    return out


def _avdb(scene: Path, name: str) -> Path:
    return scene / "AVDB" / name


def _edit_json(path: Path, edit) -> None:
    data = json.loads(path.read_text())
    path.write_text(json.dumps(edit(data) or data))


# -- case 3: empty entries are a named fallback, never a silent one --------------------------------------


@pytest.mark.parametrize("change", ["entries []", "file {}", "starts missing"])
def test_case03_a_fallback_is_named_in_the_sources_line(scene, bundle, tmp_path, change) -> None:
    if change == "entries []":
        _edit_json(_avdb(scene, "destination_images.json"), lambda d: {k: [] for k in d})
    elif change == "file {}":
        _avdb(scene, "destination_images.json").write_text("{}")
    else:
        _edit_json(_avdb(scene, "shortest_path_lengths.json"), lambda d: {k: {} for k in d})
    res = _eval(bundle, tmp_path / "r")
    assert res.exit_code == 0, res.output
    sources = (tmp_path / "r" / "table.md").read_text().split("Sources:")[1]
    results = json.loads((tmp_path / "r" / "results.json").read_text())
    src = results["scenes"]["Tiny_1"]["sources"]
    if change == "starts missing":
        assert "from breadth-first search for 2 of 2 starts it does not list" in src["shortest_path_lengths"]
        assert "breadth-first search for 2 of 2 starts" in sources
    else:
        assert src["success_set"].startswith("AVDB/destination_images.json, but from the derived rule for ")
        assert "it lists no images of" in sources


def test_case03_unchanged_files_name_no_fallback(bundle, tmp_path) -> None:
    assert _eval(bundle, tmp_path / "r").exit_code == 0
    src = json.loads((tmp_path / "r" / "results.json").read_text())["scenes"]["Tiny_1"]["sources"]
    assert src["success_set"] == "AVDB/destination_images.json" and src["shortest_path_lengths"] == "AVDB/shortest_path_lengths.json"


# -- case 6: shortest path lengths that cannot be ----------------------------------------------------------


def _listed(scene: Path) -> tuple[str, str, list[int]]:
    """An (instance key, start, lengths) of the lengths file whose start is no destination."""
    lengths = json.loads(_avdb(scene, "shortest_path_lengths.json").read_text())
    dests = json.loads(_avdb(scene, "destination_images.json").read_text())
    for k in sorted(lengths):
        for s, v in sorted(lengths[k].items()):
            if s not in dests.get(k, []) and v[0] >= 1:
                return k, s, v
    raise AssertionError("no start outside a success set")


@pytest.mark.parametrize("value,match", [
    ([0, 0], "the start is not among the instance's destination images"),
    ([10**18, 10**18], "more moves than the scene has images"),
    ("swap", "the nearest destination cannot be farther than the closest one"),
])  # fmt: skip
def test_case06_impossible_lengths_are_refused_naming_file_and_entry(scene, bundle, tmp_path, value, match) -> None:
    k, s, v = _listed(scene)
    if value == "swap":
        value = [v[0] + 2, v[0] + 1]

    def edit(d):
        d[k][s] = value

    _edit_json(_avdb(scene, "shortest_path_lengths.json"), edit)
    line = _one_line_error(_eval(bundle, tmp_path / "r"))
    assert "shortest_path_lengths.json" in line and f"entry '{k}' start '{s}'" in line and match in line, line
    assert not (tmp_path / "r").exists()


def test_case06_a_length_above_the_graphs_distance_is_refused(scene, bundle) -> None:
    from docking.path import MoveGraph
    from mapping.avd import load_scene
    from mapping.bundle import load_bundle
    from pipelines.avdb.success_set import shortest_paths, success_images

    k, s, v = _listed(scene)
    _edit_json(_avdb(scene, "shortest_path_lengths.json"), lambda d: d[k].__setitem__(s, [v[0] + 3, max(v[1], v[0] + 3)]))
    sc, graph = load_scene(scene), load_bundle(bundle, check_scene=False).pose_graph
    ids = frozenset({int(k)})
    with pytest.raises(DataError, match=rf"shortest_path_lengths.json: entry '{k}' start '{s}' has length {v[0] + 3}, but the pose graph "
                       rf"reaches a destination image in {v[0]} moves"):  # fmt: skip
        shortest_paths(sc, graph, ids, s, success_images(sc, ids), MoveGraph(graph))


# -- case 5 and 21, 22: score-aos ------------------------------------------------------------------------------


def _paths_file(scene: Path, out: Path, key=lambda k: k, extra: dict | None = None) -> Path:
    """A paths file that stays at every start of the lengths file (no moves)."""
    lengths = json.loads(_avdb(scene, "shortest_path_lengths.json").read_text())
    data = {scene.name: {key(k): {s: [] for s in per} for k, per in lengths.items()}}
    if extra:
        data[scene.name].update(extra)
    out.write_text(json.dumps(data))
    return out


def _score(paths: Path, *scenes: Path):
    return CliRunner().invoke(data_command, ["score-aos", str(paths), *map(str, scenes), "--json"])


def test_case05_one_instance_one_key_in_score_aos(scene, tmp_path) -> None:
    good = _score(_paths_file(scene, tmp_path / "p.json"), scene)
    assert good.exit_code == 0, good.output
    episodes = json.loads(good.output)["episodes"]
    k = sorted(json.loads(_avdb(scene, "shortest_path_lengths.json").read_text()))[0]
    for alias in ("0" + k, "".join(chr(0x660 + int(c)) for c in k)):  # "05" and "٥": the same instance again
        one = json.loads((tmp_path / "p.json").read_text())
        one[scene.name][alias] = one[scene.name][k]
        (tmp_path / "q.json").write_text(json.dumps(one))
        line = _one_line_error(_score(tmp_path / "q.json", scene))
        assert repr(alias)[1:-1] in line and "canonical form" in line, line
    text = (tmp_path / "p.json").read_text()
    dup = text.replace(f'"{k}": ', f'"{k}": {{}}, "{k}": ', 1)  # the key twice in one object
    (tmp_path / "d.json").write_text(dup)
    line = _one_line_error(_score(tmp_path / "d.json", scene))
    assert f"key '{k}' appears twice" in line and "d.json" in line
    assert json.loads(_score(_paths_file(scene, tmp_path / "p2.json"), scene).output)["episodes"] == episodes


def test_case21_score_aos_on_a_scene_with_broken_annotations_gives_one_line(scene, tmp_path) -> None:
    paths = _paths_file(scene, tmp_path / "p.json")
    ann_path = scene / "annotations.json"
    ann = json.loads(ann_path.read_text())
    name = sorted(ann)[0]
    ann[name]["forward"] = "no_such_image.jpg"  # a dangling move pointer
    ann_path.write_text(json.dumps(ann))
    line = _one_line_error(_score(paths, scene))
    assert "annotations.json" in line and "no_such_image.jpg" in line and "not annotated" in line
    ann_path.write_text("[]")
    line = _one_line_error(_score(paths, scene))
    assert "annotations.json" in line and "expected a non-empty object" in line


def test_case22_score_aos_refuses_two_scenes_of_one_name_and_an_empty_paths_file(scene, tmp_path) -> None:
    other = tmp_path / "elsewhere" / scene.name
    shutil.copytree(scene, other)
    paths = _paths_file(scene, tmp_path / "p.json")
    line = _one_line_error(_score(paths, scene, other))
    assert "have the same name" in line and str(other) in line
    (tmp_path / "empty.json").write_text("{}")
    line = _one_line_error(_score(tmp_path / "empty.json", scene))
    assert "holds no paths" in line
    (tmp_path / "none.json").write_text(json.dumps({scene.name: {"999999": {}}}))
    assert "scores no episode" in _one_line_error(_score(tmp_path / "none.json", scene))


# -- case 7 and 17: settings that make no sense ------------------------------------------------------------------


@pytest.mark.parametrize("setting,key", [
    ("planner.rewards.found_reward=nan", "planner.rewards: found_reward"),
    ("planner.rewards.step_reward=inf", "planner.rewards: step_reward"),
    ("planner.rewards.revisit_reward=-inf", "planner.rewards: revisit_reward"),
    ("success_rule.max_centre_offset=nan", "success_rule: max_centre_offset"),
    ("protocol.eat_episode_list=approching", "protocol: eat_episode_list 'approching' is not one of ['approaching', 'exploration']; did you mean 'approaching'?"),
    ("planner.search.time_budget_s=3600", "planner.search: time_budget_s must be in (0, 60]"),
])  # fmt: skip
def test_case07_case17_nonsense_settings_are_refused_in_one_line(bundle, tmp_path, setting, key) -> None:
    line = _one_line_error(_eval(bundle, tmp_path / "r", "--set", setting))
    assert key in line, line
    assert not (tmp_path / "r").exists()


def test_case17_a_discount_and_epsilon_whose_depth_would_take_the_machine_are_refused(bundle, tmp_path, scene) -> None:
    from tests.avd_fixtures import starts_by_name

    name = sorted(starts_by_name(scene))[0]
    args = [str(bundle), "--target", name, "--no-rrd", "-o", str(tmp_path / "run"), "--set", "planner.search.gamma=0.9999999999",
            "--set", "planner.search.epsilon=1e-300"]  # fmt: skip
    line = _one_line_error(CliRunner().invoke(run_command, args))
    assert "planner.search: gamma=0.9999999999 with epsilon=1e-300 implies simulations 6.91e+12 steps deep" in line, line
    assert "set max_depth" in line and not (tmp_path / "run").exists()
    ok = CliRunner().invoke(run_command, [*args, "--set", "planner.search.max_depth=50", "--max-steps", "3"])
    assert ok.exit_code == 0, ok.output  # a cap on the depth makes it a sane search


def test_case07_duplicate_keys_in_a_data_file_are_refused(scene, bundle, tmp_path) -> None:
    dest = _avdb(scene, "destination_images.json")
    k = sorted(json.loads(dest.read_text()))[0]
    text = dest.read_text()
    dest.write_text(text.replace(f'"{k}": ', f'"{k}": [], "{k}": ', 1))
    line = _one_line_error(_eval(bundle, tmp_path / "r"))
    assert "destination_images.json" in line and f"key '{k}' appears twice" in line
    dest.write_text(text)
    from mapping.avd import load_scene

    sc = load_scene(scene)
    first = sc.images[0].name
    dets = tmp_path / "dets.json"
    dets.write_text(f'{{"{first}": [], "{first}": [[1, 1, 5, 5, 1, 0.9]]}}')
    line = _one_line_error(_eval(bundle, tmp_path / "r", "--detector", f"file:{dets}"))
    assert "dets.json" in line and f"key '{first}' appears twice" in line


def test_case07_the_same_method_twice_is_refused(bundle, tmp_path) -> None:
    from pipelines.evaluation.evaluate import evaluate

    line = _one_line_error(_eval(bundle, tmp_path / "r", "--methods", "pomp,pomp"))
    assert "'pomp' twice" in line
    with pytest.raises(PompError, match="'pomp' twice"):
        evaluate([bundle], "avdb", tmp_path / "api", methods=("pomp", "pomp"), episodes=1, progress=False, rrd=False)
    assert not (tmp_path / "r").exists() and not (tmp_path / "api").exists()


# -- case 21 and 22: the EAT list ------------------------------------------------------------------------------------


def _eat_list(root: Path, body: bytes) -> Path:
    path = root / "eat_test_setups" / "exploration_familiar_objects_familiar_scenes.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(body)
    return path


def test_case22_a_byte_order_mark_keeps_the_first_row(tmp_path) -> None:
    from pipelines.evaluation.protocols import read_eat_list

    _eat_list(tmp_path, "\ufeffHome_001_2,mahatma_rice,000110000010101.jpg\nHome_001_2,mahatma_rice,000110000020101.jpg\n".encode())
    assert read_eat_list(tmp_path) == [("Home_001_2", "mahatma_rice", "000110000010101.jpg"),
                                       ("Home_001_2", "mahatma_rice", "000110000020101.jpg")]  # fmt: skip


@pytest.mark.parametrize("body,match", [
    (b"Tiny_1,no_such_instance,IMAGE\n", "target 'no_such_instance' of scene 'Tiny_1' is not an instance of the scene"),
    (b"Tiny_1,mahatma_rice,IMAGE\nTiny_1,\xff\xfe,IMAGE\n", ":2: not UTF-8 text"),
])  # fmt: skip
def test_case21_a_bad_eat_list_is_one_line(scene, bundle, tmp_path, monkeypatch, body, match) -> None:
    from mapping.avd import load_scene

    start = load_scene(scene).images[0].name
    path = _eat_list(tmp_path / "avd", body.replace(b"IMAGE", start.encode()))
    monkeypatch.setenv("POMP_AVD_ROOT", str(tmp_path / "avd"))
    res = CliRunner().invoke(eval_command, [str(bundle), "--protocol", "eat", "--methods", "random", "--workers", "1", "--no-progress",
                                            "--no-rrd", "-o", str(tmp_path / "r")])  # fmt: skip
    line = _one_line_error(res)
    assert str(path) in line and match in line, line
    assert not (tmp_path / "r").exists()


def test_case07_config_errors_name_the_key_in_code_too() -> None:
    from planning.config import RewardConfig, SearchConfig

    with pytest.raises(ValueError, match="found_reward"):
        RewardConfig(found_reward=float("nan"))
    with pytest.raises(ValueError, match="max_depth"):
        SearchConfig(gamma=0.9999999999, epsilon=1e-300)
    assert SearchConfig(gamma=0.9999999999, epsilon=1e-300, max_depth=100).max_depth == 100
    with pytest.raises(ConfigError, match="success_rule: max_centre_offset"):
        from pipelines.episode.settings import episode_settings

        episode_settings(["success_rule.max_centre_offset=inf"])
