"""Probes of resource abuse and of smaller faults (issue 25, cases 13, 16 and part of 22): a
TorchScript model returning 2·10⁷ boxes a frame (once a 640 MB cache file a frame and an empty run
folder); ``pomp-make-scene --sensor kinect --resolution 4096x4096`` (once 9.9 GB, then a failure
inside Open3D); ``pomp-run`` killed by SIGTERM (once a partial run.rrd without episode.json); a
killed run's ``.tmp-PID-run.rrd`` (never cleaned); ``episodes.csv`` that is a directory; a bad
``POMP_CACHE_DIR`` (once blamed on the run folder)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipelines.cli.eval import command as eval_command
from pipelines.cli.make_scene import command as make_scene_command
from pipelines.cli.run import command as run_command
from tests.avd_fixtures import starts_by_name
from tests.reliability.hostile import ROOT, Hung, child_env, cli_error, cli_ok, command_line, deadline, leftovers, memory_guard

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.*deprecated:DeprecationWarning")
RUN_FILES = {"episode.json", "metrics.json", "trajectory.png", "run.rrd"}


@pytest.fixture(scope="module")
def world(tiny_scene, tmp_path_factory):
    """A scene copy, its pose-graph bundle and a target."""
    from pipelines.mapbuild.orchestrator import build_map

    root = tmp_path_factory.mktemp("resources")
    scene = root / "scene"
    shutil.copytree(tiny_scene, scene)
    build_map(scene, root / "bundle", source="posegraph", rrd=False)
    return {"scene": scene, "bundle": root / "bundle", "target": sorted(starts_by_name(scene))[0]}


def _model(path: Path, n_boxes: int) -> Path:
    import torch

    class Many(torch.nn.Module):
        def __init__(self, n: int) -> None:
            super().__init__()
            self.n = n

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            # A view of one row: 2e7 boxes without 2e7 boxes' memory (the model is not the probe).
            return torch.tensor([[1.0, 1.0, 9.0, 9.0, 5.0, 0.9]]).expand(self.n, 6)

    torch.jit.script(Many(n_boxes)).save(str(path))
    return path


# -- case 13 -------------------------------------------------------------------------------------


def test_a_model_returning_20_million_boxes_a_frame_is_refused(world, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("POMP_CACHE_DIR", str(tmp_path / "cache"))
    model = _model(tmp_path / "many.pt", 20_000_000)
    out = tmp_path / "run"
    with deadline(120), memory_guard(2 << 30):  # the fixed code converts nothing: 2 GiB is plenty
        line = cli_error(run_command, [world["bundle"], "--target", world["target"], "--max-steps", "5", "--no-rrd",
                                       "--detector", f"torchscript:{model},device=cpu", "-o", out])
    assert "20000000 boxes" in line and "10000" in line, line
    assert not out.exists()
    cached = [p for p in (tmp_path / "cache").rglob("*") if p.is_file()] if (tmp_path / "cache").exists() else []
    assert all(p.stat().st_size < 1 << 20 for p in cached), cached


def test_a_model_within_the_cap_runs(world, tmp_path, monkeypatch) -> None:
    from pipelines.episode.detectors.torchscript import MAX_BOXES_PER_FRAME

    monkeypatch.setenv("POMP_CACHE_DIR", str(tmp_path / "cache"))
    model = _model(tmp_path / "ok.pt", MAX_BOXES_PER_FRAME)
    cli_ok(run_command, [world["bundle"], "--target", world["target"], "--max-steps", "2", "--method", "random", "--no-rrd",
                         "--detector", f"torchscript:{model},device=cpu", "-o", tmp_path / "run"])


# -- case 16 -------------------------------------------------------------------------------------


def test_make_scene_estimates_its_memory_before_rendering(tmp_path, monkeypatch) -> None:
    from mapping.memory import GIB, render_estimate

    monkeypatch.setenv("POMP_MEMORY_BUDGET_GB", "8")
    out = tmp_path / "scene"
    t0 = time.monotonic()
    with deadline(60), memory_guard(2 << 30):  # the old code grew to 9.9 GB: stop it early if it renders
        line = cli_error(make_scene_command, [out, "--preset", "tiny", "--sensor", "kinect", "--resolution", "4096x4096", "--no-progress"])
    assert "--resolution=4096x4096 would need" in line and "GiB of render buffers (budget 8 GiB)" in line and "POMP_MEMORY_BUDGET_GB" in line, line
    assert time.monotonic() - t0 < 60 and not out.exists() and not leftovers(tmp_path)
    assert render_estimate(1920, 1080, 12).bytes < 8 * GIB  # AVD's own size fits the same budget


# -- case 22 -------------------------------------------------------------------------------------


def _start_run(world, out: Path, *extra: str) -> subprocess.Popen:
    argv = command_line("pomp-run", world["bundle"], "--target", world["target"], "-o", out, *extra)
    return subprocess.Popen(argv, cwd=ROOT, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_for(path: Path, proc: subprocess.Popen, seconds: float = 120) -> None:
    t_end = time.monotonic() + seconds
    while not path.exists() and proc.poll() is None and time.monotonic() < t_end:
        time.sleep(0.002)


@pytest.mark.parametrize("delay_s", sorted(np.random.default_rng(22).uniform(0.0, 1.5, size=3).round(3)))
def test_sigterm_of_pomp_run_leaves_all_of_a_run_or_nothing(world, tmp_path, delay_s) -> None:
    out = tmp_path / "run"
    proc = _start_run(world, out, "--max-steps", "40")
    _wait_for(out, proc)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGTERM)
    text = proc.communicate(timeout=120)[0]
    assert "Traceback" not in text, text
    assert not leftovers(tmp_path), leftovers(tmp_path)
    if out.exists():  # the run finished before the signal, or was put in place whole
        assert {p.name for p in out.iterdir()} == RUN_FILES, sorted(p.name for p in out.iterdir())


def test_a_killed_runs_temporaries_are_cleared_by_the_rerun(world, tmp_path) -> None:
    out = tmp_path / "run"
    args = [world["bundle"], "--target", world["target"], "--max-steps", "5", "--method", "pomp-online", "-o", out]
    proc = _start_run(world, out, "--max-steps", "60", "--method", "pomp-online")
    _wait_for(out, proc)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    out.mkdir(exist_ok=True)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = out / f".tmp-{dead.pid}-run.rrd"  # what a killed run of an earlier version left
    stale.write_bytes(b"\0" * 4096)
    cli_ok(run_command, args)
    assert not stale.exists() and not leftovers(tmp_path)
    assert {p.name for p in out.iterdir()} == RUN_FILES


@pytest.mark.parametrize("kind", ["directory", "fifo"])
def test_episodes_csv_that_is_no_file_is_one_line(world, tmp_path, kind) -> None:
    out = tmp_path / "report"
    args = [world["bundle"], "--protocol", "avdb", "--episodes", "1", "--workers", "1", "--methods", "random", "--no-progress", "--no-rrd", "-o", out]
    cli_ok(eval_command, args)
    (out / "episodes.csv").unlink()
    if kind == "directory":
        (out / "episodes.csv").mkdir()
    else:
        os.mkfifo(out / "episodes.csv")
    try:
        with deadline(60):
            line = cli_error(eval_command, args)
    except Hung:
        pytest.fail("pomp-eval hung on a FIFO episodes.csv")
    assert "episodes.csv" in line and "not a regular file" in line, line


def test_a_bad_cache_dir_is_reported_as_the_cache(world, tmp_path, monkeypatch) -> None:
    from tests.pipelines.test_detectors import _scripted_model

    not_a_folder = tmp_path / "cache-file"
    not_a_folder.write_text("x")
    monkeypatch.setenv("POMP_CACHE_DIR", str(not_a_folder))
    model = _scripted_model(tmp_path / "m.pt")
    line = cli_error(run_command, [world["bundle"], "--target", world["target"], "--max-steps", "2", "--method", "random", "--no-rrd",
                                   "--detector", f"torchscript:{model},device=cpu", "-o", tmp_path / "run"])
    assert "detections cache" in line and "POMP_CACHE_DIR" in line and str(not_a_folder) in line and "run" not in line.split(":")[0], line
    assert not (tmp_path / "run").exists()
