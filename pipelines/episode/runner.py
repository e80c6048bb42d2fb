"""One active-search episode, virtually on AVD's pose graph: explore until the detector reports
the target, then dock in front of it (the methods: `pipelines.episode.registry`).

The agent moves along AVD's move pointers and at every pose "sees" that pose's frame through a
detector. The episode ends when the policy stops (at the docking destination, or for the random
walk on the success set), or when the move budget runs out. Metrics follow the AVD benchmark
(`pipelines.avdb.metrics`): path length counts moves (poses visited after the start).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from common.atomic import atomic_write_json
from common.output_dir import OutputError, os_reason, output_dir
from pipelines.episode.context import EpisodeContext, bundle_and_scene
from pipelines.episode.registry import make_policy
from pipelines.episode.records import Episode, StepRecord, step_record
from pipelines.episode.settings import EPISODE_GROUPS
from pipelines.episode.spec import EpisodeResult, EpisodeSpec
from pipelines.episode.stepper import EpisodeStepper


def _no_map() -> None:
    """A policy given the whole map has no map of its own to log."""
    return None


def play_episode(spec: EpisodeSpec, logger: Any = None) -> Episode:
    """Run one episode; deterministic for a spec. `logger` is a `pipelines.viz.rerun_run` logger.
    The method's policy decides each move; `pipelines.episode.stepper.EpisodeStepper` makes it."""
    from pipelines.viz.null_logger import NullRunLogger

    log = logger or NullRunLogger()
    t0 = time.perf_counter()
    ctx = EpisodeContext.load(spec)
    policy = make_policy(ctx)
    world = EpisodeStepper(ctx)
    frame = world.frame
    records: list[StepRecord] = []
    planning_seconds = []
    while True:
        step, pose, image, detections = frame.step, frame.pose, frame.image, frame.detections
        estimate = policy.perceive(step, pose, image, detections)
        phase = policy.phase()
        log.step(step)
        log.agent(pose, world.trail)
        log.frame(ctx.scene.rgb_path(image), detections)
        decision = policy.decide(pose, at_end=world.at_end)
        log.belief(policy.belief)  # every step: docking keeps the last search belief
        log.known_map(getattr(policy, "known_labels", _no_map))  # methods that grow their own map
        if phase == "dock":
            d = policy.docker
            log.docking(d.target_xy_m, d.destination_xy_m, d.path_xy_m(pose))
        if decision.action is None:
            records.append(step_record(step, image, phase, None, detections, decision, policy, estimate))
            world.stop()
            break
        if phase == "search":
            planning_seconds.append(decision.planning_seconds)
        log.scalars(decision.belief_entropy, decision.planning_seconds if phase == "search" else None, decision.value)
        reached = world.move(decision.action)
        policy.after_move(decision.action, reached.pose, lambda r=reached: int(bool(r.detections)))
        records.append(step_record(step, image, phase, ctx.actions[decision.action], detections, decision, policy, estimate))
        frame = reached

    metrics = world.metrics(planning_seconds)
    path = tuple(r.action for r in records if r.action is not None)
    result = EpisodeResult(spec, metrics, wall_seconds=time.perf_counter() - t0, final_image=frame.image, path=path)
    return Episode(result, records, ctx.success_images)


#: A run folder's files, in the order they are put in place: episode.json, which marks a finished
#: run (`check_run_dir`), last.
RUN_FILES = ("run.rrd", "trajectory.png", "metrics.json", "episode.json")


def check_run_dir(run_dir: Path, spec: EpisodeSpec) -> None:
    """Refuse a run folder that holds the finished run of another spec (`OutputError`)."""
    from common.errors import PompError
    from common.json_files import read_json_object

    try:
        data = read_json_object(Path(run_dir) / "episode.json", OutputError, "run's episode.json")
        if data is None:
            return
        old = data["spec"]
        same = old["key"] == spec.key()
    except (PompError, KeyError, TypeError):
        raise OutputError(f"{run_dir}: holds an unreadable episode.json; choose another -o or pass --force") from None
    if not same:
        raise OutputError(f"{run_dir}: holds another run ({old.get('method')} searching {old.get('target')!r} from {old.get('start')}); "
                          "choose another -o or pass --force to overwrite it")


def run_episode(spec: EpisodeSpec, run_dir: Path | None = None, rrd: bool = False, overwrite: bool = False) -> EpisodeResult:
    """Run one episode; with `run_dir`, write episode.json, metrics.json, trajectory.png (and
    run.rrd if `rrd`; without, an earlier run.rrd is removed), all or none of them (`RUN_FILES`,
    `common.atomic.atomic_paths`): a failed or interrupted episode leaves none. The folder must be
    new, empty or a run folder (`common.output_dir.check_output_dir`), is locked while the episode
    runs (`common.locks.FolderLock`: a second run into it fails at once), and loses the temporaries
    of a killed run. A folder holding another spec's finished run is refused unless `overwrite`
    (the same spec's is rewritten: same spec, same episode)."""
    from common.atomic import atomic_paths, remove_stale_temporaries
    from common.locks import FolderLock
    from common.output_dir import check_output_dir

    if run_dir is None:
        return play_episode(spec).result
    check_output_dir(run_dir, "run", "run directory")
    with output_dir(run_dir, "run directory") as out, FolderLock(out, "pomp-run", "run directory"):
        try:
            remove_stale_temporaries(out)  # of a killed run (a long pomp-online episode, say)
            if not overwrite:
                check_run_dir(out, spec)
            with atomic_paths([out / f for f in RUN_FILES if rrd or f != "run.rrd"]) as tmp:
                if rrd:
                    from pipelines.viz.rerun_run import RunLogger

                    bundle, scene = bundle_and_scene(spec.bundle_dir)
                    logger = RunLogger(tmp[out / "run.rrd"], bundle, scene, spec.target, recording_id=spec.key())
                    episode = play_episode(spec, logger)
                    logger.close()
                else:
                    episode = play_episode(spec)
                write_run_outputs(out, episode, {Path(p).name: t for p, t in tmp.items()})
                if not rrd:
                    (out / "run.rrd").unlink(missing_ok=True)  # an earlier run's: it would show another episode
        except OSError as exc:
            where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
            raise OutputError(f"{out}: cannot write the run's files ({os_reason(exc)}{where})") from None
    return episode.result


def write_run_outputs(run_dir: Path, episode: Episode, paths: dict[str, Path] | None = None) -> None:
    """trajectory.png, episode.json and metrics.json of a finished episode (each at
    ``paths[name]`` where given, e.g. temporaries that `run_episode` puts in place together)."""
    from pipelines.viz.trajectory_plot import plot_episode

    where = {name: (paths or {}).get(name, run_dir / name) for name in RUN_FILES}
    r, spec = episode.result, episode.result.spec
    m = r.metrics
    bundle, _ = bundle_and_scene(spec.bundle_dir)
    graph = bundle.pose_graph
    estimates = [st.target_estimate_xyz_m for st in episode.steps if st.target_estimate_xyz_m is not None]
    verdict = "success" if m.success else "failure"
    plot_episode(
        where["trajectory.png"], bundle, [graph.index_of(st.pose) for st in episode.steps],
        [graph.index_of(n) for n in episode.success_images], np.asarray(estimates[-1]) if estimates else None,
        f"{bundle.scene_name}: {spec.method} searching {spec.target} — {verdict}, {m.path_length} moves (shortest {m.shortest_path_length})",
    )
    # the settings that differ from the defaults, as --set reads them back
    overrides = {"settings": [f"{g}.{s}" for g in EPISODE_GROUPS for s in spec.settings.changed(g)]}
    atomic_write_json(
        where["episode.json"],
        {"spec": r.row() | overrides, "success_set": list(episode.success_images), "steps": [s.to_json() for s in episode.steps]},
        allow_nan=False,
    )
    atomic_write_json(where["metrics.json"], r.metrics_json(), allow_nan=False)
