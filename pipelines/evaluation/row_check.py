"""Checking a stored ``episodes.csv`` row before `pipelines.evaluation.evaluate` reuses it.

A row whose provenance matches is still only reused when its outcome follows from its stored path:
the path is replayed from the start over the bundle's pose graph (the planner's move set), and the
final image, path length, both shortest path lengths, success (against the success set as it is
now), EAT's success (the detector's best box at the final frame) and the SPL ratio are recomputed
(`pipelines.avdb.metrics.compute_metrics`); the row must then be exactly what `result_row` writes
for that outcome, its spec's fields (bundle, target, start, method, detector, seed, budget)
included. The measured columns (``*_seconds``) and ``detected_at_step`` (which would need the
detector over every frame of the path) are taken from the row as stored, so they must at least
parse. A row with a NUL byte is never reused. A row that disagrees is run again and counted.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from docking.path import MoveGraph
from mapping.posegraph import POMP_ACTIONS
from pipelines.avdb.metrics import EpisodeMetrics, compute_metrics
from pipelines.avdb.success_set import ShortestPaths, shortest_paths
from pipelines.episode.context import bundle_and_scene, cached_detector, cached_success_images
from pipelines.episode.stepper import eat_success_at
from pipelines.episode.spec import EpisodeResult, EpisodeSpec
from pipelines.episode.targets import resolve_target
from pipelines.evaluation.episode_store import result_row


@lru_cache(maxsize=16)
def _moves(bundle_dir: str, actions: tuple[str, ...]) -> MoveGraph:
    return MoveGraph(bundle_and_scene(bundle_dir)[0].pose_graph, actions)


@lru_cache(maxsize=4096)
def _shortest(bundle_dir: str, target_ids: frozenset[int], start: str, success: tuple[str, ...]) -> ShortestPaths:
    bundle, scene = bundle_and_scene(bundle_dir)
    return shortest_paths(scene, bundle.pose_graph, target_ids, start, success, _moves(bundle_dir, POMP_ACTIONS))


def _replay(moves: MoveGraph, start: int, path: list[str]) -> list[int] | None:
    """The poses a path visits from `start` (the start first); None if it names a move the
    planner's move set lacks."""
    index = {a: i for i, a in enumerate(moves.actions)}
    trail = [start]
    for a in path:
        if a not in index:
            return None
        trail.append(int(moves.transitions[trail[-1], index[a]]))
    return trail


def row_disagreement(spec: EpisodeSpec, scene_name: str, row: dict[str, str]) -> str | None:
    """Why a stored row of `spec` does not follow from its stored path (a few words), or None."""
    if any("\0" in v for v in row.values()):
        return "a NUL byte"
    bundle_dir = str(Path(spec.bundle_dir).resolve())
    bundle, scene = bundle_and_scene(bundle_dir)
    graph = bundle.pose_graph
    path = row["path"].split()
    trail = _replay(_moves(bundle_dir, tuple(spec.settings.planner.actions)), graph.index_of(spec.start_image), path)
    if trail is None:
        return "a move outside the planner's move set"
    target_ids = resolve_target(spec.target, scene)
    scene_dir = str(Path(bundle.scene_dir).resolve())
    success = cached_success_images(scene_dir, target_ids, spec.settings.success_rule)
    sp = _shortest(bundle_dir, target_ids, spec.start_image, tuple(success))
    final = graph.image_names[trail[-1]]
    eat = eat_success_at(scene, target_ids, final, cached_detector(spec.detector, scene_dir).detect(final, target_ids))
    try:
        stored = EpisodeMetrics.from_row(row)
        wall = float(row["wall_seconds"])
    except (KeyError, ValueError):
        return "a value that does not parse"
    metrics = compute_metrics(trail, {graph.index_of(n) for n in success}, sp.nearest, stored.detected_at_step,
                              stored.planning_step_seconds, sp.closest, eat)
    expected = result_row(EpisodeResult(spec, metrics, wall, final, tuple(path)), scene_name, row["provenance"])
    wrong = [c for c in expected if expected[c] != row.get(c)]
    return f"{', '.join(wrong)} not what its path gives" if wrong else None
