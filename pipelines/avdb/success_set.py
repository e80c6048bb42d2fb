"""The success set of a target (the images an episode must end on to succeed) and the shortest path
length to it.

Success in the AVD benchmark means the final pose is one of the target's success-set images (AVD's
"destination images"; this toolkit says *success set* so that it is never confused with docking's
*destination pose*, `docking.destination`, where the agent decides to stop).

- When the scene has AVD's ``AVDB/destination_images.json`` (the full AVD download and synthetic
  scenes; `pipelines.avdb.files`), it is read: a target standing for several instance ids (an
  EAT equivalence group) gets the union of its instances' lists.
- Otherwise (the real scenes in ../shared/avd) the set is derived by a rule that follows AVD's
  idea, "the target's box is large and near the image centre", configured by
  `SuccessRuleConfig`: the images that have a box of the target with area at least
  ``min_box_area_fraction`` of the image and, for the rule ``largest-centred`` (the default),
  centre offset at most ``max_centre_offset`` (``max(|u - W/2| / (W/2), |v - H/2| / (H/2))`` of
  the box centre, 0 = centred, 1 = at the edge; default 0.5, the middle half of the frame),
  ranked by their largest target box (ties: image name), the first ``n_images`` of them.
  If no image passes the filters, the single image with the largest target box is the set, so
  every target that appears in the scene has a non-empty success set. The rule ``largest``
  (``success_rule.derived=largest``; the same as ``largest-centred`` with ``max_centre_offset=1``)
  has no centre filter: with ``n_images=5`` it is what AVD's own environment used before the
  benchmark files shipped, the 5 images with the largest box of the target, and it was this
  toolkit's default until issue 21. It is a poor proxy: on Home_001_2 those are nearly all views
  with the object at the image edge, which no docking that faces the object stops at (POMP SR
  0.03 under EAT, below the random walk's; docs/results.md).

Shortest path lengths, in moves like `pipelines.avdb.metrics`'s path length, two of them as in
AVD's ``shortest_path_lengths.json``: to the nearest success-set image, and to the *closest* one
(the success-set image whose camera centre is nearest the start's in x-y, to the millimetre, ties
by name; our reading of AVD's second number). Where the scene's ``shortest_path_lengths.json`` lists the start,
its numbers are used as they are (for a group, the smallest over its instances listed); otherwise
they are breadth-first searches over the benchmark move set (`POMP_ACTIONS`; a blocked move is no
edge) on the pose graph (`docking.path`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from docking.path import UNREACHABLE, MoveGraph
from mapping.avd import AvdScene
from common.errors import DataError
from mapping.posegraph import POMP_ACTIONS, PoseGraph
from pipelines.avdb.files import DESTINATIONS, SHORTEST_PATH_LENGTHS, BenchmarkFiles, benchmark_path, scene_benchmark_files

#: The derived rules' names (`SuccessRuleConfig.derived`), the default first.
DERIVED_RULES = ("largest-centred", "largest")


@dataclass(frozen=True)
class SuccessRuleConfig:
    """How the success set is found (``AVDB/destination_images.json``, else the derived rule)."""

    use_benchmark_files: bool = True
    """Read ``AVDB/destination_images.json`` when the scene has it (else always derive)."""
    derived: Literal["largest-centred", "largest"] = "largest-centred"
    """Derived rule, a name: ``largest-centred``, the images with the largest target box centred
    within `max_centre_offset`; ``largest``, the same without the centre filter (the default
    before issue 21, AVD's environment's rule before its benchmark files)."""
    n_images: int = 5
    """Derived rule: at most this many images, those with the largest target box."""
    min_box_area_fraction: float = 0.0
    """Derived rule: a target box must cover at least this fraction of the image area."""
    max_centre_offset: float = 0.5
    """Derived rule ``largest-centred``: largest offset of the box centre from the image centre,
    as a fraction of the half-width / half-height (0 = centred, 0.5 = the middle half, 1 =
    anywhere in the image)."""

    def __post_init__(self) -> None:
        if self.derived not in DERIVED_RULES:
            raise ValueError(f"derived must be one of {', '.join(DERIVED_RULES)}, got {self.derived!r}")
        if self.n_images < 1:
            raise ValueError(f"n_images must be >= 1, got {self.n_images}")
        if not 0.0 <= self.min_box_area_fraction <= 1.0:
            raise ValueError(f"min_box_area_fraction must lie in [0, 1], got {self.min_box_area_fraction}")
        if not (math.isfinite(self.max_centre_offset) and self.max_centre_offset >= 0.0):
            raise ValueError(f"max_centre_offset must be finite and >= 0 (1: anywhere in the image), got {self.max_centre_offset}")


@dataclass(frozen=True)
class SuccessSet:
    """The success set of a target and where it came from.

    Attributes:
        images: image names, in the file's order or best-ranked first.
        source: ``AVDB/destination_images.json`` or the derived rule (`rule_source`:
            ``rule:largest-centred,n=5,min_area=0,max_offset=0.5``, ``rule:largest,n=5,min_area=0``).
    """

    images: tuple[str, ...]
    source: str


def _from_benchmark(files: BenchmarkFiles, target_ids: frozenset[int]) -> tuple[str, ...] | None:
    if files.destinations is None:
        return None
    out: list[str] = []
    for iid in sorted(target_ids):
        for im in files.destinations.get(iid, ()):
            if im not in out:
                out.append(im)
    return tuple(out) or None


def centre_offset(centre_px: tuple[float, float], width: float, height: float) -> float:
    """``max(|u - W/2| / (W/2), |v - H/2| / (H/2))`` of a box centre: 0 centred, 1 at the edge."""
    return max(abs(centre_px[0] - width / 2) / (width / 2), abs(centre_px[1] - height / 2) / (height / 2))


def rule_source(rule: SuccessRuleConfig) -> str:
    """How a derived success set names its rule (`SuccessSet.source`)."""
    offset = f",max_offset={rule.max_centre_offset:g}" if rule.derived == "largest-centred" else ""
    return f"rule:{rule.derived},n={rule.n_images},min_area={rule.min_box_area_fraction:g}{offset}"


def derive_success_set(scene: AvdScene, target_ids: frozenset[int], rule: SuccessRuleConfig = SuccessRuleConfig()) -> tuple[str, ...]:
    """The derived rule of the module docstring; empty only if the target has no box at all."""
    k = scene.intrinsics
    w, h = float(k.width), float(k.height)
    ranked: list[tuple[int, str]] = []
    passing: list[tuple[int, str]] = []
    for im in scene.images:
        boxes = [b for b in im.boxes if b.instance_id in target_ids]
        if not boxes:
            continue
        ranked.append((max(b.area_px for b in boxes), im.name))
        good = [
            b.area_px
            for b in boxes
            if b.area_px >= rule.min_box_area_fraction * w * h
            and (rule.derived == "largest" or centre_offset(b.centre_px, w, h) <= rule.max_centre_offset)
        ]
        if good:
            passing.append((max(good), im.name))
    order = lambda t: (-t[0], t[1])  # noqa: E731 - largest box first, then name
    if passing:
        return tuple(n for _, n in sorted(passing, key=order)[: rule.n_images])
    return tuple(n for _, n in sorted(ranked, key=order)[:1])


def success_set(scene: AvdScene, target_ids: frozenset[int], rule: SuccessRuleConfig = SuccessRuleConfig()) -> SuccessSet:
    """The success set of a target, from ``AVDB/destination_images.json`` or the derived rule.

    Raises `DataError` if the benchmark file is malformed, or if the success set would be empty
    (the target appears in no image).
    """
    if rule.use_benchmark_files:
        files = scene_benchmark_files(scene)
        images = _from_benchmark(files, frozenset(target_ids))
        if images is not None:
            return SuccessSet(images, files.source(DESTINATIONS) or "")
    images = derive_success_set(scene, frozenset(target_ids), rule)
    if not images:
        raise DataError(f"{scene.root}: no image shows target ids {sorted(target_ids)}, so its success set is empty")
    return SuccessSet(images, rule_source(rule))


def success_images(scene: AvdScene, target_ids: frozenset[int], rule: SuccessRuleConfig = SuccessRuleConfig()) -> list[str]:
    """Image names of the target's success set (see `success_set`)."""
    return list(success_set(scene, target_ids, rule).images)


def _pose(pose_graph: PoseGraph, p: int | str) -> int:
    return pose_graph.index_of(p) if isinstance(p, str) else int(p)


def shortest_path_length(
    pose_graph: PoseGraph,
    start: int | str,
    success: Iterable[int | str],
    actions: tuple[str, ...] = POMP_ACTIONS,
    move_graph: MoveGraph | None = None,
) -> int:
    """Fewest moves from `start` to the nearest pose of `success` (poses or image names); -1 if none is reachable."""
    mg = move_graph if move_graph is not None else MoveGraph(pose_graph, actions)
    goals = [_pose(pose_graph, d) for d in success]
    if not goals:
        return UNREACHABLE
    return int(mg.distances_to_set(goals)[_pose(pose_graph, start)])


def closest_success_pose(pose_graph: PoseGraph, start: int | str, success: Iterable[int | str]) -> int:
    """The pose of `success` whose camera centre is nearest the start's in x-y, distances rounded to
    the millimetre (AVD's lattice makes exact ties common; rounding keeps them ties whatever the
    last bits of the positions), ties broken by image name."""
    s = _pose(pose_graph, start)
    goals = [_pose(pose_graph, d) for d in success]
    if not goals:
        raise ValueError("the success set is empty")
    xy = pose_graph.position_xy_m
    names = pose_graph.image_names
    return min(goals, key=lambda g: (round(float(np.hypot(*(xy[g] - xy[s]))), 3), names[g]))


@dataclass(frozen=True)
class ShortestPaths:
    """The two shortest path lengths of an episode, in moves (-1: unreachable), and their source.

    Attributes:
        nearest: to the nearest success-set image.
        closest: to the closest success-set image (see the module docstring).
        source: ``AVDB/shortest_path_lengths.json`` or ``bfs``.
    """

    nearest: int
    closest: int
    source: str


def shortest_paths(
    scene: AvdScene, pose_graph: PoseGraph, target_ids: frozenset[int], start: str, success: Iterable[str], move_graph: MoveGraph
) -> ShortestPaths:
    """`ShortestPaths` of an episode: the scene's file where it lists the start, else searched.

    Where the file lists the start and the success set is the file's (``destination_images.json``),
    its first number must not exceed the breadth-first distance on the pose graph (a longer
    "shortest" path would score an agent's ASPPL above 1): a `DataError` naming the file, the
    instance and the start otherwise."""
    files = scene_benchmark_files(scene)
    goals = list(success)
    listed = [(i, files.shortest_path_lengths[i][start]) for i in sorted(target_ids)
              if files.shortest_path_lengths is not None and start in files.shortest_path_lengths.get(i, {})]
    if listed:
        nearest = min(v[0] for _, v in listed)
        if goals and _from_benchmark(files, frozenset(target_ids)) == tuple(goals):
            searched = shortest_path_length(pose_graph, start, goals, move_graph=move_graph)
            if searched != UNREACHABLE and nearest > searched:
                iid = min(i for i, v in listed if v[0] == nearest)
                raise DataError(f"{benchmark_path(files.scene_dir, SHORTEST_PATH_LENGTHS)}: entry '{iid}' start {start!r} has length {nearest}, "
                                f"but the pose graph reaches a destination image in {searched} moves")
        return ShortestPaths(nearest, min(v[1] for _, v in listed), files.source(SHORTEST_PATH_LENGTHS) or "")
    if not goals:
        return ShortestPaths(UNREACHABLE, UNREACHABLE, "bfs")
    nearest = shortest_path_length(pose_graph, start, goals, move_graph=move_graph)
    closest = shortest_path_length(pose_graph, start, [closest_success_pose(pose_graph, start, goals)], move_graph=move_graph)
    return ShortestPaths(nearest, closest, "bfs")
