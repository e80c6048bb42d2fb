"""pomp-make-scene: write a synthetic scene in AVD's exact on-disk format (see `mapping.synthetic`)."""

from __future__ import annotations

import re
from pathlib import Path

import click

from pipelines.cli.errors import one_line_errors
from pipelines.cli.paths import OutputPath


def parse_resolution(ctx: click.Context | None, param: click.Parameter | None, text: str | None) -> tuple[int, int] | None:
    """``--resolution``'s callback: ``"WxH"`` → (W, H) pixels (None stays None); a `click.BadParameter` otherwise."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise click.BadParameter(f"{text!r} is not WIDTHxHEIGHT (e.g. 1920x1080)", param_hint="--resolution")
    w, h = int(m.group(1)), int(m.group(2))
    if not (16 <= w <= 4096 and 9 <= h <= 4096):
        raise click.BadParameter(f"{w}x{h} is out of range (16..4096 x 9..4096)", param_hint="--resolution")
    return w, h


@click.command(name="pomp-make-scene")
@click.argument("out", type=OutputPath())  # a file there is our one-line error
@click.option("--preset", type=click.Choice(["tiny", "easy", "medium", "hard"]), default="easy", show_default=True,
              help="Apartment: tiny (test kitchenette), easy (kitchen), medium (living room + open kitchen), hard (living room, half-open kitchen, dining area).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of every random choice; same seed, same files.")
@click.option("--sensor", type=click.Choice(["ideal", "kinect"]), default="ideal", show_default=True,
              help="ideal: mild depth noise, exact poses. kinect: Kinect v2 depth (holes at edges, on dark/glossy/transparent surfaces, out of range, no depth at the side strips; flying pixels; noise) and COLMAP-like pose errors in image_structs.mat (ground_truth/ keeps the exact poses).")
@click.option("--resolution", metavar="WxH", default=None, callback=parse_resolution, help="Image size, e.g. 1920x1080 (AVD's); overrides --width/--height.")
@click.option("--width", type=click.IntRange(16, 4096), default=320, show_default=True, help="Image width, pixels.")
@click.option("--height", type=click.IntRange(9, 4096), default=180, show_default=True, help="Image height, pixels (16:9 like AVD).")
@click.option("--force", is_flag=True, help="Replace OUT if it exists and is not empty.")
@click.option("--progress/--no-progress", default=True, show_default=True, help="Show a progress bar while rendering.")
@one_line_errors
def command(out: Path, preset: str, seed: int, sensor: str, resolution: tuple[int, int] | None, width: int, height: int, force: bool, progress: bool) -> None:
    """Generate a synthetic AVD scene into OUT (written beside it, then renamed into place)."""
    from mapping.synthetic import make_scene

    if resolution is not None:
        width, height = resolution
    summary = make_scene(out, preset, seed, width, height, force=force, progress=progress, sensor=sensor)
    click.echo(f"scene written to {summary.out_dir}")
    click.echo(f"{summary.line()} ({width}x{height}, sensor {sensor})")


if __name__ == "__main__":  # pragma: no cover
    command()
