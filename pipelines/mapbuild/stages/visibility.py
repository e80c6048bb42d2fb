"""Stage ``visibility``: the labelled grid and the poses → ``visibility.npz``, the CSR matrix
L[pose, candidate cell] of which candidate cells each pose sees (field of view, range, line of
sight through the grid).

Keyed by the visibility config with the horizontal field of view resolved (``device`` and
``threads`` recorded as ``"any"``: neither changes the answer), and the sha256 of ``grid.npz``
and ``posegraph.npz``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

from common.atomic import atomic_path
from mapping.build_config import VisibilityConfig
from mapping.bundle import FILES
from common.config import to_dict
from mapping.grid import LabelledGrid
from mapping.posegraph import PoseGraph
from pipelines.mapbuild.cache import StageKey

NAME = "visibility"
OUTPUTS: tuple[str, ...] = (FILES["visibility"],)


@dataclasses.dataclass(frozen=True, eq=False)
class VisibilityInputs:
    graph: PoseGraph
    """The poses (positions, headings, position ids)."""
    camera_hfov_rad: float
    """The camera's horizontal field of view from its intrinsics, radians (used unless the config sets one)."""
    grid_sha: str
    """sha256 of the bundle's ``grid.npz``."""
    posegraph_sha: str
    """sha256 of the bundle's ``posegraph.npz``."""


def resolved_hfov_rad(config: VisibilityConfig, camera_hfov_rad: float) -> float:
    """The field of view used: the config's ``hfov_rad``, or the camera's when that is 0."""
    return config.hfov_rad or camera_hfov_rad


def config_record(config: VisibilityConfig, hfov_rad: float) -> dict[str, Any]:
    """The visibility config as recorded (also by the quality stage, which recomputes visibility)."""
    return {**to_dict(config), "hfov_rad_resolved": hfov_rad, "device": "any", "threads": "any"}  # neither changes the answer


def cache_key(config: VisibilityConfig, inputs: VisibilityInputs) -> StageKey:
    record = config_record(config, resolved_hfov_rad(config, inputs.camera_hfov_rad))
    return StageKey(record, {"grid.npz": inputs.grid_sha, "posegraph.npz": inputs.posegraph_sha})


def run(config: VisibilityConfig, inputs: VisibilityInputs, out_dir: Path) -> dict[str, Any]:
    """Write ``visibility.npz`` (atomically); the stage's info (device, non-zeros, compute time)."""
    from mapping.line_of_sight import compute_visibility, resolve_device

    graph = inputs.graph
    hfov = resolved_hfov_rad(config, inputs.camera_hfov_rad)
    grid = LabelledGrid.load_npz(str(out_dir / FILES["grid"]))
    device = resolve_device(config.device)
    t0 = time.perf_counter()
    vis = compute_visibility(grid, graph.position_xy_m, graph.heading_rad, hfov, config.range_m, device, config.chunk_elements, config.threads, graph.position_id)
    compute_s = time.perf_counter() - t0
    with atomic_path(out_dir / FILES["visibility"]) as tmp:
        vis.save_npz(str(tmp))
    return {
        "hfov_rad": hfov,
        "range_m": list(config.range_m),
        "device": device,
        "nnz": int(vis.indices.size),
        "n_candidates": vis.n_candidates,
        "compute_seconds": round(compute_s, 4),
        "seconds_per_1000_poses": round(1000.0 * compute_s / max(1, graph.n_poses), 4),
    }
