"""`pomp-eval`'s engine: plan the episodes of a protocol (`pipelines.evaluation.plan`), take the
report directory (`pipelines.evaluation.report_dir`), run the episodes it does not hold yet with
the same provenance (`pipelines.evaluation.executors`), keep every finished row
(`pipelines.evaluation.episode_store`), and write the report (`pipelines.evaluation.report`).
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from data_manifests import load_manifest
from common.errors import PompError
from mapping.memory import MemoryEstimate, check_within_budget, memory_budget_bytes
from pipelines.avdb.metrics import CRITERIA
from pipelines.avdb.success_set import rule_source
from pipelines.episode.provenance import ContentProvenance
from pipelines.episode.spec import EpisodeResult, EpisodeSpec
from pipelines.evaluation.config import EvalConfig, Experiment
from pipelines.evaluation.episode_store import EpisodeStore, result_row
from pipelines.evaluation.executors import EXECUTORS, default_workers, run_episodes
from pipelines.evaluation.plan import PlannedEpisode, canonical_sweep, plan_episodes
from pipelines.evaluation.protocols import SceneInfo, scene_info, starts_source
from pipelines.evaluation.report import ReportContext, write_report
from pipelines.evaluation.report_dir import open_report_dir
from pipelines.evaluation.sources import scene_sources

Runner = Callable[[EpisodeSpec], EpisodeResult]


def default_runner(spec: EpisodeSpec) -> EpisodeResult:
    """The real episode (`pipelines.episode.runner.run_episode`), imported in the worker that runs it."""
    from pipelines.episode.runner import run_episode

    return run_episode(spec)


def _warm_up(spec: EpisodeSpec) -> None:
    """Play `spec` for two moves and drop the result: the episode code imported, the method's
    compiled kernels loaded and the bundle and scene read, for workers forked from this process
    (`pipelines.evaluation.executors.warm_up`)."""
    from pipelines.episode.runner import play_episode

    play_episode(replace(spec, max_steps=min(spec.max_steps, 2)))


default_runner.warm_up = _warm_up


@dataclass
class EvalOutcome:
    """What `evaluate` did and wrote.

    Attributes:
        n_planned: episodes of the evaluation.
        n_run: episodes run now (new and stale ones).
        n_resumed: finished rows reused (same episode, same provenance).
        n_stale: rows of planned episodes whose provenance changed (re-run; counted in `n_run`).
        n_dropped: rows of episodes this evaluation no longer plans (dropped from episodes.csv).
        n_disagreed: rows with the planned provenance whose outcome does not follow from their
            stored path (`pipelines.evaluation.row_check`; re-run, counted in `n_run`).
    """

    report_dir: Path
    n_planned: int
    n_run: int
    n_resumed: int
    results: dict[str, Any]
    files: dict[str, Path]
    n_stale: int = 0
    n_dropped: int = 0
    n_disagreed: int = 0


@dataclass
class Resume:
    """Which planned episodes a report directory already holds."""

    finished: dict[str, dict[str, str]]
    todo: list[PlannedEpisode]
    n_stale: int
    n_dropped: int
    n_disagreed: int = 0


RowCheck = Callable[[EpisodeSpec, str, dict[str, str]], "str | None"]


def classify_rows(rows: dict[str, dict[str, str]], plan: Sequence[PlannedEpisode], provenance: dict[str, str],
                  check: RowCheck | None = None) -> Resume:
    """Reuse a stored row only when its episode is planned, its provenance is the one planned, it
    holds no NUL byte, and `check` (the reason a row disagrees with its stored path, None if it
    does not) passes it."""
    finished, todo, stale, disagreed = {}, [], 0, 0
    for p in plan:
        key = p.spec.key()
        row = rows.get(key)
        if row is not None and row["provenance"] == provenance[key]:
            bad = any("\0" in v for v in row.values()) or (check is not None and check(p.spec, p.scene, row) is not None)
            if not bad:
                finished[key] = row
                continue
            disagreed += 1
        else:
            stale += row is not None
        todo.append(p)
    planned = {p.spec.key() for p in plan}
    return Resume(finished, todo, stale, sum(k not in planned for k in rows), disagreed)


def planned_provenance(key: str, p: PlannedEpisode) -> str:
    """An episode's provenance key with what the plan adds to it: the EAT list rows it was read
    from (`PlannedEpisode.eat_list`); `key` itself when there are none."""
    if p.eat_list is None:
        return key
    return hashlib.sha256(f"{key}:eat_list={p.eat_list}".encode()).hexdigest()[:16]


def report_context(infos: Sequence[SceneInfo], plan: Sequence[PlannedEpisode], protocol: str, config: EvalConfig) -> ReportContext:
    """Per scene the sources of its benchmark data; per (scene, target) the instance id the AOS
    files use (an EAT group's smallest id)."""
    groups = load_manifest("eat")["equivalence_groups"]
    by_scene = {i.scene: i for i in infos}
    use_files = config.success_rule.use_benchmark_files
    sources = {i.scene: {**scene_sources(i, plan, use_files), "starts": starts_source(protocol, i, config.protocol)} for i in infos}
    for i in infos:  # a derived success set names its rule (the default changed in issue 21)
        if not sources[i.scene].get("success_set", "").startswith("AVDB/"):
            why = " with success_rule.use_benchmark_files=false" if not use_files and i.destination_ids is not None else ""
            sources[i.scene]["success_set"] = f"derived rule {rule_source(config.success_rule)}{why} (pipelines/avdb/success_set.py)"
    ids = {}
    for p in plan:
        info = by_scene[p.scene]
        t = p.spec.target
        ids[(p.scene, t)] = info.instance_ids[t] if t in info.instance_ids else min(int(i) for i in groups[t])
    return ReportContext(sources, ids)


def _default_row_check(spec: EpisodeSpec, scene: str, row: dict[str, str]) -> str | None:
    """`pipelines.evaluation.row_check.row_disagreement` (imported when rows are checked)."""
    from pipelines.evaluation.row_check import row_disagreement

    return row_disagreement(spec, scene, row)


def _progress(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="episodes", unit="ep", disable=not enabled, file=sys.stderr, dynamic_ncols=True)


#: Peak memory of one local worker process running episodes (imports, numba code, a bundle), bytes;
#: measured ~240 MB on the real scenes' pose-graph bundles, rounded up for reconstructed ones.
WORKER_BYTES = 400 * (1 << 20)


def _check_arguments(executor: str, workers: int | None, episodes: int | None, bundles: Sequence[Any], infos: Any) -> None:
    if executor not in EXECUTORS:
        raise PompError(f"executor {executor!r} is not one of {EXECUTORS}")
    if workers is not None and workers < 1:
        raise PompError(f"--workers must be >= 1, got {workers}")
    if executor == "local" and workers is not None and workers > 1:
        # Checked before any worker starts: a thousand spawned interpreters take a machine down.
        check_within_budget([MemoryEstimate(f"--workers={workers}", "worker processes", workers * WORKER_BYTES, "lower it")], memory_budget_bytes())
    if episodes is not None and episodes < 1:
        raise PompError(f"--episodes must be >= 1, got {episodes}")
    if not bundles and not infos:
        raise PompError("no bundles given")


def _run_missing(todo: Sequence[PlannedEpisode], store: EpisodeStore, finished: dict[str, dict[str, str]], provenance: dict[str, str],
                 runner: Runner, executor: str, workers: int | None, ray_address: str | None, config: EvalConfig, bar) -> None:
    """Run `todo`, appending each finished row to `store` as it arrives (resume survives a kill)."""
    scene_of = {p.spec.key(): p.scene for p in todo}
    specs = [p.spec for p in todo]
    for result in run_episodes(runner, specs, executor, workers or default_workers(), ray_address, config.executor.chunk_size):
        key = result.spec.key()
        if key not in scene_of:
            raise PompError(f"runner returned a result for an episode that was not asked for ({key})")
        row = result_row(result, scene_of[key], provenance[key])
        store.append(row)
        finished[key] = row
        bar.update(1)


def evaluate(
    bundles: Sequence[str | Path],
    protocol: str,
    report_dir: str | Path,
    methods: Sequence[str] = ("pomp", "partial-pomp", "random"),
    detector: str = "gt",
    sweep: str | None = None,
    episodes: int | None = None,
    executor: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    seed: int = 0,
    config: EvalConfig = EvalConfig(),
    runner: Runner = default_runner,
    progress: bool = True,
    rrd: bool = True,
    infos: Sequence[SceneInfo] | None = None,
    restart: bool = False,
    provenance: Any = None,
    success: str = "avdb",
) -> EvalOutcome:
    """Run (or resume) an evaluation and write its report into `report_dir`.

    Everything is checked (bundles, plan, detectors) before the report directory is touched; the
    directory then holds this experiment only (`pipelines.evaluation.report_dir`; `restart`
    discards another one). `infos` may stand in for reading the bundles and `provenance` (an
    object with ``check(specs)`` and ``key(spec)``, default
    `pipelines.episode.provenance.ContentProvenance`) for reading their content (tests);
    `runner` must be a picklable top-level function for the process and Ray executors. The local
    executor spawns its workers, so a script that calls this with ``workers > 1`` needs the usual
    ``if __name__ == "__main__":`` guard.
    """
    _check_arguments(executor, workers, episodes, bundles, infos)
    if success not in CRITERIA:
        raise PompError(f"success criterion {success!r} is not one of {CRITERIA}")
    infos = list(infos) if infos is not None else [scene_info(b) for b in bundles]
    plan = plan_episodes(infos, protocol, methods, detector, sweep, episodes, seed, config)
    prov = provenance or ContentProvenance()
    prov.check([p.spec for p in plan])
    keys = {p.spec.key(): planned_provenance(prov.key(p.spec), p) for p in plan}
    check = _default_row_check if provenance is None else getattr(provenance, "check_row", None)
    experiment = Experiment(protocol, tuple(methods), detector, canonical_sweep(sweep), episodes, seed, success, tuple(i.bundle_dir for i in infos), config)
    context = report_context(infos, plan, protocol, config)
    with open_report_dir(report_dir, experiment.settings(), restart) as out:
        store = EpisodeStore(out / "episodes.csv")
        resume = classify_rows(store.load(), plan, keys, check)
        bar = _progress(len(plan), len(resume.finished), progress)
        try:
            _run_missing(resume.todo, store, resume.finished, keys, runner, executor, workers, ray_address, config, bar)
        finally:
            bar.close()
        ordered = [resume.finished[p.spec.key()] for p in plan]
        store.rewrite(ordered)
        results, files = write_report(out, experiment, plan, ordered, context, rrd)
        if not rrd:
            (out / "eval.rrd").unlink(missing_ok=True)  # it would show the earlier results
    files["episodes"] = out / "episodes.csv"
    files["config"] = out / "config.json"
    n_run = len(resume.todo)
    return EvalOutcome(out, len(plan), n_run, len(plan) - n_run, results, files, resume.n_stale, resume.n_dropped, resume.n_disagreed)
