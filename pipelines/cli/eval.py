"""pomp-eval: many episodes under a protocol, and the report (tables, sweep plots, eval.rrd)."""

from __future__ import annotations

from pathlib import Path

import click

from pipelines.cli.errors import one_line_errors
from pipelines.cli.paths import OutputPath
from pipelines.cli.settings import ConfigCommand, echo_notices, print_config, show_config_options

DEFAULT_METHODS = "pomp,partial-pomp,random"
SWEEP_METHODS = "pomp,partial-pomp"


@click.command(
    cls=ConfigCommand,
    help="Run the episodes of a protocol over map BUNDLEs and write the report into REPORT_DIR: "
    "episodes.csv, results.json, table.md (the paper's Table 1), with --sweep sweep.csv and sweep.png "
    "(the paper's Figure 4), and eval.rrd. An interrupted run resumes: finished episodes are not run again."
)
@click.argument("bundles", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--protocol", type=click.Choice(["avdb", "eat"]), required=True, help="avdb: every present instance in turn; eat: EAT's 5 targets and episode list.")
@click.option("--methods", default=None, help=f"Comma-separated methods, registered names or outside policies pkg.module:factory "
              f"(docs/gymnasium.md). Default: {DEFAULT_METHODS} ({SWEEP_METHODS} with --sweep).")
@click.option("--detector", default="gt", show_default=True, help="Detector spec (gt, noisy:miss=R,fp=Q,seed=S[,model=counts|per-box], file:PATH[,model=M.json], torchscript:PATH[,model=M.json]; M.json: a detector model from pomp-data calibrate-detector).")
@click.option("--sweep", default=None, metavar="KIND[,KIND]",
              help="Sweep the missing-detection (missing) or false-positive (false-positive) ratio over 0, 0.2, 0.4, 0.6, 0.8; "
              "--sweep missing,false-positive runs both in one report (the paper's Figure 4; ratio 0 is run once).")
@click.option("--episodes", type=click.IntRange(min=1), default=None, help="At most N episodes per scene (a seeded sample, the same for every method). Default: all.")
@click.option("--success", type=click.Choice(["avdb", "eat"]), default="avdb", show_default=True,
              help="Success criterion: avdb, the final image is in AVD's success set (AVDB/destination_images.json or the derived rule); "
              "eat, EAT's rule: the final frame's proposed box overlaps the target's ground-truth box with IoU > 0.3.")
@click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True, help="local: processes on this machine; ray: a Ray cluster.")
@click.option("--workers", type=click.IntRange(min=1), default=None, help="Parallel episodes (default: all cores; with ray and no address, the local Ray's CPUs).")
@click.option("--ray-address", default=None, help="Address of a running Ray cluster (default: start a local Ray).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the episode sample and of every episode (>= 0).")
@click.option("--config", "config_file", type=click.Path(path_type=Path), default=None, help="TOML file of settings (tables [planner], [docking], [success_rule], [protocol], [sweep], [executor]).")
@click.option("--set", "overrides", multiple=True, metavar="GROUP.KEY=VALUE",
              help="Setting override (repeatable), e.g. evidence.enabled=false, protocol.eat_max_steps=100, "
              "sweep.ratios=[0,0.4,0.8]; --show-config lists them all.")
@click.option("--no-rrd", is_flag=True, help="Do not write eval.rrd (and remove an earlier one, which would show other results).")
@click.option("--restart", is_flag=True, help="Discard what REPORT_DIR holds (another experiment's results) and start over.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.option("-o", "--output", "report_dir", required=True, type=OutputPath(), help="Report directory: a new, empty or report folder.")
@show_config_options
@one_line_errors
def command(
    bundles: tuple[Path, ...], protocol: str, methods: str | None, detector: str, sweep: str | None, episodes: int | None,
    success: str, executor: str, workers: int | None, ray_address: str | None, seed: int, config_file: Path | None,
    overrides: tuple[str, ...], no_rrd: bool, restart: bool, no_progress: bool, report_dir: Path, show_config: bool, as_json: bool,
) -> None:
    from common.errors import PompError
    from pipelines.evaluation.config import parse_eval_config
    from pipelines.evaluation.evaluate import evaluate

    config, notices = parse_eval_config(config_file, overrides)
    echo_notices(notices)
    if show_config:
        return print_config(config, as_json)
    if not bundles or protocol is None or report_dir is None:
        raise click.UsageError("BUNDLES, --protocol and -o are required")
    names = [m.strip() for m in (methods or (SWEEP_METHODS if sweep else DEFAULT_METHODS)).split(",") if m.strip()]
    dup = sorted({m for m in names if names.count(m) > 1})
    if dup:
        raise PompError(f"--methods names {dup[0]!r} twice")
    outcome = evaluate(
        [b.resolve() for b in bundles], protocol, report_dir, methods=names, detector=detector, sweep=sweep, episodes=episodes,
        executor=executor, workers=workers, ray_address=ray_address, seed=seed, config=config, progress=not no_progress, rrd=not no_rrd,
        restart=restart, success=success,
    )
    stale = f", {outcome.n_stale} of them stale (bundle, detector or config changed since they ran)" if outcome.n_stale else ""
    if outcome.n_disagreed:
        stale += f", {outcome.n_disagreed} of them rows that disagreed with their stored path"
    dropped = f"; {outcome.n_dropped} rows no longer planned dropped" if outcome.n_dropped else ""
    click.echo(f"{outcome.n_planned} episodes ({outcome.n_run} run{stale}, {outcome.n_resumed} resumed{dropped}) -> {outcome.report_dir}")
    for name in ("episodes", "results", "table", "sweep_csv", "sweep_png", "rrd"):
        if name in outcome.files:
            click.echo(f"  {outcome.files[name]}")
    aos = sorted(p.name for k, p in outcome.files.items() if k.startswith("aos_"))
    if aos:
        click.echo(f"  {outcome.report_dir / 'aos'}/ (paths in AVD's AOS format: {', '.join(aos)})")
    if not sweep:
        click.echo(outcome.files["table"].read_text().rstrip())
