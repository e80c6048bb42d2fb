"""pomp-eval's AOS path files scored by an independently written scorer (this file's, written from
AVD's published rules, sharing no code with the toolkit) give the SR / APL / ASPPL of results.json:
on a synthetic scene and on a real scene given a hand-made AVDB folder. Also the toolkit's own
scorer (`pipelines.avdb.aos.score_aos`) against the same numbers."""

from __future__ import annotations

import json
import shutil
from collections import deque
from pathlib import Path

import pytest

from mapping.datasets import default_avd_root
from pipelines.avdb.aos import score_aos
from pipelines.evaluation.evaluate import evaluate

MOVES = ("forward", "backward", "rotate_cw", "rotate_ccw")  # AOS action ids 0..3


def independent_score(paths: dict, scene_dir: Path) -> dict:
    """AVD's AOS_eval rules, from scratch: replay over annotations.json (an empty pointer keeps the
    agent in place and still counts), success iff the last image is a destination image, the
    episodes are the starts of shortest_path_lengths.json for the ids in the paths file."""
    ann = json.loads((scene_dir / "annotations.json").read_text())
    dest = json.loads((scene_dir / "AVDB" / "destination_images.json").read_text())
    lengths = json.loads((scene_dir / "AVDB" / "shortest_path_lengths.json").read_text())
    n = wins = 0
    total_len = total_ratio = 0.0
    for iid, per_start in paths[scene_dir.name].items():
        for start, (shortest, _) in lengths[iid].items():
            here = start
            for a in per_start[start]:
                here = ann[here][MOVES[a]] or here
            n += 1
            if here in dest[iid]:
                wins += 1
                k = len(per_start[start])
                total_len += k
                total_ratio += 1.0 if k == 0 else shortest / k
    return {"sr": wins / n, "apl": total_len / wins if wins else None, "asppl": total_ratio / wins if wins else None, "n": n}


def _check(report: Path, scene: str, scene_dir: Path, methods: tuple[str, ...]) -> None:
    import csv

    ann = json.loads((scene_dir / "annotations.json").read_text())
    blocked = 0
    for row in csv.DictReader((report / "episodes.csv").read_text().splitlines()):
        here = row["start"]
        for a in row["path"].split():
            blocked += not ann[here][a]
            here = ann[here][a] or here  # a blocked move keeps the agent in place
        assert here == row["final_image"] and len(row["path"].split()) == int(row["path_length"])
    assert blocked > 0  # the random baseline issues blocked moves, and they are counted
    results = json.loads((report / "results.json").read_text())
    for m in methods:
        paths = json.loads((report / "aos" / f"{m}.json").read_text())
        mine = independent_score(paths, scene_dir)
        got = results["scenes"][scene]["methods"][m]
        assert got["n_episodes"] == mine["n"]
        assert got["sr"] == pytest.approx(mine["sr"], abs=1e-4), m
        for key in ("apl", "asppl"):
            assert (got[key] is None) == (mine[key] is None) and (got[key] is None or got[key] == pytest.approx(mine[key], abs=1e-4)), (m, key)
        ours = score_aos(paths, [scene_dir]).summary()
        assert (ours["sr"], ours["apl"], ours["asppl"]) == (got["sr"], got["apl"], got["asppl"]), m


def test_synthetic_scene_paths_score_as_results_json(tiny_scene, tmp_path):
    from pipelines.mapbuild.orchestrator import build_map

    build_map(tiny_scene, tmp_path / "b", source="posegraph", rrd=False)
    methods = ("pomp", "random")
    out = evaluate([tmp_path / "b"], "avdb", tmp_path / "r", methods=methods, episodes=6, workers=1, progress=False, rrd=False)
    assert out.n_planned == 12
    results = json.loads((tmp_path / "r" / "results.json").read_text())
    (scene, entry), = results["scenes"].items()
    assert entry["sources"]["success_set"] == "AVDB/destination_images.json"
    assert entry["sources"]["starts"] == "AVDB/AOS_initial_positions.json"
    assert entry["sources"]["shortest_path_lengths"] == "AVDB/shortest_path_lengths.json"
    table = (tmp_path / "r" / "table.md").read_text()
    assert "success: avdb" in table and "AVDB/destination_images.json" in table
    # The sample of 6 episodes is what the paths file holds; score only those starts.
    sampled = tmp_path / "sampled"
    shutil.copytree(tiny_scene, sampled / scene, ignore=shutil.ignore_patterns("jpg_rgb", "high_res_depth"))
    lengths = json.loads((tiny_scene / "AVDB" / "shortest_path_lengths.json").read_text())
    paths = json.loads((tmp_path / "r" / "aos" / "pomp.json").read_text())[scene]
    kept = {iid: {s: lengths[iid][s] for s in per_start} for iid, per_start in paths.items()}
    (sampled / scene / "AVDB" / "shortest_path_lengths.json").write_text(json.dumps(kept))
    _check(tmp_path / "r", scene, sampled / scene, methods)


def _bfs_lengths(ann: dict, goals: set[str]) -> dict[str, int]:
    """Moves to the nearest goal, by a search over the reversed move pointers (blocked: no edge)."""
    back: dict[str, list[str]] = {}
    for name, entry in ann.items():
        for a in MOVES:
            if entry[a]:
                back.setdefault(entry[a], []).append(name)
    dist = {g: 0 for g in goals}
    queue = deque(goals)
    while queue:
        v = queue.popleft()
        for u in back.get(v, []):
            if u not in dist:
                dist[u] = dist[v] + 1
                queue.append(u)
    return dist


@pytest.mark.real_avd
def test_real_scene_with_a_hand_made_avdb_folder(tmp_path):
    from mapping.avd import load_scene
    from pipelines.avdb.success_set import success_images
    from pipelines.mapbuild.orchestrator import build_map

    root = default_avd_root()
    if not (root / "Home_005_2").is_dir():
        pytest.skip(f"real AVD metadata not found at {root} (set POMP_AVD_ROOT)")  # as every real_avd test
    scene_dir = tmp_path / "avd" / "Home_005_2"
    shutil.copytree(root / "Home_005_2", scene_dir)
    shutil.copy(root / "instance_id_map.txt", tmp_path / "avd" / "instance_id_map.txt")
    scene = load_scene(scene_dir)
    ann = json.loads((scene_dir / "annotations.json").read_text())
    dest, starts, lengths = {}, {}, {}
    for name in sorted(scene.present_instances)[:2]:
        iid = scene.instance_ids[name]
        goals = success_images(scene, frozenset({iid}))  # the derived rule's 5 largest boxes, written as AVD's file
        d = _bfs_lengths(ann, set(goals))
        pool = sorted(n for n in d if d[n] >= 3 and not any(b[4] == iid for b in ann[n]["bounding_boxes"]))
        chosen = pool[:: max(1, len(pool) // 3)][:3]
        dest[str(iid)], starts[str(iid)] = goals, chosen
        lengths[str(iid)] = {s: [d[s], d[s]] for s in chosen}
    (scene_dir / "AVDB").mkdir()
    for file, data in (("destination_images.json", dest), ("AOS_initial_positions.json", starts), ("shortest_path_lengths.json", lengths)):
        (scene_dir / "AVDB" / file).write_text(json.dumps(data))
    build_map(scene_dir, tmp_path / "b", source="posegraph", rrd=False)
    methods = ("pomp", "random")
    out = evaluate([tmp_path / "b"], "avdb", tmp_path / "r", methods=methods, workers=1, progress=False, rrd=False)
    assert out.n_planned == 2 * 3 * 2
    _check(tmp_path / "r", "Home_005_2", scene_dir, methods)


def test_score_aos_command_and_bad_paths_files(tiny_scene, tmp_path):
    from click.testing import CliRunner

    from pipelines.cli.data import command

    scene = tiny_scene.name
    lengths = json.loads((tiny_scene / "AVDB" / "shortest_path_lengths.json").read_text())
    dest = json.loads((tiny_scene / "AVDB" / "destination_images.json").read_text())
    ann = json.loads((tiny_scene / "annotations.json").read_text())
    # A perfect path for every listed start: the reversed breadth-first search's moves.
    paths = {}
    for iid, per_start in lengths.items():
        for start in per_start:
            here, path = start, []
            d = _bfs_lengths(ann, set(dest[iid]))
            while d[here] > 0:
                a = next(k for k, m in enumerate(MOVES) if ann[here][m] and d.get(ann[here][m], 1 << 30) == d[here] - 1)
                path.append(a)
                here = ann[here][MOVES[a]]
            paths.setdefault(scene, {}).setdefault(iid, {})[start] = path
    f = tmp_path / "paths.json"
    f.write_text(json.dumps(paths))
    res = CliRunner().invoke(command, ["score-aos", str(f), str(tiny_scene), "--json"])
    assert res.exit_code == 0, res.output
    got = json.loads(res.output)
    assert got["sr"] == 1.0 and got["asppl"] == 1.0 and got["episodes"] == sum(len(v) for v in lengths.values())
    for bad, what in (("[]", "expected"), ('{"Nope": {}}', "none of the scene folders"), (json.dumps({scene: {"5": {"x.jpg": [7]}}}), "action ids 0-3")):
        f.write_text(bad)
        res = CliRunner().invoke(command, ["score-aos", str(f), str(tiny_scene)])
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert res.exit_code == 1 and len(lines) == 1 and what in lines[0], res.output
    iid = next(iter(lengths))
    f.write_text(json.dumps({scene: {iid: {}}}))
    res = CliRunner().invoke(command, ["score-aos", str(f), str(tiny_scene)])
    assert res.exit_code == 1 and "no path for start" in res.output


def test_verify_reports_each_scenes_avdb_files(tiny_scene, tmp_path):
    from pipelines.cli.data import benchmark_files_status

    assert benchmark_files_status(tiny_scene).startswith("AVDB/ valid: destination_images.json, AOS_initial_positions.json")
    copy = tmp_path / tiny_scene.name
    shutil.copytree(tiny_scene, copy, ignore=shutil.ignore_patterns("jpg_rgb", "high_res_depth"))
    (copy / "AVDB" / "destination_images.json").write_text('{"5": ["nope.jpg"]}')
    assert benchmark_files_status(copy).startswith("AVDB/ invalid:") and "nope.jpg" in benchmark_files_status(copy)
    shutil.rmtree(copy / "AVDB")
    assert benchmark_files_status(copy).startswith("no AVDB/ benchmark files")
