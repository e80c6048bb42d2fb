"""Probes of the readers of user files (issue 25, cases 14 and 18): a FIFO or ``/dev/zero`` given
as a detections file, an AOS paths file or an AVDB file; JSON nested 100 000 deep or holding a
5 000-digit integer; a file over the size cap. Each must be a one-line error naming the file, at
once (a FIFO used to hang the reader, ``/dev/zero`` to read until a MemoryError, the JSON cases
to end in a RecursionError or ValueError traceback), also through ``pomp-data verify``, and leave
no run folder behind."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from common.errors import DataError
from common.json_files import read_json_object
from mapping.datasets import default_avd_root
from pipelines.cli.data import command as data_command
from pipelines.cli.run import command as run_command
from tests.avd_fixtures import starts_by_name
from tests.reliability.hostile import Hung, cli_error, deadline, memory_guard

AVD = default_avd_root()
#: `common.json_files`' caps (64 MiB, 64 levels), as the messages state them.
MAX_FILE_BYTES = 64 << 20
MAX_JSON_DEPTH = 64
DEEP = "[" * 100_000 + "]" * 100_000
BIG_INT = '{"5": ' + "9" * 5000 + "}"


@pytest.fixture(scope="module")
def world(tiny_scene, tmp_path_factory):
    """(scene, pose-graph bundle, a target, a special-files folder) made once for the module."""
    from pipelines.mapbuild.orchestrator import build_map

    root = tmp_path_factory.mktemp("readers")
    scene = root / "scene"
    shutil.copytree(tiny_scene, scene)
    build_map(scene, root / "bundle", source="posegraph", rrd=False)
    special = root / "special"
    special.mkdir()
    os.mkfifo(special / "fifo.json")
    (special / "deep.json").write_text(DEEP)
    (special / "bigint.json").write_text(BIG_INT)
    with open(special / "huge.json", "wb") as fh:  # sparse: over the cap without using the disk
        fh.truncate(MAX_FILE_BYTES + 1)
    return scene, root / "bundle", sorted(starts_by_name(scene))[0], special


def _special(special: Path, kind: str) -> Path:
    return Path("/dev/zero") if kind == "dev_zero" else special / f"{kind}.json"


EXPECTED = {"fifo": "a FIFO, not a regular file", "dev_zero": "a character device, not a regular file",
            "deep": f"nested more than {MAX_JSON_DEPTH} levels deep", "bigint": "an integer outside int64",
            "huge": "over the 64 MiB a file read whole may be"}
KINDS = sorted(EXPECTED)


def _quick_error(command, args, seconds: float = 20.0) -> str:
    t0 = time.monotonic()
    try:
        with deadline(seconds), memory_guard():  # a hang, or /dev/zero read whole, fails the probe
            line = cli_error(command, args)
    except Hung:
        pytest.fail(f"{args}: hung (no answer in {seconds} s)")
    assert time.monotonic() - t0 < seconds
    return line


@pytest.mark.parametrize("kind", KINDS)
def test_a_bad_detections_file_is_refused_at_once_in_one_line(world, tmp_path, kind) -> None:
    _, bundle, target, special = world
    bad = _special(special, kind)
    out = tmp_path / "run"
    line = _quick_error(run_command, [bundle, "--target", target, "--max-steps", "5", "--no-rrd", "--detector", f"file:{bad}", "-o", out])
    assert str(bad) in line and EXPECTED[kind] in line, line
    assert not out.exists()  # no empty run folder left


@pytest.mark.parametrize("kind", KINDS)
def test_a_bad_paths_file_is_refused_at_once_in_one_line(world, kind) -> None:
    scene, _, _, special = world
    bad = _special(special, kind)
    line = _quick_error(data_command, ["score-aos", bad, scene])
    assert str(bad) in line and EXPECTED[kind] in line, line


@pytest.fixture()
def scene_copy(world, tmp_path) -> Path:
    out = tmp_path / "scene"
    shutil.copytree(world[0], out)
    return out


def _plant(scene: Path, name: str, special: Path, kind: str) -> Path:
    path = scene / "AVDB" / name
    path.unlink()
    if kind == "dev_zero":
        path.symlink_to("/dev/zero")
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "huge":
        with open(path, "wb") as fh:
            fh.truncate(MAX_FILE_BYTES + 1)
    else:
        shutil.copyfile(_special(special, kind), path)
    return path


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", ["destination_images.json", "shortest_path_lengths.json"])
def test_a_bad_avdb_file_is_refused_at_once_in_one_line(world, scene_copy, name, kind) -> None:
    _, _, _, special = world
    paths = scene_copy.parent / "paths.json"
    paths.write_text(json.dumps({scene_copy.name: {}}))  # the scene is read, its AVDB files with it
    bad = _plant(scene_copy, name, special, kind)
    line = _quick_error(data_command, ["score-aos", paths, scene_copy])
    assert str(bad) in line and EXPECTED[kind] in line, line
    with pytest.raises(DataError) as exc:  # the one reader, directly
        read_json_object(bad, DataError, "benchmark file")
    assert "\n" not in str(exc.value) and EXPECTED[kind] in str(exc.value)


@pytest.mark.parametrize("kind", ["fifo", "deep"])
def test_a_bad_avdb_file_stops_pomp_run_in_one_line(world, scene_copy, tmp_path, kind) -> None:
    from pipelines.mapbuild.orchestrator import build_map

    _, _, target, special = world
    build_map(scene_copy, tmp_path / "bundle", source="posegraph", rrd=False)
    bad = _plant(scene_copy, "AOS_initial_positions.json", special, kind)
    line = _quick_error(run_command, [tmp_path / "bundle", "--target", target, "--max-steps", "5", "--no-rrd", "-o", tmp_path / "run"])
    assert "AOS_initial_positions.json" in line, line
    assert not (tmp_path / "run").exists()


def test_a_json_value_at_the_bounds_is_read(tmp_path) -> None:
    import common.json_files as jf

    assert (jf.MAX_FILE_BYTES, jf.MAX_JSON_DEPTH, jf.MAX_JSON_INT) == (MAX_FILE_BYTES, MAX_JSON_DEPTH, 2**63)
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps({"a": [[[1, 2**63 - 1, -(2**63)]]], "b": 1e300}))
    assert read_json_object(ok, DataError, "file")["a"][0][0][1] == 2**63 - 1
    ok.write_text("[" * (MAX_JSON_DEPTH - 1) + "{}" + "]" * (MAX_JSON_DEPTH - 1))
    with pytest.raises(DataError, match="not a JSON object"):  # read (64 levels), then refused as a list
        read_json_object(ok, DataError, "file")
    ok.write_text(json.dumps({"a": [2**63]}))
    with pytest.raises(DataError, match="an integer of 19 digits, outside int64"):
        read_json_object(ok, DataError, "file")


needs_avd = pytest.mark.skipif(not (AVD / "Home_005_2" / "annotations.json").is_file(), reason="real AVD metadata not found")


@needs_avd
@pytest.mark.real_avd
@pytest.mark.parametrize("kind", ["deep", "bigint", "fifo"])
@pytest.mark.parametrize("where", ["AVDB/destination_images.json", "annotations.json"])
def test_pomp_data_verify_reports_a_bad_file_in_one_line(tmp_path, kind, where) -> None:
    root = tmp_path / "avd"
    shutil.copytree(AVD / "Home_005_2", root / "Home_005_2")
    shutil.copyfile(AVD / "instance_id_map.txt", root / "instance_id_map.txt")
    for p in (root / "Home_005_2").iterdir():
        p.chmod(0o644)
    (root / "Home_005_2").chmod(0o755)
    path = root / "Home_005_2" / where
    path.parent.mkdir(exist_ok=True)
    path.unlink(missing_ok=True)
    if kind == "fifo":
        os.mkfifo(path)
    else:
        path.write_text(DEEP if kind == "deep" else BIG_INT)
    with deadline(30):
        res = CliRunner().invoke(data_command, ["verify", str(root), "--scene", "Home_005_2", "--no-images"])
    assert "Traceback" not in res.output and res.exception is None or isinstance(res.exception, SystemExit), res.output
    lines = [ln for ln in res.output.splitlines() if str(path) in ln]
    assert len(lines) == 1 and EXPECTED[kind] in lines[0], res.output
    if where.startswith("AVDB"):  # the download is complete; its AVDB line says the file is invalid
        assert res.exit_code == 0 and "AVDB/ invalid" in lines[0], res.output
    else:
        assert res.exit_code == 1 and res.output.splitlines()[-1].startswith("Error: 1 problems in the AVD download"), res.output
