"""Stage ``quality`` (synthetic scenes only, those with ``ground_truth/scene.json``): the bundle's
grid and visibility scored against the scene's true grid and the visibility computed on it. No
files; the metrics are the stage's info and the manifest's ``quality``.

Keyed by the slice config (its band, cell size and footprint shape the true grid), the visibility
config record, and the sha256 of ``scene.json``, ``grid.npz`` and ``visibility.npz``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from mapping.build_config import SliceConfig, VisibilityConfig
from mapping.bundle import FILES, sha256_file
from common.config import to_dict
from mapping.grid import LabelledGrid
from mapping.posegraph import PoseGraph
from mapping.visibility import VisibilityCache
from pipelines.mapbuild.stages import visibility
from pipelines.mapbuild.cache import StageKey

NAME = "quality"
OUTPUTS: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class QualityConfig:
    slice: SliceConfig
    """Band, cell size and footprint of the true grid (the rgbd slice's, also for posegraph bundles)."""
    visibility: VisibilityConfig
    """How visibility is computed on the true grid."""


@dataclasses.dataclass(frozen=True)
class QualityInputs:
    truth_path: Path
    """The scene's ``ground_truth/scene.json``."""
    hfov_rad: float
    """The resolved field of view the visibility stage used, radians."""
    grid_sha: str
    """sha256 of the bundle's ``grid.npz``."""
    visibility_sha: str
    """sha256 of the bundle's ``visibility.npz``."""


def truth_path(scene_root: Path) -> Path | None:
    """``ground_truth/scene.json`` of a synthetic scene; None for any other scene."""
    p = scene_root / "ground_truth" / "scene.json"
    return p if p.is_file() else None


def cache_key(config: QualityConfig, inputs: QualityInputs) -> StageKey:
    record = {"slice": to_dict(config.slice), "visibility": visibility.config_record(config.visibility, inputs.hfov_rad)}
    hashes = {"scene.json": sha256_file(inputs.truth_path), "grid.npz": inputs.grid_sha, "visibility.npz": inputs.visibility_sha}
    return StageKey(record, hashes)


def run(config: QualityConfig, inputs: QualityInputs, out_dir: Path) -> dict[str, Any]:
    """Metrics of the bundle's grid and visibility against the true grid (floats to 6 decimals)."""
    from mapping.quality import grid_metrics, visibility_metrics
    from mapping.synthetic.truth import true_grid
    from mapping.line_of_sight import compute_visibility

    sc, vc = config.slice, config.visibility
    truth = true_grid(inputs.truth_path, sc.band_m, sc.cell_size_m, sc.footprint_radius_m)
    grid = LabelledGrid.load_npz(str(out_dir / FILES["grid"]))
    vis = VisibilityCache.load_npz(str(out_dir / FILES["visibility"]))
    graph = PoseGraph.load_npz(str(out_dir / FILES["posegraph"]))
    true_vis = compute_visibility(truth, graph.position_xy_m, graph.heading_rad, inputs.hfov_rad, vc.range_m, vc.device, vc.chunk_elements, vc.threads, graph.position_id)
    out = {**grid_metrics(grid, truth), **visibility_metrics(vis, grid, true_vis, truth)}
    out["truth"] = "mapping.synthetic.truth.true_grid at the bundle's slice band, cell size and footprint"
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in out.items()}
