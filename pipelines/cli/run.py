"""pomp-run: one active-search episode over a map bundle, written to a run directory."""

from __future__ import annotations

import contextlib
import signal
import threading
from pathlib import Path
from typing import Iterator

import click
import numpy as np

from common.errors import PompError
from pipelines.cli.errors import one_line_errors
from pipelines.cli.paths import OutputPath
from pipelines.cli.settings import ConfigCommand, MethodChoice, echo_notices, print_config, show_config_options


def default_start(bundle_dir: str, target: str, seed: int) -> str:
    """A seeded start image: one of AVD's initial positions for the target when the scene has
    them (``AVDB/AOS_initial_positions.json``), else an image whose frame does not show the target."""
    from pipelines.avdb.files import scene_benchmark_files
    from pipelines.episode.context import bundle_and_scene
    from pipelines.episode.targets import resolve_target

    _, scene = bundle_and_scene(bundle_dir)
    ids = resolve_target(target, scene)
    rng = np.random.default_rng(seed)
    initial = scene_benchmark_files(scene).initial_positions or {}
    names = sorted({n for iid, starts in initial.items() if iid in ids for n in starts})
    if names:
        return names[int(rng.integers(len(names)))]
    names = [im.name for im in scene.images if not any(b.instance_id in ids for b in im.boxes)]
    if not names:
        raise PompError(f"{scene.root}: every image shows {target!r}; pass --start")
    return names[int(rng.integers(len(names)))]


def default_run_dir(scene_name: str, target: str, method: str, seed: int) -> Path:
    """``runs/<scene>-<target>-<method>-s<seed>``, each part made one harmless path component
    (`common.output_dir.safe_component`): the scene name comes from the bundle's manifest and the
    target from the scene's instance names, data files a hostile user may have written."""
    from common.output_dir import safe_component

    return Path("runs") / "-".join([safe_component(scene_name), safe_component(target), safe_component(method), f"s{int(seed)}"])


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While active, SIGTERM raises KeyboardInterrupt as SIGINT does, so the run's temporaries and
    the folder it created are removed (click ends with "Aborted!", exit 1) instead of the process
    dying with half its files written. An ignored SIGTERM stays ignored."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) in (signal.SIG_IGN, None):
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt("SIGTERM")

    signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@click.command(cls=ConfigCommand, help="Search a scene for TARGET with POMCP over BUNDLE, then dock in front of it.")
@click.argument("bundle", type=click.Path(path_type=Path))
@click.option("--target", required=True, help="AVD instance name, or an EAT equivalence-group name.")
@click.option("--start", "start_image", help="Start image name. Default: a seeded AVDB initial position.")
@click.option("--method", type=MethodChoice(), default="pomp", show_default=True, help="A registered method: random, partial-pomp, pomp, pomp-online, a plug-in's, or an outside policy pkg.module:factory.")
@click.option("--detector", default="gt", show_default=True, help="gt | noisy:miss=R,fp=Q,seed=S[,model=counts|per-box] | file:PATH[,model=M.json] | torchscript:PATH[,model=M.json] (M.json: a detector model from pomp-data calibrate-detector)")
@click.option("--max-steps", type=click.IntRange(min=1, max=100_000), default=100, show_default=True, help="Move budget.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of every random draw (>= 0).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Setting override GROUP.KEY=VALUE (repeatable): planner.KEY (e.g. planner.search.n_simulations=2048), "
              "docking.KEY (e.g. docking.replan_min_shift_m=0.5), success_rule.KEY (e.g. success_rule.max_centre_offset=0.5); "
              "--show-config lists them all.")
@click.option("-o", "--out", "run_dir", type=OutputPath(), help="Run directory: a new, empty or run folder. Default: runs/<scene>-<target>-<method>-s<seed>.")
@click.option("--no-rrd", is_flag=True, help="Do not write run.rrd (and remove an earlier one, which would show another episode).")
@click.option("--force", is_flag=True, help="Overwrite a run directory that holds another run.")
@show_config_options
@one_line_errors
def command(bundle, target, start_image, method, detector, max_steps, seed, overrides, run_dir, no_rrd, force, show_config, as_json) -> None:
    from mapping.bundle import load_bundle
    from pipelines.episode.runner import run_episode
    from pipelines.episode.settings import parse_episode_settings
    from pipelines.episode.spec import EpisodeSpec

    settings, notices = parse_episode_settings(overrides)
    echo_notices(notices)
    if show_config:
        return print_config(settings, as_json)
    if bundle is None or target is None:
        raise click.UsageError("BUNDLE and --target are required")
    loaded = load_bundle(bundle)
    start_image = start_image or default_start(str(bundle), target, seed)
    try:
        loaded.pose_graph.index_of(start_image)
    except KeyError:
        raise PompError(f"{bundle}: start image {start_image!r} is not a pose of this bundle") from None
    spec = EpisodeSpec(str(Path(bundle).resolve()), target, start_image, method, detector, max_steps, seed, settings)
    run_dir = run_dir or default_run_dir(loaded.scene_name or Path(bundle).name, target, method, seed)
    with sigterm_as_interrupt():
        result = run_episode(spec, run_dir, rrd=not no_rrd, overwrite=force)
    m = result.metrics
    verdict = "success" if m.success else "failure"
    click.echo(
        f"{verdict}: {m.path_length} moves (shortest {m.shortest_path_length}, spl {m.spl_ratio:.2f}), "
        f"detected at step {m.detected_at_step}, {m.planning_step_seconds * 1000:.1f} ms planning/step"
    )
    click.echo(f"run directory: {run_dir} (episode.json, metrics.json, trajectory.png)")
    if not no_rrd:
        click.echo(f"recording: {run_dir / 'run.rrd'}")
