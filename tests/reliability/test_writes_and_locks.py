"""Probes of where the writing commands write (issue 25, cases 9, 10, 11, 12, 19): ``-o`` into a
scene folder, a bundle (``pomp-eval --restart`` once overwrote its config.json), ``jpg_rgb/`` or
another command's folder; ``-o ''``; names from data files that would lead the default run folder
out of the working directory; two writers of one folder at once; a 300-character path component.
Every probe ends in a one-line error with nothing changed, or in a correct result."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from mapping.bundle import load_bundle
from pipelines.cli.build_map import command as build_command
from pipelines.cli.eval import command as eval_command
from pipelines.cli.make_scene import command as make_scene_command
from pipelines.cli.run import command as run_command
from tests.avd_fixtures import starts_by_name
from tests.reliability.hostile import ROOT, child_env, cli_error, cli_ok, command_line, leftovers


def _tree(d: Path) -> dict[str, tuple[int, int]]:
    """(size, mtime_ns) of everything under `d`, and of `d` itself."""
    out = {".": (0, d.stat().st_mtime_ns)}
    for p in sorted(d.rglob("*")):
        st = p.lstat()
        out[str(p.relative_to(d))] = (st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture(scope="module")
def world(tiny_scene, tmp_path_factory):
    """A scene copy, its pose-graph bundle, a finished run folder, a finished report folder, a target."""
    from pipelines.mapbuild.orchestrator import build_map

    root = tmp_path_factory.mktemp("writes")
    scene = root / "scene"
    shutil.copytree(tiny_scene, scene)
    build_map(scene, root / "bundle", source="posegraph", rrd=False)
    target = sorted(starts_by_name(scene))[0]
    cli_ok(run_command, [root / "bundle", "--target", target, "--max-steps", "5", "--method", "random", "--no-rrd", "-o", root / "run"])
    cli_ok(eval_command, _eval_args(root / "bundle", root / "report"))
    return {"scene": scene, "bundle": root / "bundle", "run": root / "run", "report": root / "report", "target": target}


def _eval_args(bundle: Path, out: Path | str, *extra: str) -> list:
    return [bundle, "--protocol", "avdb", "--episodes", "1", "--workers", "1", "--methods", "random", "--no-progress", "--no-rrd", "-o", out, *extra]


def _run_args(world, out: Path | str, *extra: str) -> list:
    return [world["bundle"], "--target", world["target"], "--max-steps", "5", "--method", "random", "--no-rrd", "-o", out, *extra]


# -- case 9: pomp-eval -o BUNDLE --restart --------------------------------------------------------


def test_pomp_eval_into_a_bundle_is_refused_even_with_restart(world) -> None:
    bundle = world["bundle"]
    before = _tree(bundle)
    config = (bundle / "config.json").read_bytes()
    for extra in ((), ("--restart",)):
        line = cli_error(eval_command, _eval_args(bundle, bundle, *extra))
        assert "is a map bundle" in line and str(bundle) in line, line
    assert (bundle / "config.json").read_bytes() == config and _tree(bundle) == before
    assert load_bundle(bundle).pose_graph.n_poses > 0


# -- case 12: -o must be a new or own folder ------------------------------------------------------

TARGETS = {
    "scene folder": lambda w: w["scene"],
    "jpg_rgb": lambda w: w["scene"] / "jpg_rgb",
    "AVDB": lambda w: w["scene"] / "AVDB",
    "bundle": lambda w: w["bundle"],
    "new folder inside a bundle": lambda w: w["bundle"] / "new",
}


@pytest.mark.parametrize("what", sorted(TARGETS))
@pytest.mark.parametrize("command", ["pomp-run", "pomp-eval"])
def test_an_output_folder_of_something_else_is_refused(world, command, what) -> None:
    out = TARGETS[what](world)
    watched = world["scene"] if "bundle" not in what else world["bundle"]
    before = _tree(watched)
    if command == "pomp-run":
        line = cli_error(run_command, _run_args(world, out))
    else:
        line = cli_error(eval_command, _eval_args(world["bundle"], out, "--restart"))
    assert str(out) in line and ("is a" in line or "lies inside" in line), line
    assert _tree(watched) == before
    if what == "new folder inside a bundle":
        assert not out.exists()


@pytest.mark.parametrize("inside", ["jpg_rgb", "bundle"])
def test_a_bundle_inside_a_scene_or_a_bundle_is_refused(world, inside) -> None:
    parent = world["scene"] / "jpg_rgb" if inside == "jpg_rgb" else world["bundle"]
    before = _tree(parent)
    line = cli_error(build_command, [world["scene"], "-o", parent / "new", "--source", "posegraph", "--no-rrd", "--no-progress"])
    assert "lies inside" in line and str(parent / "new") in line, line
    assert _tree(parent) == before


@pytest.mark.parametrize("command", ["pomp-run", "pomp-eval"])
def test_another_commands_folder_or_unrelated_files_are_refused(world, tmp_path, command) -> None:
    other = world["report"] if command == "pomp-run" else world["run"]
    unrelated = tmp_path / "documents"
    unrelated.mkdir()
    (unrelated / "notes.txt").write_text("mine")
    for out, says in ((other, "is a pomp-"), (unrelated, "holds files that are not")):
        before = _tree(out)
        args = _run_args(world, out, "--force") if command == "pomp-run" else _eval_args(world["bundle"], out, "--restart")
        line = cli_error(run_command if command == "pomp-run" else eval_command, args)
        assert says in line and str(out) in line, line
        assert _tree(out) == before


@pytest.mark.parametrize("command", ["pomp-run", "pomp-eval"])
def test_an_empty_output_path_is_refused(world, tmp_path, monkeypatch, command) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    args = _run_args(world, "") if command == "pomp-run" else _eval_args(world["bundle"], "")
    res = CliRunner().invoke(run_command if command == "pomp-run" else eval_command, [str(a) for a in args])
    assert res.exit_code == 2 and "empty path names the current folder" in res.output, res.output
    assert list(cwd.iterdir()) == []


def test_own_folders_are_still_accepted(world) -> None:
    cli_ok(run_command, _run_args(world, world["run"]))  # the same run again
    cli_ok(eval_command, _eval_args(world["bundle"], world["report"]))  # resumed


# -- case 11: names from data files ---------------------------------------------------------------


def _rename_instance(scene: Path, old: str, new: str) -> None:
    """Rename an instance in instance_id_map.txt (``name id``) and present_instance_names.txt."""
    for name in ("instance_id_map.txt", "present_instance_names.txt"):
        p = scene / name
        lines = []
        for ln in p.read_text().splitlines():
            parts = ln.split()
            lines.append(" ".join([new, *parts[1:]] if parts[:1] == [old] else parts))
        p.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("source", ["instance name", "scene name in the manifest"])
def test_names_from_data_files_never_lead_the_run_folder_out(world, tmp_path, monkeypatch, source) -> None:
    from pipelines.mapbuild.orchestrator import build_map

    scene = tmp_path / "scene"
    shutil.copytree(world["scene"], scene)
    target = world["target"]
    if source == "instance name":
        target = "../../../../../../../../../.." + str(tmp_path / "ESCAPED")
        _rename_instance(scene, world["target"], target)
    build_map(scene, tmp_path / "bundle", source="posegraph", rrd=False)
    if source != "instance name":
        m = json.loads((tmp_path / "bundle" / "manifest.json").read_text())
        m["scene"]["name"] = str(tmp_path / "ESCAPED")
        (tmp_path / "bundle" / "manifest.json").write_text(json.dumps(m))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    res = CliRunner().invoke(run_command, [str(tmp_path / "bundle"), "--target", target, "--max-steps", "5", "--method", "random", "--no-rrd"])
    assert res.exit_code == 0, res.output
    assert not [p for p in tmp_path.rglob("*ESCAPED*") if not p.resolve().is_relative_to(work / "runs")]
    (run,) = (work / "runs").iterdir()
    assert (run / "episode.json").is_file() and "/" not in run.name and not run.name.startswith(".")


# -- case 10: one writer per folder ---------------------------------------------------------------


def _locked_error(folder: Path, command, args: list) -> str:
    from common.locks import FolderLock

    with FolderLock(folder, "test"):  # as a running writer holds it
        t0 = time.monotonic()
        line = cli_error(command, args)
        assert time.monotonic() - t0 < 30
    return line


@pytest.mark.parametrize("command", ["pomp-run", "pomp-eval", "pomp-build-map", "pomp-make-scene"])
def test_a_second_writer_of_a_folder_fails_at_once(world, tmp_path, command) -> None:
    if command == "pomp-run":
        out = tmp_path / "run"
        shutil.copytree(world["run"], out)
        cmd, args = run_command, _run_args(world, out)
    elif command == "pomp-eval":
        out = tmp_path / "report"
        shutil.copytree(world["report"], out)
        cmd, args = eval_command, _eval_args(world["bundle"], out)
    elif command == "pomp-build-map":
        out = tmp_path / "bundle"
        shutil.copytree(world["bundle"], out)
        cmd, args = build_command, [world["scene"], "-o", out, "--source", "posegraph", "--no-rrd", "--no-progress"]
    else:
        out = tmp_path / "scene"
        out.mkdir()
        cmd, args = make_scene_command, [out, "--preset", "tiny", "--width", "64", "--height", "36", "--no-progress", "--force"]
    before = _tree(out)
    line = _locked_error(out, cmd, args)
    assert f"another {command} (pid {os.getpid()}) is running" in line and str(out) in line, line
    assert _tree(out) == before and not leftovers(tmp_path)
    cli_ok(cmd, args)  # free again


def test_two_pomp_runs_into_one_folder_the_second_fails_and_the_first_finishes(world, tmp_path) -> None:
    from common.locks import lock_holder

    out = tmp_path / "run"
    argv = command_line("pomp-run", *_run_args(world, out))
    first = subprocess.Popen(argv, cwd=ROOT, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        while first.poll() is None and time.monotonic() < deadline and (not out.is_dir() or lock_holder(out) != first.pid):
            time.sleep(0.002)
        assert first.poll() is None and lock_holder(out) == first.pid, "the first run never held the folder's lock"
        first.send_signal(signal.SIGSTOP)  # it holds the lock while frozen
        assert lock_holder(out) == first.pid, "the first run let go of the lock just before it was frozen: rerun"
        line = cli_error(run_command, _run_args(world, out))
        assert f"another pomp-run (pid {first.pid}) is running" in line, line
    finally:
        first.send_signal(signal.SIGCONT)
    text = first.communicate(timeout=120)[0]
    assert first.returncode == 0, text
    assert {p.name for p in out.iterdir()} == {"episode.json", "metrics.json", "trajectory.png"}


# -- case 19: a path component of 300 characters --------------------------------------------------


@pytest.mark.parametrize("parent", ["existing", "new"])
@pytest.mark.parametrize("command", ["pomp-run", "pomp-eval", "pomp-build-map", "pomp-make-scene"])
def test_a_300_character_name_is_a_one_line_error(world, tmp_path, command, parent) -> None:
    (tmp_path / "existing").mkdir()
    out = tmp_path / parent / ("x" * 300)
    args = {
        "pomp-run": (run_command, _run_args(world, out)),
        "pomp-eval": (eval_command, _eval_args(world["bundle"], out)),
        "pomp-build-map": (build_command, [world["scene"], "-o", out, "--source", "posegraph", "--no-rrd", "--no-progress"]),
        "pomp-make-scene": (make_scene_command, [out, "--preset", "tiny", "--width", "64", "--height", "36", "--no-progress"]),
    }[command]
    line = cli_error(*args)
    assert "File name too long" in line or (parent == "new" and "No such file" in line), line
    assert not (tmp_path / "new").exists() and list((tmp_path / "existing").iterdir()) == [] and not leftovers(tmp_path)
