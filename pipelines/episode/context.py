"""What an episode needs, resolved once from its spec: the bundle, the scene, the target, the
detector, the success set and the configs. Loaded artefacts are cached per process, so the episodes
an evaluation worker runs share one read of each bundle, scene and detector."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from docking.destination import DestinationConfig
from docking.path import MoveGraph
from mapping.avd import AvdScene, load_scene
from mapping.bundle import MapBundle, load_bundle
from common.errors import DataError
from mapping.posegraph import POMP_ACTIONS
from pipelines.avdb.success_set import ShortestPaths, SuccessRuleConfig, shortest_paths, success_images
from pipelines.episode.detectors import Detector, detector_model, parse_detector, planning_model
from pipelines.episode.spec import EpisodeSpec
from pipelines.episode.targets import resolve_target
from pipelines.evidence.config import EvidenceConfig
from planning.config import PlannerConfig


@lru_cache(maxsize=8)
def cached_bundle(path: str) -> MapBundle:
    """`load_bundle` of an absolute bundle path, once per process."""
    return load_bundle(path)


@lru_cache(maxsize=8)
def cached_scene(path: str) -> AvdScene:
    """`load_scene` of an absolute scene path, once per process."""
    return load_scene(path)


@lru_cache(maxsize=16)
def cached_detector(spec: str, scene_dir: str) -> Detector:
    return parse_detector(spec, cached_scene(scene_dir))


@lru_cache(maxsize=64)
def cached_success_images(scene_dir: str, target_ids: frozenset[int], rule: SuccessRuleConfig = SuccessRuleConfig()) -> tuple[str, ...]:
    return tuple(success_images(cached_scene(scene_dir), target_ids, rule))


@lru_cache(maxsize=4096)
def cached_depth_m(scene_dir: str, image: str) -> np.ndarray | None:
    """float (H, W) z-depth in metres of a frame, None where the frame has no readable depth."""
    scene = cached_scene(scene_dir)
    if not scene.depth_path(image).is_file():
        return None
    try:
        return scene.load_depth_m(image)
    except DataError:
        return None


def bundle_and_scene(bundle_dir: str | Path) -> tuple[MapBundle, AvdScene]:
    """A bundle and the scene it was built from (both cached)."""
    bundle = cached_bundle(str(Path(bundle_dir).resolve()))
    return bundle, cached_scene(str(Path(bundle.scene_dir).resolve()))


@dataclass(frozen=True)
class EpisodeContext:
    """The resolved inputs of one episode.

    Attributes:
        spec: the episode's spec.
        bundle, scene: the map bundle and its AVD scene.
        target_ids: the instance ids the target name stands for.
        detector: the spec's detector.
        start: start pose index.
        success_images: image names of the success set; `success_poses` their pose indices.
        shortest_paths: moves from the start to the nearest and to the closest success-set image,
            and where they came from (`pipelines.avdb.success_set.shortest_paths`).
        planner: the resolved planner config; with ``evidence.enabled`` its detector model is the
            episode detector's own (`pipelines.episode.detectors.detector_model`), so the belief
            update, the simulations and the hypotheses share one model.
        docking: the docking destination config; `evidence` the false-positive handling's.
        moves: the move graph of the planner's actions (``moves.transitions``: the pose each action
            reaches from each pose).
    """

    spec: EpisodeSpec
    bundle: MapBundle
    scene: AvdScene
    target_ids: frozenset[int]
    detector: Detector
    start: int
    success_images: tuple[str, ...]
    success_poses: frozenset[int]
    shortest_paths: ShortestPaths
    planner: PlannerConfig
    docking: DestinationConfig
    evidence: EvidenceConfig
    moves: MoveGraph

    @classmethod
    def load(cls, spec: EpisodeSpec) -> "EpisodeContext":
        bundle, scene = bundle_and_scene(spec.bundle_dir)
        scene_dir = str(Path(bundle.scene_dir).resolve())
        graph = bundle.pose_graph
        target_ids = resolve_target(spec.target, scene)
        start = graph.index_of(spec.start_image)
        success = cached_success_images(scene_dir, target_ids, spec.settings.success_rule)
        planner = spec.settings.planner
        detector = cached_detector(spec.detector, scene_dir)
        if spec.settings.evidence.enabled:
            planner = replace(planner, detector=planning_model(detector_model(detector, target_ids)))
        moves = MoveGraph(graph, tuple(planner.actions))
        # The benchmark's shortest paths use its own move set, whatever moves the planner may make.
        benchmark_moves = moves if moves.actions == POMP_ACTIONS else MoveGraph(graph, POMP_ACTIONS)
        return cls(
            spec=spec,
            bundle=bundle,
            scene=scene,
            target_ids=target_ids,
            detector=detector,
            start=start,
            success_images=success,
            success_poses=frozenset(graph.index_of(n) for n in success),
            shortest_paths=shortest_paths(scene, graph, target_ids, spec.start_image, success, benchmark_moves),
            planner=planner,
            docking=spec.settings.docking,
            evidence=spec.settings.evidence,
            moves=moves,
        )

    @property
    def actions(self) -> tuple[str, ...]:
        """The action names, in the planner's order (action indices index this)."""
        return self.moves.actions

    def image_of(self, pose: int) -> str:
        return self.bundle.pose_graph.image_names[pose]

    def camera_pose(self, image: str) -> np.ndarray:
        """float64 (4, 4) ``T_world_cam`` of an image as the bundle has it (world frame, metres):
        the scene's pose, or the refined one (`mapping.pose_refine`), the pose the map and docking use."""
        return self.bundle.camera_poses[self.bundle.pose_graph.index_of(image)]

    def depth_loader(self):
        """image name → depth in metres or None (cached), or None for a scene without depth frames."""
        if not self.scene.has_depth:
            return None
        scene_dir = str(self.scene.root.resolve())
        return lambda image: cached_depth_m(scene_dir, image)
