"""Probes of issue 25 (cases 1, 2, 4 and two of 22): no stale result through the new doors.

An evaluation's rows are resumed only while every input their outcome depends on is unchanged:
the scene's frames (depth, which docking reads; colour, where the detector reads it), the
scene's ``AVDB/*.json`` files, the EAT list rows and the method's code. And a resumed row must
follow from its own stored path: an edited ``success`` (or a NUL byte) is caught and re-run."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from common.errors import BundleError, DataError
from mapping.bundle import load_bundle
from pipelines.cli.eval import command as eval_command
from pipelines.mapbuild.orchestrator import build_map
from tests.reliability.hostile import exact_one_line_error as _one_line_error, count_hashes as _count_hashes

ROOT = Path(__file__).resolve().parents[2]


def _rows(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if not k.endswith("_seconds")} for r in csv.DictReader(path.read_text().splitlines())]


def _eval(bundle: Path, out: Path, *extra: str):
    args = [str(bundle), "--protocol", "avdb", "--episodes", "2", "--workers", "1", "--methods", "pomp,random", "--no-progress",
            "--no-rrd", "-o", str(out), *extra]  # fmt: skip
    return CliRunner().invoke(eval_command, args)


def _scale_depth(path: Path, factor: float) -> None:
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw is not None and raw.dtype == np.uint16
    assert cv2.imwrite(str(path), (raw.astype(np.float64) * factor).astype(np.uint16))


# -- case 1: the frames are inputs -------------------------------------------------------------------


def test_case01_an_edited_depth_frame_is_refused_a_touched_one_loads(scene, bundle, monkeypatch) -> None:
    """Every depth frame × 0.6 after the build: the bundle loaded without a word before."""
    frames = json.loads((bundle / "manifest.json").read_text())["scene"]["frames"]
    depth = sorted(n for n in frames if n.startswith("high_res_depth/"))
    assert depth and any(n.startswith("jpg_rgb/") for n in frames)
    calls = _count_hashes(monkeypatch)
    load_bundle(bundle)
    assert not [c for c in calls if c.endswith((".png", ".jpg"))], calls  # sizes and mtimes matched: no frame hashed
    first = scene / depth[0]
    st = first.stat()
    os.utime(first, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))  # touched, same bytes
    calls.clear()
    assert load_bundle(bundle).scene_warning is None
    assert [c for c in calls if c.endswith((".png", ".jpg"))] == [first.name]  # only the touched frame was hashed
    for name in depth:
        _scale_depth(scene / name, 0.6)
    with pytest.raises(BundleError, match=r"scene file high_res_depth/\S+\.png changed since the build .*rebuild with pomp-build-map") as exc:
        load_bundle(bundle)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("change", ["removed", "added"])
def test_case01_a_depth_frame_removed_or_added_is_refused(scene, bundle, change) -> None:
    names = sorted((scene / "high_res_depth").iterdir())
    if change == "removed":
        names[0].unlink()
        match = "is gone since the build"
    else:
        names[0].rename(scene / "held")
        build_map(scene, bundle, source="posegraph", rrd=False)
        (scene / "held").rename(names[0])
        match = "appeared since the build"
    with pytest.raises(BundleError, match=f"scene file high_res_depth/{names[0].name} {match}"):
        load_bundle(bundle)


def test_case01_edited_depth_refuses_the_evaluation_and_a_rebuild_makes_its_rows_stale(scene, bundle, tmp_path) -> None:
    assert _eval(bundle, tmp_path / "r").exit_code == 0
    for p in sorted((scene / "high_res_depth").iterdir()):
        _scale_depth(p, 0.6)
    line = _one_line_error(_eval(bundle, tmp_path / "r"))  # was "0 run, 4 resumed"
    assert "high_res_depth/" in line and "changed since the build" in line
    build_map(scene, bundle, source="posegraph", rrd=False)
    res = _eval(bundle, tmp_path / "r")
    assert res.exit_code == 0 and "4 episodes (4 run, 4 of them stale" in res.output, res.output
    assert _eval(bundle, tmp_path / "fresh").exit_code == 0
    assert _rows(tmp_path / "r" / "episodes.csv") == _rows(tmp_path / "fresh" / "episodes.csv")
    assert "0 run, 4 resumed" in _eval(bundle, tmp_path / "r").output


def test_case01_colour_frames_key_the_rows_only_where_the_detector_reads_them(scene, bundle, tmp_path) -> None:
    """An edited colour frame: the bundle is refused until rebuilt; then rows of the ground-truth
    detector, which reads no pixels, are still resumed, and a TorchScript detector's would not be."""
    from pipelines.episode.provenance import bundle_record, provenance
    from pipelines.evaluation.plan import plan_episodes
    from pipelines.evaluation.protocols import scene_info

    assert _eval(bundle, tmp_path / "r").exit_code == 0
    plan = plan_episodes([scene_info(bundle)], "avdb", ["pomp"], episodes=1)
    before = provenance(plan[0].spec)
    jpg = sorted((scene / "jpg_rgb").iterdir())[0]
    img = cv2.imread(str(jpg))
    assert cv2.imwrite(str(jpg), 255 - img)
    with pytest.raises(BundleError, match=f"scene file jpg_rgb/{jpg.name} changed since the build"):
        load_bundle(bundle)
    rgb_before = bundle_record(bundle)[1]
    build_map(scene, bundle, source="posegraph", rrd=False)
    assert provenance(plan[0].spec) == before and before["rgb_frames"] is None  # gt reads no pixels: same provenance
    assert "0 run, 4 resumed" in _eval(bundle, tmp_path / "r").output
    assert bundle_record(bundle)[1] not in (None, rgb_before)  # what a torchscript detector's rows carry moved


# -- case 2: AVDB files, the EAT list rows and the method's code ---------------------------------------


def test_case02_edited_avdb_files_make_the_rows_stale(scene, bundle, tmp_path) -> None:
    assert _eval(bundle, tmp_path / "r").exit_code == 0
    dest = scene / "AVDB" / "destination_images.json"
    data = json.loads(dest.read_text())
    key = next(k for k in sorted(data) if len(data[k]) > 1)
    data[key] = data[key][:1]  # a narrower success set
    dest.write_text(json.dumps(data))
    res = _eval(bundle, tmp_path / "r")
    assert res.exit_code == 0 and "4 episodes (4 run, 4 of them stale" in res.output, res.output
    assert _eval(bundle, tmp_path / "fresh").exit_code == 0
    assert _rows(tmp_path / "r" / "episodes.csv") == _rows(tmp_path / "fresh" / "episodes.csv")
    assert (tmp_path / "r" / "results.json").read_bytes() == (tmp_path / "fresh" / "results.json").read_bytes()


def test_case02_the_eat_list_rows_are_in_the_provenance(tmp_path, monkeypatch) -> None:
    from pipelines.evaluation.plan import plan_episodes
    from pipelines.evaluation.protocols import ProtocolConfig, SceneInfo, eat_list_digest

    avd = tmp_path / "avd"
    monkeypatch.setenv("POMP_AVD_ROOT", str(avd))
    (avd / "eat_test_setups").mkdir(parents=True)
    (avd / "Home_X").mkdir()
    lst = avd / "eat_test_setups" / "exploration_familiar_objects_familiar_scenes.csv"
    lst.write_text("Home_X,mahatma_rice,a.jpg\nHome_X,mahatma_rice,b.jpg\nOther,mahatma_rice,c.jpg\n")
    info = SceneInfo(str(tmp_path / "b"), "Home_X", "unknown", avd / "Home_X", ("a.jpg", "b.jpg", "c.jpg"), ("mahatma_rice",),
                     instance_ids={"mahatma_rice": 7})  # fmt: skip
    first = eat_list_digest(info, ProtocolConfig())
    assert first is not None and first == eat_list_digest(info, ProtocolConfig())  # stable
    plan = plan_episodes([info], "eat", ["random"])
    assert {p.eat_list for p in plan} == {first}
    lst.write_text("Home_X,mahatma_rice,b.jpg\nOther,mahatma_rice,d.jpg\nHome_X,mahatma_rice,a.jpg\n")
    assert eat_list_digest(info, ProtocolConfig()) == first  # another scene's rows and the order do not count
    lst.write_text("Home_X,mahatma_rice,a.jpg\nHome_X,spam,b.jpg\n")
    with pytest.raises(DataError, match="target 'spam' of scene 'Home_X' is not an instance of the scene"):
        eat_list_digest(info, ProtocolConfig())
    lst.write_text("Home_X,mahatma_rice,a.jpg\n")
    assert eat_list_digest(info, ProtocolConfig()) not in (None, first)
    from pipelines.evaluation.evaluate import planned_provenance

    assert planned_provenance("k", plan[0]) != "k"
    assert planned_provenance("k", plan_episodes([info], "avdb", ["random"])[0]) == "k"


PLUGIN = '''
from pipelines.episode.registry import Method, register
from pipelines.methods.random_walk import RandomWalk as _random

def make_policy(ctx):
    return _random(ctx)  # VERSION

register(Method("probe-walk", "Probe walk", (1, 2, 3), settings=(), make_policy=make_policy))
'''


def _plugin_code(site: Path) -> str:
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import probe_walk_method; "
            "from pipelines.episode.provenance import method_code; print(method_code('probe-walk'))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code, str(site)], cwd=ROOT, capture_output=True, text=True, env={**os.environ})
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_case02_a_methods_code_is_in_the_provenance(tmp_path) -> None:
    """The policy's module (and its package's modules it imports) are hashed: an edited plug-in is
    another method; the hash is the same in every process."""
    from pipelines.episode.provenance import method_code, method_code_files

    files = method_code_files("pomp")
    assert {"pipelines.methods.pomp", "pipelines.methods.search_then_dock", "pipelines.evidence.policy", "pipelines.evidence.model"} <= set(files)
    assert "pipelines.methods.random_walk" not in files
    code = "from pipelines.episode.provenance import method_code; print(method_code('pomp'))"
    other = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert other.returncode == 0 and other.stdout.strip() == method_code("pomp"), other.stderr
    site = tmp_path / "site"
    site.mkdir()
    (site / "probe_walk_method.py").write_text(PLUGIN.replace("VERSION", "v1"))
    v1 = _plugin_code(site)
    assert _plugin_code(site) == v1
    (site / "probe_walk_method.py").write_text(PLUGIN.replace("VERSION", "v2"))
    assert _plugin_code(site) != v1


# -- case 4 and 22: resumed rows are checked -------------------------------------------------------------


def _edit_rows(path: Path, edit) -> int:
    lines = path.read_text().splitlines()
    header = next(csv.reader([lines[0]]))
    rows = [dict(zip(header, next(csv.reader([ln])))) for ln in lines[1:]]
    n = sum(bool(edit(r)) for r in rows)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows([[r[c] for c in header] for r in rows])
    return n


@pytest.mark.parametrize("edit", ["success flipped", "path_length", "spl_ratio", "final_image", "path", "NUL byte"])
def test_case04_an_edited_row_is_rerun_and_counted(bundle, tmp_path, edit) -> None:
    assert _eval(bundle, tmp_path / "r").exit_code == 0
    csv_path = tmp_path / "r" / "episodes.csv"

    def change(r: dict[str, str]) -> bool:
        if edit == "success flipped":
            r["success"] = "1" if r["success"] == "0" else "0"
        elif edit == "path_length":
            r["path_length"] = str(int(r["path_length"]) + 1)
        elif edit == "spl_ratio":
            r["spl_ratio"] = "1.0"
        elif edit == "final_image":
            r["final_image"] = r["start"]
            if r["path"] == "":
                return False
        elif edit == "path":
            r["path"] = (r["path"] + " rotate_cw").strip()
        else:
            r["wall_seconds"] = r["wall_seconds"] + "\0"
        return True

    n = _edit_rows(csv_path, change)
    assert n >= 1
    res = _eval(bundle, tmp_path / "r")
    assert res.exit_code == 0 and f"({n} run, {n} of them rows that disagreed with their stored path" in res.output, res.output
    assert _eval(bundle, tmp_path / "fresh").exit_code == 0
    assert _rows(csv_path) == _rows(tmp_path / "fresh" / "episodes.csv")
    assert (tmp_path / "r" / "results.json").read_bytes() == (tmp_path / "fresh" / "results.json").read_bytes()
    assert "0 run, 4 resumed" in _eval(bundle, tmp_path / "r").output


def test_case22_a_stale_aos_file_does_not_stay_beside_its_not_written_note(tmp_path) -> None:
    from pipelines.episode.spec import EpisodeSpec
    from pipelines.evaluation.plan import PlannedEpisode
    from pipelines.evaluation.report import write_aos_files

    (tmp_path / "aos").mkdir()
    (tmp_path / "aos" / "pomp.json").write_text('{"scene": {}}')  # an earlier run's
    plan = [PlannedEpisode(EpisodeSpec("/b", "t", "s.jpg", "pomp"), "scene", "unknown")]
    rows = [{"scene": "scene", "target": "t", "start": "s.jpg", "path": "forward left"}]  # AVD's format has no "left"
    files, notes = write_aos_files(tmp_path, plan, rows, ["pomp"], {("scene", "t"): 5})
    assert not files and len(notes) == 1 and notes[0].startswith("aos/pomp.json not written")
    assert not (tmp_path / "aos" / "pomp.json").exists()
