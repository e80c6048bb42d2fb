"""Probes of pomp-build-map and pomp-make-scene as a hostile user would try them: a scene edited
after the build, another scene's bundle in the output folder, settings that would take the
machine down, unwritable and read-only outputs, kills at seeded points, and image names that
would escape the scene folder. Every probe must end in a clean one-line error (exit 1, nothing
left behind) or in a correct result."""

from __future__ import annotations

import builtins
import dataclasses
import errno
import hashlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import typing
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mapping.avd import load_scene
from mapping.build_config import BuildConfig, load_build_config
from mapping.bundle import StaleSceneWarning, load_bundle
from common.errors import BundleError, ConfigError, DataError
from mapping.memory import BUDGET_ENV, machine_memory_bytes, memory_budget_bytes
from pipelines.cli.build_map import command as build_command
from pipelines.cli.make_scene import command as make_scene_command
from pipelines.mapbuild.orchestrator import build_map
from tests.reliability.hostile import exact_one_line_error as _one_line_error, count_hashes as _count_hashes

ROOT = Path(__file__).resolve().parents[2]
OUTPUTS = ("posegraph.npz", "cameras.npz", "grid.npz", "visibility.npz")


def _build(*args: str):
    return CliRunner().invoke(build_command, [*args, "--no-progress"], catch_exceptions=False)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _snapshot(d: Path) -> dict[str, tuple[int, int]]:
    """(size, mtime_ns) of every file in `d`, and of `d` itself."""
    out = {".": (0, d.stat().st_mtime_ns)}
    for p in sorted(d.iterdir()):
        st = p.stat()
        out[p.name] = (st.st_size, st.st_mtime_ns)
    return out


def _leftovers(d: Path) -> list[str]:
    return [p.name for p in d.rglob("*") if p.name.startswith(".tmp-") or ".partial-" in p.name]



# -- A. a bundle is checked against its scene ------------------------------------------------------


def test_edited_scene_is_refused_touched_scene_loads(scene, bundle, monkeypatch) -> None:
    calls = _count_hashes(monkeypatch)
    load_bundle(bundle)
    assert not [c for c in calls if c in ("annotations.json", "image_structs.mat")], calls  # sizes and mtimes matched: nothing hashed
    ann = scene / "annotations.json"
    st = ann.stat()
    os.utime(ann, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))  # touched, same bytes
    calls.clear()
    assert load_bundle(bundle).scene_warning is None
    assert calls.count("annotations.json") == 1 and "image_structs.mat" not in calls  # only the touched file was hashed
    data = json.loads(ann.read_text())
    boxed = next(name for name in sorted(data) if data[name]["bounding_boxes"])
    data[boxed]["bounding_boxes"] = []  # an annotator's edit after the build
    ann.write_text(json.dumps(data))
    with pytest.raises(BundleError, match=r"scene file annotations.json changed since the build .*rebuild with pomp-build-map") as exc:
        load_bundle(bundle)
    assert "\n" not in str(exc.value) and str(bundle) in str(exc.value) and str(scene.resolve()) in str(exc.value)
    with pytest.warns(StaleSceneWarning, match="annotations.json changed"):
        stale = load_bundle(bundle, allow_stale_scene=True)
    assert "annotations.json" in (stale.scene_warning or "")
    assert load_bundle(bundle, check_scene=False).scene_warning is None
    r = build_map(scene, bundle, source="posegraph", rrd=False)  # the fix: rebuild
    assert not next(s for s in r.stages if s.name == "ingest").skipped
    assert load_bundle(bundle).scene_warning is None


@pytest.mark.parametrize("change", ["removed", "added"])
def test_scene_file_removed_or_added_is_refused(scene, bundle, change) -> None:
    if change == "removed":
        (scene / "present_instance_names.txt").unlink()
        match = "present_instance_names.txt is gone since the build"
    else:
        (scene / "cameras.txt").rename(scene / "cameras.bak")
        build_map(scene, bundle, source="posegraph", rrd=False)
        (scene / "cameras.bak").rename(scene / "cameras.txt")
        match = "cameras.txt appeared since the build"
    with pytest.raises(BundleError, match=match):
        load_bundle(bundle)


def test_scene_folder_gone_is_refused_unless_unchecked(scene, bundle) -> None:
    scene.rename(scene.with_name("moved"))
    with pytest.raises(BundleError, match=r"scene folder it was built from \(.*\) is gone") as exc:
        load_bundle(bundle)
    assert "\n" not in str(exc.value)
    assert load_bundle(bundle, check_scene=False).pose_graph.n_poses > 0
    with pytest.warns(StaleSceneWarning):
        load_bundle(bundle, allow_stale_scene=True)


def test_bundle_built_before_the_check_loads_and_is_refreshed_without_rerunning(scene, bundle, monkeypatch) -> None:
    m = json.loads((bundle / "manifest.json").read_text())
    del m["scene"]["files"]  # what bundles built before the scene check hold
    (bundle / "manifest.json").write_text(json.dumps(m))
    outputs = {f: _sha(bundle / f) for f in OUTPUTS}
    calls = _count_hashes(monkeypatch)
    load_bundle(bundle)  # falls back to hashing every metadata file
    assert {"annotations.json", "image_structs.mat", "instance_id_map.txt"} <= set(calls)
    r = build_map(scene, bundle, source="posegraph", rrd=False)
    assert all(s.skipped for s in r.stages) and r.written, r.table()
    assert "files" in json.loads((bundle / "manifest.json").read_text())["scene"]  # refreshed
    assert {f: _sha(bundle / f) for f in OUTPUTS} == outputs


def test_another_scenes_bundle_is_refused_without_force(scene, bundle, tmp_path) -> None:
    other = tmp_path / "other_scene"
    shutil.copytree(scene, other)
    before = _snapshot(bundle)
    line = _one_line_error(_build(str(other), "-o", str(bundle), "--source", "posegraph", "--no-rrd"))
    assert "'scene'" in line and "'other_scene'" in line and "--force" in line
    assert _snapshot(bundle) == before
    res = _build(str(other), "-o", str(bundle), "--source", "posegraph", "--no-rrd", "--force")
    assert res.exit_code == 0, res.output
    assert load_bundle(bundle).scene_dir == other.resolve()


# -- B. no config value can take the machine down --------------------------------------------------


def _numeric_keys(cls: type, prefix: str = "") -> list[tuple[str, type]]:
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out += _numeric_keys(tp, f"{prefix}{f.name}.")
        elif tp in (int, float) or typing.get_origin(tp) is tuple:
            out.append((prefix + f.name, tp))
    return out


NUMERIC_KEYS = _numeric_keys(BuildConfig)


def _override(key: str, tp: type, value: str) -> str:
    if typing.get_origin(tp) is tuple:
        return f"{key}=[{value}, {value}]"
    return f"{key}={value}"


@pytest.mark.parametrize("key,tp", NUMERIC_KEYS, ids=[k for k, _ in NUMERIC_KEYS])
@pytest.mark.parametrize("value", ["nan", "inf", "1e12", "-1e12"])
def test_every_numeric_setting_is_bounded(key, tp, value) -> None:
    if tp is int:
        value = {"nan": "1000000000000", "inf": "1000000000000", "1e12": "1000000000000", "-1e12": "-1000000000000"}[value]
    with pytest.raises(ConfigError) as exc:
        load_build_config(overrides=[_override(key, tp, value)])
    assert str(exc.value).startswith(key) and "\n" not in str(exc.value), str(exc.value)


def test_defaults_lie_within_the_bounds() -> None:
    assert load_build_config() == BuildConfig()
    assert len(NUMERIC_KEYS) >= 30


def _cli_peak(args: list[str], env: dict[str, str] | None = None) -> tuple[int, str, float, float]:
    """(exit status, stderr, seconds, peak RSS in MiB) of pomp-build-map in a child process."""
    t0 = time.perf_counter()
    p = subprocess.Popen(
        [sys.executable, "-c", "from pipelines.cli import build_map_command; build_map_command()", *args],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT, env={**os.environ, **(env or {})},
    )
    assert p.stderr is not None
    err = p.stderr.read().decode()  # until the child exits
    p.stderr.close()
    _, status, usage = os.wait4(p.pid, 0)  # its own peak RSS, not the test process's
    p.returncode = os.waitstatus_to_exitcode(status)
    return p.returncode, err, time.perf_counter() - t0, usage.ru_maxrss / 1024.0


@pytest.mark.parametrize(
    "overrides,key",
    [
        (["reconstruct.voxel_size_m=1e-9"], "reconstruct.voxel_size_m=1e-09 is outside"),
        (["visibility.range_m=[0.3,1e6]"], "visibility.range_m=[0.3, 1000000.0] is outside"),
        (["slice.cell_size_m=1e9"], "slice.cell_size_m=1000000000.0 is outside"),
        (["reconstruct.block_count=10000000"], "reconstruct.block_count=10000000 would need"),
        (["visibility.chunk_elements=4294967296"], "visibility.chunk_elements=4294967296 would need"),
        (["slice.cell_size_m=0.01", "visibility.range_m=[0.3,20]"], "visibility.range_m=[0.3, 20.0] with slice.cell_size_m=0.01 would need"),
    ],
)
def test_oversized_settings_are_refused_quickly_without_allocating(scene, tmp_path, overrides, key) -> None:
    out = tmp_path / "b"
    args = [str(scene), "-o", str(out), "--no-progress", "--no-rrd", "--memory-budget-gb", "8"]
    for o in overrides:
        args += ["--set", o]
    status, err, seconds, peak_mib = _cli_peak(args)
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("Warning:")]
    assert status == 1 and len(lines) == 1 and key in lines[0] and "Traceback" not in err, err
    assert seconds < 60 and peak_mib < 1500, (seconds, peak_mib)
    assert not out.exists()


def test_memory_budget_from_the_environment_and_the_option(scene, tmp_path, monkeypatch) -> None:
    total = machine_memory_bytes()
    assert total is None or total > 0
    monkeypatch.delenv(BUDGET_ENV, raising=False)
    assert memory_budget_bytes() == pytest.approx(0.5 * (total or 8 * 2**30))
    monkeypatch.setenv(BUDGET_ENV, "0.01")
    assert memory_budget_bytes() == pytest.approx(0.01 * 2**30)
    line = _one_line_error(_build(str(scene), "-o", str(tmp_path / "b"), "--no-rrd"))
    assert "reconstruct.voxel_size_m=0.03 would need" in line and BUDGET_ENV in line and "budget 0.01 GiB" in line
    res = _build(str(scene), "-o", str(tmp_path / "b"), "--no-rrd", "--source", "posegraph", "--memory-budget-gb", "4")
    assert res.exit_code == 0, res.output  # the option wins over the variable
    for bad in ("abc", "-1", "nan"):
        monkeypatch.setenv(BUDGET_ENV, bad)
        assert BUDGET_ENV in _one_line_error(_build(str(scene), "-o", str(tmp_path / "c"), "--no-rrd"))
    assert not (tmp_path / "c").exists()


# -- C. clean failures of the build and scene commands ----------------------------------------------


def _bad_outputs(tmp_path: Path) -> list[Path]:
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return [Path("/proc/pomp-no-such-dir"), Path("/sys/pomp-not-writable"), a_file, a_file / "sub"]


def test_unwritable_outputs_give_one_line_errors(scene, tmp_path) -> None:
    for out in _bad_outputs(tmp_path):
        line = _one_line_error(_build(str(scene), "-o", str(out), "--source", "posegraph", "--no-rrd"))
        assert str(out) in line
        assert not out.exists() or out.is_file()
    assert (tmp_path / "a_file").read_text() == "x"


def _read_only(monkeypatch, root: Path) -> None:
    """Every write under `root` fails with EROFS, as on a read-only mount."""
    root = root.resolve()

    def under(p) -> bool:
        try:
            return Path(os.fsdecode(p)).resolve().is_relative_to(root)
        except (TypeError, ValueError):
            return False

    def refuse(p):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(p))

    real_open = builtins.open

    def guarded_open(file, mode="r", *args, **kwargs):
        if isinstance(file, (str, bytes, os.PathLike)) and any(c in mode for c in "wax+") and under(file):
            refuse(file)
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", guarded_open)
    monkeypatch.setattr(io, "open", guarded_open)
    for name in ("replace", "rename", "unlink", "remove", "mkdir", "rmdir", "utime"):
        real = getattr(os, name)

        def guarded(p, *args, _real=real, **kwargs):
            if under(p):
                refuse(p)
            return _real(p, *args, **kwargs)

        monkeypatch.setattr(os, name, guarded)


def test_read_only_output_folder_gives_one_line_error(scene, tmp_path, monkeypatch) -> None:
    parent = tmp_path / "ro"
    parent.mkdir()
    _read_only(monkeypatch, parent)
    line = _one_line_error(_build(str(scene), "-o", str(parent / "b"), "--source", "posegraph", "--no-rrd"))
    assert "Read-only file system" in line
    monkeypatch.undo()
    assert list(parent.iterdir()) == []


def test_rebuild_of_an_up_to_date_read_only_bundle_writes_nothing(scene, tmp_path, monkeypatch) -> None:
    out = tmp_path / "b"
    build_map(scene, out, rrd=False)
    before = _snapshot(out)
    _read_only(monkeypatch, out)
    res = _build(str(scene), "-o", str(out), "--no-rrd")
    monkeypatch.undo()
    assert res.exit_code == 0 and "nothing written" in res.output, res.output
    assert _snapshot(out) == before
    _read_only(monkeypatch, out)
    line = _one_line_error(_build(str(scene), "-o", str(out), "--no-rrd", "--set", "visibility.range_m=[0.3,2.0]"))
    monkeypatch.undo()
    assert "Read-only file system" in line and _snapshot(out) == before


@pytest.mark.parametrize("case", ["touched scene", "bundle from before the scene check"])
def test_rebuild_of_a_read_only_bundle_whose_only_news_are_file_stats(scene, bundle, monkeypatch, case) -> None:
    if case == "touched scene":
        ann = scene / "annotations.json"
        os.utime(ann, ns=(ann.stat().st_atime_ns, ann.stat().st_mtime_ns + 7_000_000_000))
    else:
        m = json.loads((bundle / "manifest.json").read_text())
        del m["scene"]["files"]
        (bundle / "manifest.json").write_text(json.dumps(m))
    before = _snapshot(bundle)
    _read_only(monkeypatch, bundle)
    res = _build(str(scene), "-o", str(bundle), "--source", "posegraph", "--no-rrd")
    monkeypatch.undo()
    assert res.exit_code == 0 and "nothing written" in res.output, res.output
    assert _snapshot(bundle) == before and load_bundle(bundle).scene_warning is None


def _mount_read_only(src: Path, dst: Path) -> bool:
    dst.mkdir()
    ok = subprocess.run(["mount", "--bind", str(src), str(dst)], capture_output=True).returncode == 0
    if ok and subprocess.run(["mount", "-o", "remount,ro,bind", str(dst)], capture_output=True).returncode == 0:
        return True
    if ok:
        subprocess.run(["umount", str(dst)], capture_output=True)
    return False


@pytest.mark.skipif(not shutil.which("mount") or os.geteuid() != 0, reason="needs root and mount for a real read-only bind mount (the EROFS simulation above always runs)")
def test_rebuild_on_a_real_read_only_mount(scene, tmp_path) -> None:
    src = tmp_path / "b"
    build_map(scene, src, source="posegraph", rrd=False)
    ro = tmp_path / "ro"
    if not _mount_read_only(src, ro):
        pytest.skip("this machine refuses bind mounts (the EROFS simulation above always runs)")
    try:
        before = _snapshot(ro)
        res = _build(str(scene), "-o", str(ro), "--source", "posegraph", "--no-rrd")
        assert res.exit_code == 0 and "nothing written" in res.output, res.output
        assert _snapshot(ro) == before
        assert "Read-only file system" in _one_line_error(_build(str(scene), "-o", str(ro), "--source", "posegraph", "--no-rrd", "--force"))
    finally:
        subprocess.run(["umount", str(ro)], capture_output=True)


def test_failure_in_the_first_stage_leaves_no_bundle_folder(scene, tmp_path, monkeypatch) -> None:
    from mapping.posegraph import PoseGraph

    def disk_full(self, path):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(PoseGraph, "save_npz", disk_full)
    out = tmp_path / "new" / "deeper" / "b"
    line = _one_line_error(_build(str(scene), "-o", str(out), "--source", "posegraph", "--no-rrd"))
    assert "No space left on device" in line and "ingest" in line
    assert not (tmp_path / "new").exists() and not _leftovers(tmp_path)


def test_bad_scene_leaves_no_bundle_folder(tmp_path) -> None:
    (tmp_path / "x").mkdir()
    _one_line_error(_build(str(tmp_path / "x"), "-o", str(tmp_path / "b")))
    assert not (tmp_path / "b").exists()


def _make_scene(out: Path, *extra: str):
    return CliRunner().invoke(make_scene_command, [str(out), "--preset", "tiny", "--width", "64", "--height", "36", "--no-progress", *extra], catch_exceptions=False)


def test_make_scene_unwritable_outputs(tmp_path) -> None:
    for out in _bad_outputs(tmp_path):
        line = _one_line_error(_make_scene(out))
        assert str(out) in line
    assert (tmp_path / "a_file").read_text() == "x" and not _leftovers(tmp_path)


@pytest.mark.parametrize("where", ["annotations", "jpeg"])
def test_make_scene_failure_midway_leaves_nothing(tmp_path, monkeypatch, where) -> None:
    import cv2

    import mapping.synthetic.avd_writer as writer

    if where == "annotations":
        def disk_full(path, *args, **kwargs):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

        monkeypatch.setattr(writer, "write_annotations", disk_full)
    else:
        monkeypatch.setattr(cv2, "imwrite", lambda *args, **kwargs: False)  # OpenCV's silent failure
    out = tmp_path / "new" / "scene"
    line = _one_line_error(_make_scene(out))
    assert "cannot write the scene" in line
    assert not (tmp_path / "new").exists() and not _leftovers(tmp_path)


def test_make_scene_clears_the_folder_of_a_killed_writer(tmp_path) -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".scene.partial-{dead.pid}"
    stale.mkdir()
    (stale / "annotations.json").write_text("{half")
    res = _make_scene(tmp_path / "scene")
    assert res.exit_code == 0, res.output
    assert not stale.exists() and not _leftovers(tmp_path)
    load_scene(tmp_path / "scene")


BAD_NAMES = ["../000110000010101.jpg", "/etc/passwd", "jpg_rgb/x.jpg", "a\\b.jpg", "x\x00.jpg", "..", "."]


@pytest.mark.parametrize("bad", BAD_NAMES, ids=["dotdot", "absolute", "slash", "backslash", "nul", "parent", "self"])
def test_image_names_that_escape_the_scene_folder_are_refused(scene, tmp_path, bad) -> None:
    ann = scene / "annotations.json"
    data = json.loads(ann.read_text())
    first = sorted(data)[0]
    data[bad] = data.pop(first)
    for entry in data.values():
        for k, v in entry.items():
            if v == first:
                entry[k] = bad
    ann.write_text(json.dumps(data))
    with pytest.raises(DataError) as exc:
        load_scene(scene)
    msg = str(exc.value)
    assert "\n" not in msg and "annotations.json" in msg and repr(bad) in msg and "escape the scene folder" in msg
    assert repr(bad) in _one_line_error(_build(str(scene), "-o", str(tmp_path / "b"), "--no-rrd"))
    assert not (tmp_path / "b").exists()


def test_image_structs_names_that_escape_are_refused(scene) -> None:
    import scipy.io

    mat = scipy.io.loadmat(str(scene / "image_structs.mat"))
    mat["image_structs"][0, 0]["image_name"] = np.array(["../../x.jpg"])
    scipy.io.savemat(str(scene / "image_structs.mat"), {k: v for k, v in mat.items() if not k.startswith("__")})
    with pytest.raises(DataError, match=r"image_structs.mat: image_structs\[0\] \(\.\./\.\./x\.jpg\): image name contains a '/'"):
        load_scene(scene)


# -- D. kill -9 at seeded points, then rerun -----------------------------------------------------


def _stage_done(manifest: Path, stage: str) -> bool:
    try:
        record = json.loads(manifest.read_text()).get("stages", {}).get(stage)
    except (OSError, ValueError):
        return False
    return isinstance(record, dict) and record.get("status") == "complete"


@pytest.fixture(scope="module")
def reference_bundle(tiny_scene, tmp_path_factory) -> Path:
    """The uninterrupted rgbd build of the session's tiny scene, with build.rrd."""
    out = tmp_path_factory.mktemp("reference") / "b"
    build_map(tiny_scene, out, rrd=True)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("after,seed", [("ingest", 0), ("reconstruct", 1), ("slice", 2), ("visibility", 3)])
def test_kill_9_mid_build_then_rerun_gives_the_uninterrupted_bundle(tiny_scene, reference_bundle, tmp_path, after, seed) -> None:
    out = tmp_path / "b"
    delay = float(np.random.default_rng(seed).uniform(0.0, 0.15))  # a seeded point inside the next stage
    p = subprocess.Popen(
        [sys.executable, "-c", "from pipelines.cli import build_map_command; build_map_command()", str(tiny_scene), "-o", str(out), "--no-progress"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT,
    )
    deadline = time.monotonic() + 120
    while not _stage_done(out / "manifest.json", after) and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(delay)
    p.send_signal(signal.SIGKILL)
    assert p.wait() == -signal.SIGKILL, "the build finished before the kill: the probe tested nothing"
    with pytest.raises(BundleError, match="incomplete"):
        load_bundle(out)
    r = build_map(tiny_scene, out, rrd=True)
    assert not _leftovers(out) and r.bundle.manifest["complete"]
    assert next(s for s in r.stages if s.name == after).skipped  # the work done before the kill is kept
    for f in OUTPUTS:
        assert _sha(out / f) == _sha(reference_bundle / f), f
