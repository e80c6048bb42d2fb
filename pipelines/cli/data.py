"""pomp-data: look at AVD scenes, check downloads, score AOS paths, calibrate detectors."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click

from mapping.avd import load_scene
from mapping.datasets import default_avd_root, summarize_scene, verify_download
from pipelines.cli.errors import one_line_errors


@click.group(help="Inspect AVD scene folders (real or synthetic), verify an AVD download, score AOS paths, calibrate a detector.")
def command() -> None:
    pass


@command.command(help="Summarise one scene folder: images, positions, step length, depth, boxes, instances.")
@click.argument("scene_dir", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@one_line_errors
def inspect(scene_dir: Path, as_json: bool) -> None:
    summary = summarize_scene(load_scene(scene_dir))
    if as_json:
        click.echo(json.dumps(summary))
        return
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        if key == "instances":
            value = f"{len(value)}: " + ", ".join(value)
        click.echo(f"{key:<{width}}  {value}")


@command.command(help="Check a full AVD download (ROOT holds one folder per scan) against data_manifests/.")
@click.argument("root", type=click.Path(path_type=Path), required=False)
@click.option("--scene", "scenes", multiple=True, help="Check only these scenes (repeatable). Default: all scans.")
@click.option("--no-images", is_flag=True, help="Skip the per-image RGB/depth file check.")
@one_line_errors
def verify(root: Path | None, scenes: tuple[str, ...], no_images: bool) -> None:
    root = root or default_avd_root()
    report = verify_download(root, list(scenes) or None, check_images=not no_images)
    click.echo(f"{root}: {len(report.scenes_found)} scenes found, {len(report.scenes_missing)} missing")
    for problem in report.problems:
        click.echo(f"  missing or wrong: {problem}")
    for name in report.scenes_found:
        click.echo(f"  {name}: {benchmark_files_status(root / name)}")
    if not report.ok:
        raise click.ClickException(f"{len(report.problems)} problems in the AVD download at {root}")
    click.echo("download complete")


def benchmark_files_status(scene_dir: Path) -> str:
    """One line: which of AVD's AVDB files a scene has, and whether they are valid."""
    from common.errors import PompError
    from pipelines.avdb.files import FILES, benchmark_path, scene_benchmark_files

    present = [f for f in FILES if os.path.lexists(benchmark_path(scene_dir, f))]  # a FIFO there is invalid, not absent
    if not present:
        return "no AVDB/ benchmark files (success set from the derived rule, avdb starts sampled)"
    try:
        scene_benchmark_files(load_scene(scene_dir))
    except PompError as exc:
        return f"AVDB/ invalid: {str(exc).splitlines()[0]}"
    missing = [f for f in FILES if f not in present]
    return "AVDB/ valid: " + ", ".join(present) + (f" (missing: {', '.join(missing)})" if missing else "")


@command.command("score-aos", help="Score PATHS_JSON, paths in AVD's AOS model-output format ({scene: {instance id: {start image: "
                 "[action ids]}}}, 0 forward, 1 backward, 2 rotate_cw, 3 rotate_ccw), against the AVDB/ files of the SCENE_DIRs, by the "
                 "rules of AVD's evaluator: SR, APL, ASPPL and its closest-destination variant, pooled over the scenes and per scene.")
@click.argument("paths_json", type=click.Path(path_type=Path))
@click.argument("scene_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@one_line_errors
def score_aos_command(paths_json: Path, scene_dirs: tuple[Path, ...], as_json: bool) -> None:
    from pipelines.avdb.aos import read_aos_file, score_aos

    summary = score_aos(read_aos_file(paths_json), list(scene_dirs)).summary()
    if as_json:
        click.echo(json.dumps(summary))
        return
    fmt = lambda x, nd: "–" if x is None else f"{x:.{nd}f}"  # noqa: E731
    rows = [("all scenes", summary)] + list(summary.get("scenes", {}).items())
    click.echo(f"{'scenes':<14} {'episodes':>8} {'SR':>6} {'APL':>7} {'ASPPL':>7} {'closest':>8}")
    for name, s in rows:
        click.echo(f"{name:<14} {s['episodes']:>8} {fmt(s['sr'], 3):>6} {fmt(s['apl'], 1):>7} {fmt(s['asppl'], 3):>7} {fmt(s['asppl_closest'], 3):>8}")


@command.command("calibrate-detector", help="Measure DETECTOR's per-frame miss and false-positive rates on the SCENE_DIRs' ground-truth "
                 "boxes (every frame once per present target: missed if the target is annotated and not reported, a false positive if it "
                 "is reported and not annotated; pooled over the scenes' present instances) and write them, with their frame counts and "
                 "95 % intervals, to a model file that any detector spec takes: file:PATH,model=M.json or torchscript:PATH,model=M.json. "
                 "A {scene} in DETECTOR is replaced by each scene folder's name.")
@click.argument("detector")
@click.argument("scene_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--output", "output", required=True, type=click.Path(path_type=Path), help="The model file to write (JSON).")
@click.option("--per-target", is_flag=True, help="Also keep each instance's own rates (a target then uses its own; default: one pooled model).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@one_line_errors
def calibrate_detector_command(detector: str, scene_dirs: tuple[Path, ...], output: Path, per_target: bool, as_json: bool) -> None:
    from pipelines.episode.detectors.calibrate import calibrate_detector, summary

    cal = calibrate_detector(detector, list(scene_dirs), per_target=per_target)
    path = cal.write(output)
    if as_json:
        click.echo(json.dumps(summary(cal) | {"model_file": str(path)}))
        return
    click.echo(f"{'scene':<14} {'miss':>7} {'frames':>7} {'false pos.':>10} {'frames':>7}")
    for s in cal.scenes:
        click.echo(f"{s.name:<14} {s.miss.rate:>7.3f} {s.miss.trials:>7} {s.false_positive.rate:>10.3f} {s.false_positive.trials:>7}")
    m, f = cal.pooled.miss_estimate, cal.pooled.false_positive_estimate
    assert m is not None and f is not None
    click.echo(f"pooled: miss {m.rate:.3f} [{m.interval_95[0]:.3f}, {m.interval_95[1]:.3f}] of {m.trials} frames, false positive "
               f"{f.rate:.3f} [{f.interval_95[0]:.3f}, {f.interval_95[1]:.3f}] of {f.trials} frames (95 % intervals)")
    click.echo(f"model written to {path}; use it as file:PATH,model={path} or torchscript:PATH,model={path}")
