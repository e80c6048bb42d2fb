"""Probes of the writes of Open3D and Rerun, and of full disks (issue 25, cases 8, 15, 20).

- Under ``ulimit -f 1100`` Open3D wrote a short ``reconstruction.ply`` and reported success: the
  build said "bundle written" and a rerun "up to date", with a mesh of nothing.
- Under ``ulimit -f 2000`` Rerun's file-writer thread died at ``build.rrd`` and the build hung
  (or ended in a RuntimeError traceback), leaving ``.tmp-PID-build.rrd``.
- A full disk during ``pomp-eval`` gave a chain of three OSErrors, during ``pomp-run`` Rerun's
  "file-writer thread shut down", at the build's rrd stage a RuntimeError.

Each must now be a one-line error, leave no temporary, and the same command must finish the job
once there is room. File-size limits run in child processes (``trap '' XFSZ; ulimit -f N``, so a
write past the limit fails with EFBIG); full disks are small tmpfs mounts (root only)."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from click.testing import CliRunner

from mapping.bundle import load_bundle
from pipelines.cli.build_map import command as build_command
from pipelines.cli.eval import command as eval_command
from pipelines.mapbuild.orchestrator import build_map
from tests.avd_fixtures import starts_by_name
from tests.reliability.hostile import child_env, command_line, leftovers, one_line_error, run_limited, small_tmpfs


@pytest.fixture(scope="module")
def world(tiny_scene, tmp_path_factory):
    """A scene copy with its rgbd bundle and its pose-graph bundle, both without build.rrd."""
    root = tmp_path_factory.mktemp("checked")
    scene = root / "scene"
    shutil.copytree(tiny_scene, scene)
    build_map(scene, root / "rgbd", rrd=False)
    build_map(scene, root / "pg", source="posegraph", rrd=False)
    return {"scene": scene, "rgbd": root / "rgbd", "pg": root / "pg", "target": sorted(starts_by_name(scene))[0]}


def _stage_complete(bundle: Path, stage: str) -> bool:
    import json

    record = json.loads((bundle / "manifest.json").read_text())["stages"].get(stage)
    return isinstance(record, dict) and record.get("status") == "complete"


def test_a_short_ply_write_fails_the_build_and_the_rerun_redoes_it(world, tmp_path) -> None:
    out = tmp_path / "b"
    shutil.copytree(world["rgbd"], out)
    (out / "reconstruction.ply").unlink()  # the reconstruct stage runs again, under the limit
    status, stdout, stderr = run_limited(command_line("pomp-build-map", world["scene"], "-o", out, "--no-rrd", "--no-progress"), 1100, 300)
    line = one_line_error(stdout + stderr, status)
    assert "reconstruct" in line and "short" in line and "file-size limit" in line, line
    assert "bundle written" not in stdout and not leftovers(tmp_path)
    assert not _stage_complete(out, "reconstruct") and not (out / "reconstruction.ply").exists()
    report = build_map(world["scene"], out, rrd=False)  # room again: the same build finishes the job
    assert not next(s for s in report.stages if s.name == "reconstruct").skipped
    assert report.bundle.quality["occlusion_iou"] > 0.5 and load_bundle(out).reconstruction_path.stat().st_size > 1100 * 1024


def test_an_rrd_write_past_a_file_size_limit_fails_at_once_in_one_line(world, tmp_path) -> None:
    out = tmp_path / "b"
    shutil.copytree(world["pg"], out)
    status, stdout, stderr = run_limited(command_line("pomp-build-map", world["scene"], "-o", out, "--source", "posegraph", "--no-progress"), 2000, 120)
    assert status != 124, "the build hung after the rrd write failed"
    line = one_line_error(stdout + stderr, status)
    assert "stage 'rrd' failed" in line and "File too large" in line, line
    assert not leftovers(tmp_path) and not (out / "build.rrd").exists() and not _stage_complete(out, "rrd")
    res = CliRunner().invoke(build_command, [str(world["scene"]), "-o", str(out), "--source", "posegraph", "--no-progress"])
    assert res.exit_code == 0 and (out / "build.rrd").stat().st_size > 2000 * 1024, res.output
    assert load_bundle(out).manifest["complete"]


def test_a_run_rrd_write_past_a_file_size_limit_is_one_line_and_leaves_nothing(world, tmp_path) -> None:
    out = tmp_path / "run"
    argv = command_line("pomp-run", world["pg"], "--target", world["target"], "--max-steps", "5", "--method", "random", "-o", out)
    status, stdout, stderr = run_limited(argv, 100, 120)  # run.rrd is ~180 KiB
    assert status != 124, "pomp-run hung after the rrd write failed"
    line = one_line_error(stdout + stderr, status)
    assert "cannot write the run's files" in line and "File too large" in line, line
    assert not out.exists() and not leftovers(tmp_path)


needs_tmpfs = pytest.mark.skipif(not (shutil.which("mount") and os.geteuid() == 0), reason="needs root to mount a small tmpfs")


def _rows(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if not k.endswith("_seconds")} for r in csv.DictReader(path.read_text().splitlines())]


@needs_tmpfs
def test_a_full_disk_during_pomp_eval_is_one_line_and_the_same_command_resumes(world, tmp_path) -> None:
    args = [str(world["pg"]), "--protocol", "avdb", "--episodes", "3", "--workers", "1", "--methods", "random", "--no-progress", "--no-rrd"]
    with small_tmpfs(tmp_path / "disk", "8k") as disk:
        if disk is None:
            pytest.skip("this machine would not mount a tmpfs")
        res = CliRunner().invoke(eval_command, [*args, "-o", str(disk / "r")])
        line = one_line_error(res.output, res.exit_code)
        assert "No space left on device" in line and "run the same command again" in line, line
        assert not leftovers(disk)
        subprocess.run(["mount", "-o", "remount,size=1m", str(disk)], check=True)
        res = CliRunner().invoke(eval_command, [*args, "-o", str(disk / "r")])
        assert res.exit_code == 0, res.output
        res = CliRunner().invoke(eval_command, [*args, "-o", str(tmp_path / "ref")])
        assert res.exit_code == 0, res.output
        assert _rows(disk / "r" / "episodes.csv") == _rows(tmp_path / "ref" / "episodes.csv")


@needs_tmpfs
@pytest.mark.parametrize("command", ["pomp-run", "pomp-build-map"])
def test_a_full_disk_during_pomp_run_or_the_rrd_stage_is_one_line(world, tmp_path, command) -> None:
    with small_tmpfs(tmp_path / "disk", "512k") as disk:
        if disk is None:
            pytest.skip("this machine would not mount a tmpfs")
        if command == "pomp-run":
            out = disk / "run"
            argv = command_line("pomp-run", world["pg"], "--target", world["target"], "--max-steps", "5", "--method", "random", "-o", out)
            with open(disk / "filler", "wb") as fh:  # leaves ~110 KiB: less than run.rrd's ~180 KiB
                fh.write(bytes(400 * 1024))
        else:
            out = disk / "b"
            shutil.copytree(world["pg"], out)  # ~30 KiB; build.rrd needs ~2 MiB
            argv = command_line("pomp-build-map", world["scene"], "-o", out, "--source", "posegraph", "--no-progress")
        p = subprocess.run(argv, capture_output=True, text=True, timeout=180, env=child_env())
        line = one_line_error(p.stdout + p.stderr, p.returncode)
        assert "No space left on device" in line, line
        assert not leftovers(disk)
        if command == "pomp-run":
            assert not out.exists()
        else:
            assert not (out / "build.rrd").exists() and _stage_complete(out, "visibility") and not _stage_complete(out, "rrd")
