"""pomp-build-map: an AVD scene (real or synthetic) → the map bundle planning and docking read."""

from __future__ import annotations

from pathlib import Path

import click

from pipelines.cli.errors import one_line_errors
from pipelines.cli.paths import OutputPath
from pipelines.cli.settings import ConfigCommand, print_config, show_config_options


@click.command(
    cls=ConfigCommand,
    help="Turn the AVD scene SCENE_DIR into a map bundle: refine (the camera poses, against the depth frames), "
    "ingest, reconstruct (TSDF), slice, visibility, "
    "quality (synthetic scenes) and build.rrd. Unchanged stages are skipped on a rerun; an up-to-date bundle is "
    "not written to (a read-only one works). A folder holding another scene's bundle is refused without --force."
)
@click.argument("scene_dir", type=click.Path(path_type=Path))
@click.option("-o", "--out", "bundle_dir", type=OutputPath(), default=None, help="Bundle directory. Default: bundles/<scene name> under the current directory.")
@click.option("--config", "config_file", type=click.Path(path_type=Path), default=None, help="TOML file overriding any subset of the config keys.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Setting override GROUP.KEY=VALUE (repeatable), e.g. slice.cell_size_m=0.05; --show-config lists them all.")
@click.option("--source", type=click.Choice(["auto", "rgbd", "posegraph"]), default="auto", show_default=True, help="auto: rgbd when the scene has depth images, else posegraph.")
@click.option("--force", is_flag=True, help="Rebuild every stage (also overwrites a bundle of another schema version or another scene).")
@click.option("--no-rrd", is_flag=True, help="Do not write build.rrd.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.option(
    "--memory-budget-gb", type=float, default=None, metavar="GIB",
    help="Memory the build may plan to use, GiB; a setting whose estimate exceeds it is refused before anything is "
    "allocated. Default: $POMP_MEMORY_BUDGET_GB, else half the machine's memory.",
)
@show_config_options
@one_line_errors
def command(
    scene_dir: Path, bundle_dir: Path | None, config_file: Path | None, overrides: tuple[str, ...], source: str, force: bool,
    no_rrd: bool, no_progress: bool, memory_budget_gb: float | None, show_config: bool, as_json: bool,
) -> None:
    from mapping.build_config import load_build_config
    from pipelines.mapbuild.orchestrator import build_map

    config = load_build_config(config_file, overrides)
    if show_config:
        return print_config(config, as_json)
    if scene_dir is None:
        raise click.UsageError("SCENE_DIR is required")
    report = build_map(
        scene_dir, bundle_dir, config, source=source, force=force, rrd=not no_rrd, progress=not no_progress, memory_budget_gib=memory_budget_gb
    )
    for w in report.warnings:
        click.echo(f"Warning: {w}", err=True)
    click.echo(report.table())
    q = report.bundle.quality
    if q:
        click.echo(
            f"quality vs ground truth: occlusion IoU {q['occlusion_iou']:.3f}, candidate precision {q['candidate_precision']:.3f} "
            f"recall {q['candidate_recall']:.3f}, visibility F1 {q['visibility_f1']:.3f}"
        )
    if not report.written:
        click.echo(f"bundle ({report.bundle.source}) up to date in {report.bundle.path} (nothing written)")
    elif all(s.skipped for s in report.stages):
        click.echo(f"bundle ({report.bundle.source}) up to date in {report.bundle.path} (manifest refreshed)")
    else:
        click.echo(f"bundle ({report.bundle.source}) written to {report.bundle.path}")
