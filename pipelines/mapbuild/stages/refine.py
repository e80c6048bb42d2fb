"""Stage ``refine`` (source ``rgbd`` only, `RefineConfig.enabled`): the scene's camera poses
refined against its depth frames (`mapping.pose_refine`) → ``refined_poses.npz``, which the
ingest stage then writes into ``posegraph.npz`` and ``cameras.npz`` (so every later stage, and
docking, uses the refined poses).

Keyed by the refine config, the sha256 of the scene's metadata files (the input poses), a
size/mtime fingerprint of every frame file (`mapping.reconstruct.frame_fingerprint`) and the
version of the refinement's rule (`mapping.pose_refine.REFINE_RULE`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from common.atomic import atomic_path
from mapping.avd import AvdScene
from mapping.avd_files import metadata_files
from mapping.build_config import RefineConfig
from mapping.bundle import FILES, sha256_file
from common.config import to_dict
from mapping.posegraph import PoseGraph
from pipelines.mapbuild.cache import StageKey

NAME = "refine"
OUTPUTS: tuple[str, ...] = (FILES["refined_poses"],)


@dataclasses.dataclass(frozen=True, eq=False)
class RefineInputs:
    scene: AvdScene
    """The scene as read (its poses are the refinement's start)."""
    graph: PoseGraph
    """``scene.pose_graph()`` (its ``position_id`` groups the views of one spot)."""


def cache_key(config: RefineConfig, inputs: RefineInputs) -> StageKey:
    from mapping.pose_refine import REFINE_RULE
    from mapping.reconstruct import frame_fingerprint

    hashes: dict[str, Any] = {name: sha256_file(path) for name, path in metadata_files(inputs.scene.root).items()}
    hashes["frames"] = frame_fingerprint(inputs.scene, inputs.graph.image_names)
    hashes["rule"] = REFINE_RULE  # a new rule decides again
    return StageKey(to_dict(config), hashes)


def run(config: RefineConfig, inputs: RefineInputs, out_dir: Path) -> dict[str, Any]:
    """Write ``refined_poses.npz`` (atomically); the stage's info (`PoseRefinement.info`)."""
    from mapping.pose_refine import refine_poses

    ref = refine_poses(inputs.scene, inputs.graph, config)
    with atomic_path(out_dir / FILES["refined_poses"]) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                T_world_cam=ref.T_world_cam,
                correction=ref.correction,
                applied=np.array(ref.applied),
                image_names=np.asarray(inputs.graph.image_names, dtype=np.str_),
            )
    return ref.info


def load_refined_poses(path: str | Path, image_names: tuple[str, ...]) -> np.ndarray:
    """float64 (N, 4, 4) ``T_world_cam`` of ``refined_poses.npz`` in `image_names` order; ValueError
    when the file is not one or names other images."""
    try:
        with np.load(path, allow_pickle=False) as z:
            T = np.asarray(z["T_world_cam"], dtype=np.float64)
            names = tuple(str(n) for n in z["image_names"])
    except (KeyError, ValueError, OSError) as exc:
        raise ValueError(f"{path}: not a refined-poses file ({exc})") from None
    if names != tuple(image_names) or T.shape != (len(names), 4, 4):
        raise ValueError(f"{path}: refined poses are for other images than the scene's")
    return T
