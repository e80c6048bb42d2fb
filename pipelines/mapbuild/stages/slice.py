"""Stage ``slice``: the z-band cut of the reconstruction (source ``rgbd``, `SliceConfig`) or the
pose graph's viewpoints alone (source ``posegraph``, `PosegraphSliceConfig`) → ``grid.npz``, the
labelled grid (OCCLUSION / EMPTY / CANDIDATE).

Keyed by the source and its slice config, ``posegraph.npz``'s sha256 and, for ``rgbd``,
``reconstruction.ply``'s sha256 and the floor height.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from common.atomic import atomic_path
from mapping.build_config import PosegraphSliceConfig, SliceConfig
from mapping.bundle import FILES
from common.config import to_dict
from pipelines.mapbuild.cache import StageKey

NAME = "slice"
OUTPUTS: tuple[str, ...] = (FILES["grid"],)


@dataclasses.dataclass(frozen=True)
class ReconstructionRef:
    """The bundle's reconstruction, as the slice of an ``rgbd`` bundle depends on it."""

    sha256: str
    """sha256 of ``reconstruction.ply``."""
    floor_z_m: float
    """World z of the floor the slice band is measured from, metres."""


@dataclasses.dataclass(frozen=True, eq=False)
class SliceInputs:
    position_xy_m: np.ndarray
    """float64 (N, 2) world x-y of every pose (``PoseGraph.position_xy_m``), metres."""
    posegraph_sha: str
    """sha256 of the bundle's ``posegraph.npz``."""
    reconstruction: ReconstructionRef | None = None
    """Required with a `SliceConfig` (source ``rgbd``), ignored otherwise."""


def source_of(config: SliceConfig | PosegraphSliceConfig) -> str:
    """``rgbd`` for a `SliceConfig` (cut the reconstruction), ``posegraph`` for a `PosegraphSliceConfig`."""
    return "rgbd" if isinstance(config, SliceConfig) else "posegraph"


def _reconstruction(inputs: SliceInputs) -> ReconstructionRef:
    if inputs.reconstruction is None:
        raise ValueError("slicing a reconstruction needs its sha256 and floor height (SliceInputs.reconstruction)")
    return inputs.reconstruction


def cache_key(config: SliceConfig | PosegraphSliceConfig, inputs: SliceInputs) -> StageKey:
    hashes = {"posegraph.npz": inputs.posegraph_sha}
    if isinstance(config, SliceConfig):
        rec = _reconstruction(inputs)
        hashes["reconstruction.ply"] = rec.sha256
        hashes["floor_z_m"] = repr(rec.floor_z_m)
        return StageKey({"source": "rgbd", "slice": to_dict(config)}, hashes)
    return StageKey({"source": "posegraph", "posegraph_slice": to_dict(config)}, hashes)


def run(config: SliceConfig | PosegraphSliceConfig, inputs: SliceInputs, out_dir: Path) -> dict[str, Any]:
    """Write ``grid.npz`` (atomically); the stage's info (cell counts, band, grid geometry)."""
    from mapping.slice import slice_posegraph, slice_reconstruction

    if isinstance(config, SliceConfig):
        from mapping.reconstruct import load_mesh_ply

        floor_z_m = _reconstruction(inputs).floor_z_m
        v, t, _ = load_mesh_ply(out_dir / FILES["reconstruction"])
        grid, info = slice_reconstruction(v, t, floor_z_m, inputs.position_xy_m, config)
    else:
        grid, info = slice_posegraph(inputs.position_xy_m, config)
    with atomic_path(out_dir / FILES["grid"]) as tmp:
        grid.save_npz(str(tmp))
    return {**info, "shape": list(grid.spec.shape), "origin_xy_m": list(grid.spec.origin_xy_m), "cell_size_m": grid.spec.cell_size_m}
